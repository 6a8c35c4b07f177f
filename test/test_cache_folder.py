"""numba's cache folder is the package's keyed one whichever compiled module is imported first.

numba reads NUMBA_CACHE_DIR once, when it is first imported, and ``biped_sim`` sets it; a
module that imports numba before ``biped_sim`` had run would leave the kernels cached beside
the sources, where numba's own check (the function's file only) can serve a stale kernel.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from support.fresh import run_fresh

_PROBE = """
import importlib, os, sys
importlib.import_module(sys.argv[1])
from numba.core import config
print(config.CACHE_DIR)
print(os.environ.get("NUMBA_CACHE_DIR", ""))
"""


def _cache_dir_after_importing(module: str, tmp_path: Path) -> tuple[str, str]:
    out = run_fresh(_PROBE, module, env={"XDG_CACHE_HOME": str(tmp_path)}, unset=("NUMBA_CACHE_DIR",),
                    cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    numba_dir, env_dir = out.stdout.splitlines()[-2:]
    return numba_dir, env_dir


@pytest.mark.parametrize("module", ["biped_control.loop", "biped_control.compiled", "biped_vision.estimator",
                                    "biped_sim.kernel", "vla_biped.nodes.plant_period"])
def test_the_first_compiled_module_imported_uses_the_keyed_folder(module, tmp_path):
    numba_dir, env_dir = _cache_dir_after_importing(module, tmp_path)
    assert env_dir.startswith(str(tmp_path / "vla_biped" / "numba-"))
    assert numba_dir == env_dir


def test_numba_imported_first_does_not(tmp_path):
    # the control: numba imported before the package keeps its default (beside the sources)
    numba_dir, env_dir = _cache_dir_after_importing("numba", tmp_path)
    assert env_dir == "" and numba_dir == ""
