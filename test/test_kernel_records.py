"""The kernels' records (biped_sim.kernel.Record): numba structrefs made and read like the
namedtuples they replace, sharing their arrays with the compiled code."""

import numpy as np
import pytest

from biped_sim import contact as C
from biped_sim import kernel as K


def test_a_workspace_is_a_record_whose_arrays_the_kernels_write(tree):
    kt, ws = K.pack(tree), K.workspace(tree.n)
    assert isinstance(kt, K.Record) and isinstance(ws, K.Record)
    assert ws._fields == K.Work._tuple._fields and ws.M.shape == (tree.n, tree.n)
    q = np.linspace(-0.3, 0.3, tree.n)
    M = K.mass_matrix_k(kt, q, ws)
    # the compiled call wrote ws.M, the array Python reads as the record's field
    assert np.array_equal(ws.M, M) and np.count_nonzero(M) > tree.n
    assert np.array_equal(M, M.T)


def test_replace_makes_a_new_record_that_keeps_the_other_arrays(tree):
    cw = C.cworkspace(tree.n)
    stats = np.arange(cw.stats.size, dtype=float)
    cw2 = cw._replace(stats=stats)
    assert cw2.stats is stats and cw2.J is cw.J and cw.stats is not stats
    assert isinstance(cw2, C.CWork)


def test_a_record_is_made_like_its_namedtuple():
    with pytest.raises(TypeError, match="missing"):
        K.KTree(parent=np.zeros(2, dtype=np.int64))
    geo_fields = C.Geo._tuple._fields
    assert geo_fields[-3:] == ("rooted", "integrator", "sub_tol")
    assert C.Geo._tuple._field_defaults == {"rooted": False, "integrator": 0, "sub_tol": 0.0}
