"""A Python snippet in a fresh interpreter, for what is fixed once per process: LLVM's
options, numba's cache folder, the compiler's passes, what an import loads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_fresh(code: str, *args: str, env: dict[str, str] | None = None, unset: tuple[str, ...] = (),
              cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``code`` run by this interpreter in a new process with the project on its path,
    ``env`` added to this process's environment and the names in ``unset`` removed."""
    e = {k: v for k, v in os.environ.items() if k not in unset}
    e["PYTHONPATH"] = str(ROOT)
    e.update(env or {})
    return subprocess.run([sys.executable, "-c", code, *args], env=e, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)
