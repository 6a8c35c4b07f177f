"""vla_biped simulation core: model, kinematics, Newton-Euler dynamics, contact, plant.

Importing the package points numba's on-disk cache at a folder keyed by a hash of the
package sources: numba invalidates a cached function when its own file changes but not
when a function it calls in another module does, so a stale kernel could otherwise
survive an update.  Set NUMBA_CACHE_DIR yourself to override.

It also raises LLVM's inlining threshold for this process's compiles (:data:`INLINE_THRESHOLD`),
and installs the pruning of reference counts on borrowed arguments (:mod:`biped_sim.refprune`),
before any kernel is compiled; both settings are part of the cache folder's key.
"""

import hashlib
import os
from pathlib import Path


#: LLVM's inlining threshold for the kernels (LLVM's own at -O3: 250).  numba links each
#: kernel with its callees into one module before LLVM optimises it, so a callee inlined
#: there costs no call, no copies of its arguments (an array passes as seven words) and no
#: reference counts on the records it is given (numba's pruning pass removes the pairs it
#: then sees in one function).  1000: the walk 3.5% faster, the same bits (interleaved walks
#: and the five default walks, session 13); 3000 was no faster and compiled longer.
#: ``VLA_BIPED_INLINE_THRESHOLD`` overrides it (``default``: LLVM's own).
INLINE_THRESHOLD = 1000


def _inline_threshold() -> int | None:
    v = os.environ.get("VLA_BIPED_INLINE_THRESHOLD")
    if v is None:
        return INLINE_THRESHOLD
    if v.strip().lower() == "default":
        return None
    try:
        n = int(v)
    except ValueError:
        raise ValueError(f"VLA_BIPED_INLINE_THRESHOLD must be an integer or 'default', got {v!r}") from None
    if n < 0:
        raise ValueError(f"VLA_BIPED_INLINE_THRESHOLD must be >= 0, got {n}")
    return n


def _numba_cache_dir(threshold: int | None, arg_prune: bool = True) -> str:
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    # compiled code depends on the inlining threshold and the pruning pass too (a cache
    # index records neither)
    h.update(f"inline-threshold={threshold}".encode())
    if not arg_prune:
        h.update(b"arg-prune=0")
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


_threshold = _inline_threshold()
if _threshold is not None:
    # a process-wide LLVM option, read when a compile builds its pass pipeline: set before
    # any kernel is compiled (this package's modules import it first)
    import llvmlite.binding as _llvm
    _llvm.set_option("vla_biped", f"-inline-threshold={_threshold}")
from . import refprune as _refprune  # noqa: E402  (imports no numba: the cache folder is set first)

_arg_prune = _refprune.enabled_from_env()
if "NUMBA_CACHE_DIR" not in os.environ:
    # numba reads it when it is first imported
    os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir(_threshold, _arg_prune)
if _arg_prune:
    _refprune.install_when_numba_loads()
