"""The table of ``biped`` subcommands.

Each command module (:mod:`vla_biped.cli` itself, :mod:`vla_biped.cli_walk`,
:mod:`vla_biped.cli_nodes`, :mod:`vla_biped.analysis.cli`) registers its subcommands here
with :func:`command`; :mod:`vla_biped.cli` imports them all and builds the parser.  The
table lives apart from the entry point so that the command modules never import the entry
point that imports them.
"""

from __future__ import annotations

import argparse
from typing import Callable, Dict, Tuple

COMMANDS: Dict[str, Tuple[Callable[[argparse.Namespace], int], str]] = {}


def command(name: str, help: str, add_args: Callable[[argparse.ArgumentParser], None] | None = None):
    """Register a subcommand: ``@command('walk', 'help', add_args)`` on ``def cmd(args) -> int``."""
    def deco(fn):
        fn.add_args = add_args or (lambda p: None)
        COMMANDS[name] = (fn, help)
        return fn
    return deco


__all__ = ["COMMANDS", "command"]
