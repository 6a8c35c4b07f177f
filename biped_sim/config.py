"""Load and validate the model file (``config/model.yaml``) into an immutable :class:`ModelConfig`.

Validation happens here, at the edge, and only here: every later module may assume
a well-formed configuration.  Errors are :class:`~biped_sim.errors.ConfigError`
carrying the dotted path of the field and the bad value.

The file has four sections (see the comments in ``config/model.yaml``):
``paper`` (the paper's fixed numbers), ``assumptions`` (model-card geometry),
``open_choices`` (each ``{value, range|choices}``) and ``initial_state``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import yaml

from .errors import ConfigError

DEFAULT_MODEL_PATH = Path(__file__).resolve().parent.parent / "config" / "model.yaml"

LINK_KINDS = (
    "head", "upper_body", "middle_body", "lower_body", "upper_arm", "lower_arm",
    "hand", "waist", "upper_leg", "lower_leg", "foot",
)
FEEDFORWARD_KEYS = (
    "A_t2", "A_t3", "A_t51", "A_t52", "A_t6", "A_t71", "A_t72", "A_t73", "A_w8",
    "w_t2", "w_t3", "w_t51", "w_t52", "w_t6", "w_w8",
    "t5_switch_time_s", "q7_float_limit", "q7_contact_limit",
)


def _installed_default() -> Path:
    """The model file next to the sources, or the one installed by colcon/pip under share/."""
    if DEFAULT_MODEL_PATH.exists():
        return DEFAULT_MODEL_PATH
    import sys
    for prefix in (sys.prefix, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)[0]):
        if prefix:
            cand = Path(prefix) / "share" / "vla_biped" / "config" / "model.yaml"
            if cand.exists():
                return cand
    return DEFAULT_MODEL_PATH


# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class LinkParams:
    """One row of Table I: length [m], mass [kg], joint viscous friction d_i [N m s/rad]."""
    length: float
    mass: float
    damping: float


@dataclass(frozen=True)
class OpenChoice:
    """An open choice of the model card: its value and what is allowed."""
    value: Any
    range: tuple[float, float] | None = None
    choices: tuple | None = None


@dataclass(frozen=True)
class ModelConfig:
    """The validated model file.  Immutable; use :func:`with_choices` to derive variants."""
    gravity: float
    sampling_time_ns: int
    links: Mapping[str, LinkParams]
    mu_static: float
    mu_kinetic: float
    psi_desired: tuple[float, float, float]
    kp_x: float
    kp_y: float
    feedforward: Mapping[str, float]
    cases: Mapping[int, tuple[float, float]]          # case -> (kpz, d)
    ankle_height: float
    hip_width: float
    shoulder_offset: float
    limb_radius: float
    upper_body_box: tuple[float, float, float]
    head_radius: float
    slip_damping_kf1: float
    open_choices: Mapping[str, OpenChoice]
    support_side: str
    fall_head_height: float = 1.0
    stabilization_rate: float = 50.0
    airborne_clearance: float = 0.005
    support_model: str = "rooted"
    integrator: str = "rk4"
    #: simulation.substep_tolerance [rad/s, m/s]: the step-size control's bound on an
    #: interval's error estimate (biped_sim.contact.advance); None: off (the fixed step)
    substep_tolerance: float | None = None
    source: str = field(default="<memory>", compare=False)

    @property
    def sampling_time_s(self) -> float:
        return self.sampling_time_ns * 1e-9

    def choice(self, name: str):
        """Value of the open choice ``name``."""
        try:
            return self.open_choices[name].value
        except KeyError:
            raise ConfigError(f"open_choices.{name}", "unknown open choice", name) from None

    @property
    def total_mass(self) -> float:
        m = self.links
        return (m["head"].mass + m["upper_body"].mass + m["middle_body"].mass
                + m["lower_body"].mass + m["waist"].mass
                + 2 * (m["upper_arm"].mass + m["lower_arm"].mass + m["hand"].mass)
                + 2 * (m["upper_leg"].mass + m["lower_leg"].mass + m["foot"].mass))


def with_choices(cfg: ModelConfig, **values) -> ModelConfig:
    """A copy of ``cfg`` with some open choices set (validated against their ranges)."""
    new = dict(cfg.open_choices)
    for name, value in values.items():
        if name not in new:
            raise ConfigError(f"open_choices.{name}", "unknown open choice", name)
        oc = new[name]
        _check_choice(f"open_choices.{name}", value, oc.range, oc.choices)
        new[name] = dataclasses.replace(oc, value=_freeze(value))
    return dataclasses.replace(cfg, open_choices=MappingProxyType(new))


# --------------------------------------------------------------------------- validation helpers

def _freeze(v):
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    return v


def _mapping(path: str, v) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(path, f"expected a mapping, got {type(v).__name__} {v!r}", v)
    return v


def _keys(path: str, d: dict, required: tuple, optional: tuple = ()) -> None:
    for k in d:
        if k not in required and k not in optional:
            raise ConfigError(f"{path}.{k}" if path else str(k), "unknown key", k)
    for k in required:
        if k not in d:
            raise ConfigError(f"{path}.{k}" if path else str(k), "missing field")


def _number(path: str, v, *, positive=False, nonneg=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(path, f"expected a number, got {type(v).__name__} {v!r}", v)
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(path, f"must be finite, got {v!r}", v)
    if positive and v <= 0:
        raise ConfigError(path, f"must be positive, got {v!r}", v)
    if nonneg and v < 0:
        raise ConfigError(path, f"must not be negative, got {v!r}", v)
    return v


def _vector(path: str, v, n: int, **kw) -> tuple:
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(path, f"expected a list of {n} numbers, got {v!r}", v)
    return tuple(_number(f"{path}[{i}]", x, **kw) for i, x in enumerate(v))


def _check_choice(path: str, value, rng, choices) -> None:
    if choices is not None:
        # Strict type match: YAML's true must not pass for the sign 1, nor 1 for true.
        if not any(type(c) is type(value) and c == value for c in choices):
            raise ConfigError(path, f"{value!r} is not one of {list(choices)}", value)
        return
    if value is None:
        return  # null switches an optional feature (a joint stop) off
    lo, hi = rng
    vals = value if isinstance(value, (list, tuple)) else [value]
    for i, x in enumerate(vals):
        p = f"{path}[{i}]" if isinstance(value, (list, tuple)) else path
        x = _number(p, x)
        if not lo <= x <= hi:
            raise ConfigError(p, f"{x!r} is outside the documented range [{lo}, {hi}]", x)
    if isinstance(value, (list, tuple)):
        if len(value) != 2 or value[0] > value[1]:
            raise ConfigError(path, f"expected [low, high] with low <= high, got {list(value)!r}", value)


# Open choices whose value is a [low, high] pair rather than a scalar.
_PAIR_CHOICES = ("ankle_range", "waist_range", "hip_range")
#: open choices that may be null (off)
_NULLABLE_CHOICES = ("knee_stop", "knee_flexion_stop", "tiptoe_stop", *_PAIR_CHOICES)
#: simulation.support_model: "rooted" is the paper's Eq. 15 (the support foot is the root and
#: stays on the floor; a pull is held and reported), "unilateral" ends the run as a flight
#: when the support's normal force would pull with no other contact (our rule, an option).
SUPPORT_MODELS = ("rooted", "unilateral")
#: simulation.integrator: the one-step scheme at the paper's fixed sampling time (the
#: books of each are its own discrete work; see biped_sim.contact._integrate_rest)
INTEGRATORS = ("rk4", "semi_implicit_euler", "heun")

#: open choices added after model files (and bags carrying them) were written: absent means
#: this entry, which is the paper's model (the choice off)
OPTIONAL_OPEN_CHOICES = {
    "tiptoe_stop": {"value": None, "range": [0.2, 2.5]},
}

REQUIRED_OPEN_CHOICES = (
    "q8_axis", "foot_length", "ankle_offset", "psi_point", "psi_reference",
    "psi_reference_offset", "psi_axes", "psi_reference_slide_time",
    "sign_t2", "sign_t3", "sign_t5", "sign_t6", "sign_t7", "sign_w8",
    "knee_stop", "knee_flexion_stop", "hip_range", "ankle_range", "waist_range", "stop_model", "stop_stiffness", "stop_damping",
    "exchange_requires_airborne",
    "min_step_time", "initial_free_hip", "initial_free_knee", "initial_free_ankle",
    "initial_lean",
)


def _open_choice(path: str, d) -> OpenChoice:
    d = _mapping(path, d)
    _keys(path, d, ("value",), ("range", "choices"))
    has_r, has_c = "range" in d, "choices" in d
    if has_r == has_c:
        raise ConfigError(path, "needs exactly one of 'range' or 'choices'", d)
    if has_r:
        rng = _vector(f"{path}.range", d["range"], 2)
        if rng[0] > rng[1]:
            raise ConfigError(f"{path}.range", f"low > high in {list(rng)!r}", list(rng))
        choices = None
    else:
        if not isinstance(d["choices"], list) or not d["choices"]:
            raise ConfigError(f"{path}.choices", f"expected a non-empty list, got {d['choices']!r}", d["choices"])
        rng, choices = None, tuple(d["choices"])
    name = path.rsplit(".", 1)[-1]
    value = d["value"]
    if name in _PAIR_CHOICES and value is not None and not isinstance(value, list):
        raise ConfigError(f"{path}.value", f"expected [low, high] or null, got {value!r}", value)
    if has_r and name not in _PAIR_CHOICES and value is not None and isinstance(value, list):
        raise ConfigError(f"{path}.value", f"expected a number, got {value!r}", value)
    if has_r and value is None and name not in _NULLABLE_CHOICES:
        raise ConfigError(f"{path}.value", "must not be null", value)
    _check_choice(f"{path}.value", value, rng, choices)
    return OpenChoice(value=_freeze(value), range=rng, choices=choices)


# --------------------------------------------------------------------------- loader

def parse_model(data: Any, *, source: str = "<memory>") -> ModelConfig:
    """Validate an already-parsed YAML document and build a :class:`ModelConfig`."""
    top = _mapping("<file>", data)
    _keys("", top, ("paper", "assumptions", "open_choices", "initial_state", "simulation"))

    paper = _mapping("paper", top["paper"])
    _keys("paper", paper, ("gravity", "sampling_time_ns", "links", "friction",
                           "visual_lifting", "feedforward", "cases"))
    gravity = _number("paper.gravity", paper["gravity"], positive=True)
    dt = paper["sampling_time_ns"]
    if isinstance(dt, bool) or not isinstance(dt, int) or dt <= 0:
        raise ConfigError("paper.sampling_time_ns", f"expected a positive integer, got {dt!r}", dt)

    links_d = _mapping("paper.links", paper["links"])
    _keys("paper.links", links_d, LINK_KINDS)
    links = {}
    for k in LINK_KINDS:
        p = f"paper.links.{k}"
        e = _mapping(p, links_d[k])
        _keys(p, e, ("length", "mass", "damping"))
        links[k] = LinkParams(length=_number(f"{p}.length", e["length"], positive=True),
                              mass=_number(f"{p}.mass", e["mass"], positive=True),
                              damping=_number(f"{p}.damping", e["damping"], nonneg=True))

    fr = _mapping("paper.friction", paper["friction"])
    _keys("paper.friction", fr, ("mu_static", "mu_kinetic"))
    mu_s = _number("paper.friction.mu_static", fr["mu_static"], nonneg=True)
    mu_k = _number("paper.friction.mu_kinetic", fr["mu_kinetic"], nonneg=True)
    if mu_k > mu_s:
        raise ConfigError("paper.friction.mu_kinetic", f"{mu_k} exceeds mu_static {mu_s}", mu_k)

    vl = _mapping("paper.visual_lifting", paper["visual_lifting"])
    _keys("paper.visual_lifting", vl, ("psi_desired", "kp_x", "kp_y"))
    psi_d = _vector("paper.visual_lifting.psi_desired", vl["psi_desired"], 3)
    kp_x = _number("paper.visual_lifting.kp_x", vl["kp_x"], nonneg=True)
    kp_y = _number("paper.visual_lifting.kp_y", vl["kp_y"], nonneg=True)

    ff = _mapping("paper.feedforward", paper["feedforward"])
    _keys("paper.feedforward", ff, FEEDFORWARD_KEYS)
    feedforward = {k: _number(f"paper.feedforward.{k}", ff[k]) for k in FEEDFORWARD_KEYS}

    cases_d = _mapping("paper.cases", paper["cases"])
    cases = {}
    for k, v in cases_d.items():
        if isinstance(k, bool) or not isinstance(k, int):
            raise ConfigError(f"paper.cases.{k}", f"case names must be integers, got {k!r}", k)
        p = f"paper.cases.{k}"
        e = _mapping(p, v)
        _keys(p, e, ("kpz", "d"))
        cases[k] = (_number(f"{p}.kpz", e["kpz"], nonneg=True), _number(f"{p}.d", e["d"], nonneg=True))

    asm = _mapping("assumptions", top["assumptions"])
    _keys("assumptions", asm, ("ankle_height", "hip_width", "shoulder_offset", "limb_radius",
                               "upper_body_box", "head_radius", "slip_damping_kf1"))

    oc_d = _mapping("open_choices", top["open_choices"])
    _keys("open_choices", oc_d, REQUIRED_OPEN_CHOICES, tuple(OPTIONAL_OPEN_CHOICES))
    oc_d = {**OPTIONAL_OPEN_CHOICES, **oc_d}
    open_choices = {k: _open_choice(f"open_choices.{k}", oc_d[k])
                    for k in (*REQUIRED_OPEN_CHOICES, *OPTIONAL_OPEN_CHOICES)}

    ini = _mapping("initial_state", top["initial_state"])
    _keys("initial_state", ini, ("support_side",))
    side = ini["support_side"]
    if side not in ("left", "right"):
        raise ConfigError("initial_state.support_side", f"expected 'left' or 'right', got {side!r}", side)

    sim = _mapping("simulation", top["simulation"])
    _keys("simulation", sim, ("fall_head_height", "constraint_stabilization_rate", "airborne_clearance"),
          optional=("support_model", "integrator", "substep_tolerance"))
    fall_h = _number("simulation.fall_head_height", sim["fall_head_height"], positive=True)
    rate = _number("simulation.constraint_stabilization_rate", sim["constraint_stabilization_rate"], nonneg=True)
    clear = _number("simulation.airborne_clearance", sim["airborne_clearance"], nonneg=True)
    support_model = sim.get("support_model", "rooted")
    if support_model not in SUPPORT_MODELS:
        raise ConfigError("simulation.support_model",
                          f"expected one of {', '.join(SUPPORT_MODELS)}, got {support_model!r}", support_model)
    integrator = sim.get("integrator", "rk4")
    if integrator not in INTEGRATORS:
        raise ConfigError("simulation.integrator",
                          f"expected one of {', '.join(INTEGRATORS)}, got {integrator!r}", integrator)
    sub_tol = sim.get("substep_tolerance")
    if sub_tol is not None:
        sub_tol = _number("simulation.substep_tolerance", sub_tol, positive=True)

    return ModelConfig(
        gravity=gravity, sampling_time_ns=dt, links=MappingProxyType(links),
        mu_static=mu_s, mu_kinetic=mu_k, psi_desired=psi_d, kp_x=kp_x, kp_y=kp_y,
        feedforward=MappingProxyType(feedforward), cases=MappingProxyType(cases),
        ankle_height=_number("assumptions.ankle_height", asm["ankle_height"], positive=True),
        hip_width=_number("assumptions.hip_width", asm["hip_width"], positive=True),
        shoulder_offset=_number("assumptions.shoulder_offset", asm["shoulder_offset"], positive=True),
        limb_radius=_number("assumptions.limb_radius", asm["limb_radius"], positive=True),
        upper_body_box=_vector("assumptions.upper_body_box", asm["upper_body_box"], 3, positive=True),
        head_radius=_number("assumptions.head_radius", asm["head_radius"], positive=True),
        slip_damping_kf1=_number("assumptions.slip_damping_kf1", asm["slip_damping_kf1"], nonneg=True),
        open_choices=MappingProxyType(open_choices), support_side=side,
        fall_head_height=fall_h, stabilization_rate=rate, airborne_clearance=clear,
        support_model=support_model, integrator=integrator, substep_tolerance=sub_tol, source=source,
    )


def load_model(path: str | os.PathLike | None = None) -> ModelConfig:
    """Read and validate a model file (default: the package's ``config/model.yaml``).

    Raises :class:`ConfigError` naming the field and value on any problem, including
    an unreadable file or invalid YAML.
    """
    p = Path(path) if path is not None else _installed_default()
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read model file: {exc.strerror}", str(p)) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), f"invalid YAML: {exc}".replace("\n", " "), None) from None
    return parse_model(data, source=str(p))
