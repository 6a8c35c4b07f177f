"""The complete model file of a run as text, so that a bag can carry the model it was recorded with.

:func:`model_yaml` gives the model file of a :class:`~biped_sim.config.ModelConfig`: the file
it was loaded from, verbatim (comments kept), when that file still parses to the same
configuration; otherwise (a variant made with :func:`~biped_sim.config.with_choices`, as
``biped search`` and the tests make, or a file changed since) the configuration written out
in the model file's layout.  Either way :func:`config_from_text` of it is equal to the
configuration, which :func:`model_yaml` checks before it returns.  (The deliberate
duplicate of ``parse_model``'s layout is :func:`config_document`; a field added to the model
file that it does not know is still carried for the usual variants, which only change open
choices, and makes the other ones fail loudly instead of writing a partial model.)

In a bag the text is the MCAP metadata record ``vla_biped.model`` (key ``model.yaml``),
written before the first chunk so that a killed recorder's bag keeps it too; see
:mod:`vla_biped.ros.recorder` and :mod:`vla_biped.analysis.bag_model`.
"""

from __future__ import annotations

from .config import ConfigError, ModelConfig, load_model, parse_model

#: the bag's custom-data key (and MCAP metadata record name) of the model file
MODEL_KEY = "vla_biped.model"
#: the key of the text in the MCAP metadata record
MODEL_RECORD_KEY = "model.yaml"


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def config_document(cfg: ModelConfig) -> dict:
    """The model file's document (what ``yaml.safe_load`` of a model file gives) of ``cfg``."""
    oc = {}
    for name, c in cfg.open_choices.items():
        e = {"value": _plain(c.value)}
        if c.range is not None:
            e["range"] = list(c.range)
        if c.choices is not None:
            e["choices"] = _plain(c.choices)
        oc[name] = e
    return {
        "paper": {
            "gravity": cfg.gravity,
            "sampling_time_ns": cfg.sampling_time_ns,
            "links": {k: {"length": p.length, "mass": p.mass, "damping": p.damping} for k, p in cfg.links.items()},
            "friction": {"mu_static": cfg.mu_static, "mu_kinetic": cfg.mu_kinetic},
            "visual_lifting": {"psi_desired": list(cfg.psi_desired), "kp_x": cfg.kp_x, "kp_y": cfg.kp_y},
            "feedforward": dict(cfg.feedforward),
            "cases": {k: {"kpz": kpz, "d": d} for k, (kpz, d) in cfg.cases.items()},
        },
        "assumptions": {
            "ankle_height": cfg.ankle_height, "hip_width": cfg.hip_width,
            "shoulder_offset": cfg.shoulder_offset, "limb_radius": cfg.limb_radius,
            "upper_body_box": list(cfg.upper_body_box), "head_radius": cfg.head_radius,
            "slip_damping_kf1": cfg.slip_damping_kf1,
        },
        "open_choices": oc,
        "initial_state": {"support_side": cfg.support_side},
        "simulation": {
            "fall_head_height": cfg.fall_head_height,
            "constraint_stabilization_rate": cfg.stabilization_rate,
            "airborne_clearance": cfg.airborne_clearance,
            "support_model": cfg.support_model,
            "integrator": cfg.integrator,
            **({} if cfg.substep_tolerance is None else {"substep_tolerance": cfg.substep_tolerance}),
        },
    }


def config_from_text(text: str, *, source: str = "<text>") -> ModelConfig:
    """Parse and validate a model file's text (:class:`ConfigError` naming the problem)."""
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(source, f"invalid YAML: {exc}".replace("\n", " "), None) from None
    return parse_model(data, source=source)


def _reproduces(doc, cfg: ModelConfig) -> bool:
    try:
        return parse_model(doc) == cfg
    except ConfigError:
        return False


def model_yaml(cfg: ModelConfig) -> str:
    """The complete model file of ``cfg`` (module doc): the source file verbatim when it
    parses to ``cfg``; else that file's document with ``cfg``'s open choices (what
    :func:`~biped_sim.config.with_choices` changes; fields this module does not know are
    kept); else ``cfg`` written out by :func:`config_document`.  Raises
    :class:`ConfigError` rather than return a file that does not reproduce ``cfg``."""
    import copy

    import yaml

    header = f"# vla_biped model: the configuration of the run (from {cfg.source}, as modified for it)\n"
    try:
        with open(cfg.source, encoding="utf-8") as fh:
            text = fh.read()
        doc = yaml.safe_load(text)
    except (OSError, TypeError, yaml.YAMLError):
        doc = None
    if doc is not None:
        if _reproduces(doc, cfg):
            return text
        try:
            doc = copy.deepcopy(doc)
            for name, c in cfg.open_choices.items():
                doc["open_choices"][name]["value"] = _plain(c.value)
        except (KeyError, TypeError):
            doc = None
        if doc is not None and _reproduces(doc, cfg):
            return header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    doc = config_document(cfg)
    if not _reproduces(doc, cfg):
        # a field of ModelConfig that config_document does not write: never carry a partial model
        raise ConfigError("model_yaml", "the written model file does not reproduce the configuration", cfg.source)
    return header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


__all__ = ["MODEL_KEY", "MODEL_RECORD_KEY", "config_document", "config_from_text", "model_yaml"]
