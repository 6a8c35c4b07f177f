"""Which model the analysis of a bag uses for its kinematics: the one the bag was recorded with.

A bag of this stack carries the complete model file of its run
(:func:`biped_sim.model_text.model_yaml`) as the MCAP metadata record ``vla_biped.model``
(key ``model.yaml``), written before the first chunk; a bag of another recorder may carry it
as the custom-data entry ``vla_biped.model`` of its ``metadata.yaml``.  :func:`model_for_bag`
chooses, in this order:

1. ``--config`` (``config``): the caller's model file overrides the bag's (noted where the
   bag carries another);
2. the bag's own model file;
3. the installed model (``config/model.yaml``), with a note that the bag carries none
   (a bag recorded before bags carried their model, or by another recorder).

A model file in the bag that does not validate is not used: the installed model is, and the
note says why.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

from biped_sim.config import ConfigError
from biped_sim.model_text import MODEL_KEY, MODEL_RECORD_KEY, config_from_text


@dataclass(frozen=True)
class ModelChoice:
    """The model for the kinematics, where it came from (``origin``: 'config', 'bag' or
    'installed'; ``source`` in words) and what a reader must be told (``note``, or None)."""
    model: object
    origin: str
    source: str
    note: Optional[str] = None

    def as_dict(self) -> dict:
        return {"origin": self.origin, "source": self.source, "note": self.note}


def _mcap_model(f: Path) -> Optional[str]:
    """The ``vla_biped.model`` metadata record of an MCAP file: from the summary's metadata
    index of a finished file, else (a killed recorder's file) from the records before the
    first chunk, where this stack's recorder writes it."""
    from mcap.records import Chunk, DataEnd, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    with open(f, "rb") as fh:
        try:
            from mcap.reader import make_reader
            rd = make_reader(fh)
            if rd.get_summary() is not None:
                for m in rd.iter_metadata():
                    if m.name == MODEL_KEY:
                        return m.metadata.get(MODEL_RECORD_KEY)
                return None
        except Exception:   # no usable summary (truncated): read from the start instead
            pass
        fh.seek(0)
        try:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Metadata) and rec.name == MODEL_KEY:
                    return rec.metadata.get(MODEL_RECORD_KEY)
                if isinstance(rec, (Chunk, Message, DataEnd, Footer)):
                    return None
        except Exception:   # a file cut inside its first records: nothing there
            return None
    return None


def bag_model_text(path) -> Optional[Tuple[str, str]]:
    """(model file text, where in the bag it was found) or None when the bag carries none."""
    from .bagfiles import resolve_bag

    bag = resolve_bag(path)
    files, meta = bag.files, bag.meta
    if files:
        text = _mcap_model(files[0])
        if text:
            return text, f"MCAP metadata record {MODEL_KEY!r} of {files[0].name}"
    text = ((meta or {}).get("custom_data") or {}).get(MODEL_KEY)
    if text:
        return str(text), f"custom data {MODEL_KEY!r} of metadata.yaml"
    return None


def model_for_bag(path, config=None) -> ModelChoice:
    """The model for the kinematics of the bag at ``path`` (module doc)."""
    from biped_sim.model import load, model_from_config

    found = bag_model_text(path)
    if config is not None:
        model = load(config)
        note = None
        if found is not None:
            try:
                same = config_from_text(found[0]) == model.config
            except ConfigError:
                same = False
            if not same:
                note = (f"the bag carries the model it was recorded with ({found[1]}); --config {config} "
                        "overrides it for the kinematics")
        return ModelChoice(model, "config", f"--config {config}", note)
    if found is not None:
        text, where = found
        try:
            cfg = config_from_text(text, source=f"{path}: {where}")
        except ConfigError as exc:
            model = load()
            return ModelChoice(model, "installed", model.config.source,
                               f"the bag's model file ({where}) is not valid ({exc}); the kinematics use the "
                               f"installed model {model.config.source}")
        return ModelChoice(model_from_config(cfg), "bag", where)
    model = load()
    return ModelChoice(model, "installed", model.config.source,
                       f"the bag carries no model file ({MODEL_KEY}): the kinematics use the installed model "
                       f"{model.config.source} (pass the run's model with --config if it was another)")


__all__ = ["ModelChoice", "bag_model_text", "model_for_bag"]
