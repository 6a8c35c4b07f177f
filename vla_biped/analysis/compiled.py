"""The reader's compiled loops: the walk over a decompressed chunk's records (its fast
path, see :mod:`.bagfiles`) and the masked byte compare of CDR layouts (:mod:`.cdr`).
Their own module: the package keys numba's cache by the sources of the modules that use
numba (``biped_sim/__init__.py``), so this small, stable file is the only reader code an
edit of which recompiles the kernels."""

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def walk_records(b8):
    """(start offsets, opcodes) of the records tiling ``b8``, and the offset where the
    tiling fails (-1: it covers the buffer)."""
    L = b8.shape[0]
    cap = max(16, L // 30)
    offs = np.empty(cap, np.int64)
    ops = np.empty(cap, np.uint8)
    n = 0
    q = 0
    while q < L:
        if q + 9 > L:
            return offs[:n], ops[:n], q
        ln = np.int64(0)
        for k in range(8):
            ln |= np.int64(b8[q + 1 + k]) << (8 * k)
        if ln < 0 or ln > L - q - 9:
            return offs[:n], ops[:n], q
        if n == cap:
            cap *= 2
            o2 = np.empty(cap, np.int64)
            p2 = np.empty(cap, np.uint8)
            o2[:n] = offs[:n]
            p2[:n] = ops[:n]
            offs, ops = o2, p2
        offs[n] = q
        ops[n] = b8[q]
        n += 1
        q += 9 + ln
    return offs[:n], ops[:n], np.int64(-1)


@nb.njit(cache=True, nogil=True)
def same_masked(b8, A, tmpl, idx):
    """For each start a in A: ``b8[a + j] == tmpl[j]`` for every j in idx (False where the
    bytes would run past the buffer)."""
    n = A.shape[0]
    ok = np.empty(n, np.bool_)
    L = b8.shape[0]
    top = tmpl.shape[0]
    for i in range(n):
        a = A[i]
        good = a >= 0 and a + top <= L
        if good:
            for k in range(idx.shape[0]):
                j = idx[k]
                if b8[a + j] != tmpl[j]:
                    good = False
                    break
        ok[i] = good
    return ok
