"""vla_biped simulation core: model, kinematics, Newton-Euler dynamics, contact, plant.

Importing the package points numba's on-disk cache at a folder keyed by a hash of the
package sources: numba invalidates a cached function when its own file changes but not
when a function it calls in another module does, so a stale kernel could otherwise
survive an update.  Set NUMBA_CACHE_DIR yourself to override.
"""

import hashlib
import os
from pathlib import Path


def _numba_cache_dir() -> str:
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    for pkg in ("biped_sim", "biped_control", "biped_vision", "vla_biped"):
        d = root / pkg
        if d.is_dir():
            for f in sorted(d.rglob("*.py")):
                text = f.read_bytes()
                if b"numba" in text:          # only modules with compiled code matter
                    h.update(f.name.encode())
                    h.update(text)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "vla_biped"
    return str(base / f"numba-{h.hexdigest()[:16]}")


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
