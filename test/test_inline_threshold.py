"""LLVM's inlining threshold for the kernels (``biped_sim.INLINE_THRESHOLD``): set when the
package is imported, in force for a compile after it, overridable, and part of the cache
folder's key.  Each case runs in a fresh process (the option is process-wide)."""

from __future__ import annotations

import pytest
from support.fresh import run_fresh

# A callee of about 100 LLVM instructions: above LLVM's own threshold (250, about 50
# instructions at 5 each) and below the package's (1000).  It returns whether the caller's
# optimised code still calls it.
PROBE = r"""
import biped_sim
import numba as nb
import numpy as np

@nb.njit(cache=False)
def probe_callee(a, k):
    s = 0.0
    for i in range(a.shape[0]):
        x = a[i]
        if x > 1.0:
            s += x * 3.0 - 1.0
        elif x < -1.0:
            s -= x * x + 2.0
        else:
            s += np.sin(x) * 0.5
        if i % 3 == k:
            s *= 1.0000001
        a[i] = s * 0.25 + x
    for i in range(a.shape[0] - 1, 0, -1):
        a[i - 1] += 0.5 * a[i] if a[i] > 0.0 else -0.25 * a[i]
    return s

@nb.njit(cache=False)
def probe_caller(a):
    return probe_callee(a, 1) + probe_callee(a, 2)

probe_caller(np.linspace(-2.0, 2.0, 7))
ir = probe_caller.inspect_llvm(probe_caller.signatures[0])
calls = [ln for ln in ir.splitlines() if " call " in ln and "probe_callee" in ln and "define" not in ln]
print("CALLS" if calls else "INLINED", biped_sim._threshold, flush=True)
"""


def _probe(override: str | None) -> str:
    """PROBE's answer in a fresh process with VLA_BIPED_INLINE_THRESHOLD set to ``override``
    (None: unset)."""
    env = {} if override is None else {"VLA_BIPED_INLINE_THRESHOLD": override}
    r = run_fresh(PROBE, env=env, unset=("VLA_BIPED_INLINE_THRESHOLD",))
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout.strip()


def test_package_threshold_inlines_a_medium_callee():
    assert _probe(None) == "INLINED 1000"


def test_llvm_default_keeps_the_call():
    # the control: without the package's threshold the same callee stays a call, so the
    # test above measures the option and not the callee's size
    assert _probe("default") == "CALLS None"


def test_bad_override_is_refused_with_its_value():
    r = run_fresh("import biped_sim", env={"VLA_BIPED_INLINE_THRESHOLD": "lots"}, timeout=120)
    assert r.returncode != 0
    assert "'lots'" in r.stderr


@pytest.mark.parametrize("a, b", [(1000, None), (1000, 3000)])
def test_cache_folder_depends_on_the_threshold(a, b):
    import biped_sim
    assert biped_sim._numba_cache_dir(a) != biped_sim._numba_cache_dir(b)
    assert biped_sim._numba_cache_dir(a) == biped_sim._numba_cache_dir(a)
