"""``biped analyze`` and ``biped compare``: the commands live in :mod:`biped_sim.analysis.cli`."""

from biped_sim.analysis import cli  # noqa: F401  (registers the subcommands)
