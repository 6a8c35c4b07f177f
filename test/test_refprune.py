"""The pruning of reference counts on borrowed arguments (biped_sim.refprune).

Unit tests on hand-written IR (what is removed, what must stay), then compiled functions in
fresh processes: the counts are gone from the final code only with the pass on (the pass
off is the control), and the reference counts an object has after the calls are the same.
"""

from __future__ import annotations

import re
import textwrap

import llvmlite.binding as llvm
import pytest
from support.fresh import run_fresh

from biped_sim import _numba_cache_dir
from biped_sim.refprune import PruneStats, enabled_from_env, prune_ir

_HEAD = "define i32 @f(ptr noalias captures(none) %retptr, ptr noalias captures(none) %excinfo, ptr %arg.r.0, " \
        "ptr %arg.a.0, ptr %arg.a.4, i64 %arg.n) {"
_TAIL = """
declare void @NRT_incref(ptr)
declare void @NRT_decref(ptr)
declare void @NRT_MemInfo_call_dtor(ptr)
declare i32 @g(ptr, ptr)
"""


def _module(body: str, head: str = _HEAD) -> str:
    return f"{head}\n{textwrap.dedent(body).strip()}\n}}\n{_TAIL}"


# the record %arg.r.0 and the array %arg.a.0 are counted up on entry and down at both exits,
# with a loop between them (the shape numba's own pruning leaves alone); the record is read
# through, compared and passed on, the array's data pointer is read
_BORROW = """
B0:
  tail call void @NRT_incref(ptr %arg.r.0)
  tail call void @NRT_incref(ptr %arg.a.0)
  %d = getelementptr i8, ptr %arg.r.0, i64 24
  %v = load ptr, ptr %d, align 8
  %z = icmp eq ptr %arg.r.0, null
  br label %loop
loop:
  %i = phi i64 [ 0, %B0 ], [ %i1, %loop ]
  %x = load double, ptr %arg.a.4, align 8
  %i1 = add i64 %i, 1
  %c = icmp slt i64 %i1, %arg.n
  br i1 %c, label %loop, label %after
after:
  %s = call i32 @g(ptr %arg.r.0, ptr %v)
  br i1 %z, label %early, label %exit
early:
  tail call void @NRT_decref(ptr %arg.a.0)
  tail call void @NRT_decref(ptr %arg.r.0)
  ret i32 1
exit:
  tail call void @NRT_decref(ptr %arg.r.0)
  tail call void @NRT_decref(ptr %arg.a.0)
  ret i32 0
"""


def _ops(text: str, name: str) -> int:
    return sum(1 for line in text.splitlines()
               if ("@NRT_incref(" in line or "@NRT_decref(" in line) and f"ptr {name})" in line)


def test_counts_on_borrowed_arguments_are_removed_and_the_module_still_verifies():
    src = _module(_BORROW)
    stats = PruneStats()
    out = prune_ir(src, stats)
    assert _ops(src, "%arg.r.0") == 3 and _ops(src, "%arg.a.0") == 3
    assert _ops(out, "%arg.r.0") == 0 and _ops(out, "%arg.a.0") == 0
    assert stats == PruneStats(functions=1, arguments=2, operations=6, kept=0)
    # everything else is untouched
    assert [line for line in src.splitlines() if not re.search(r"call void @NRT_\w+\(ptr %arg\.", line)] \
        == out.splitlines()
    llvm.parse_assembly(out).verify()


@pytest.mark.parametrize("use", [
    "store ptr %arg.r.0, ptr %retptr, align 8",                          # returned (a new reference)
    "%p = select i1 %z, ptr %arg.r.0, ptr null",                          # merged with another pointer
    "%t = insertvalue { ptr, i64 } undef, ptr %arg.r.0, 0",               # put into an aggregate
    "%k = ptrtoint ptr %arg.r.0 to i64",                                  # turned into an integer
    "call void @NRT_MemInfo_call_dtor(ptr %arg.r.0)",                     # given to NRT (may free it)
    "store i64 1, ptr %arg.r.0, align 8",                                 # written (its counter is there)
])
def test_an_argument_that_escapes_keeps_its_counts(use):
    body = _BORROW.replace("  %z = icmp eq ptr %arg.r.0, null\n", f"  %z = icmp eq ptr %arg.r.0, null\n  {use}\n")
    src = _module(body)
    stats = PruneStats()
    out = prune_ir(src, stats)
    assert _ops(out, "%arg.r.0") == 3          # kept, all three
    assert _ops(out, "%arg.a.0") == 0          # the other argument is judged on its own
    assert (stats.arguments, stats.kept) == (1, 1)


def test_a_phi_keeps_the_counts():
    body = _BORROW.replace("  %i = phi i64", "  %q = phi ptr [ %arg.r.0, %B0 ], [ %q, %loop ]\n  %i = phi i64")
    out = prune_ir(_module(body), PruneStats())
    llvm.parse_assembly(out).verify()
    assert _ops(out, "%arg.r.0") == 3


def test_the_switch_is_validated_and_keys_the_cache(monkeypatch):
    monkeypatch.setenv("VLA_BIPED_ARG_PRUNE", "yes")
    with pytest.raises(ValueError, match="'yes'"):
        enabled_from_env()
    monkeypatch.setenv("VLA_BIPED_ARG_PRUNE", "0")
    assert enabled_from_env() is False
    monkeypatch.delenv("VLA_BIPED_ARG_PRUNE")
    assert enabled_from_env() is True
    assert _numba_cache_dir(1000, True) != _numba_cache_dir(1000, False)


# a record read across a loop with an early exit and a call out: numba's own pruning leaves
# its arguments' counts in place; ``keeper`` returns its record (a new reference it must
# keep counting)
_PROBE = r'''
import re, sys
import biped_sim
import numba as nb
import numpy as np
from numba.core import types
from numba.core.unsafe.refcount import get_refcount
from numba.experimental import structref

@structref.register
class BoxType(types.StructRef):
    pass

class Box(structref.StructRefProxy):
    pass

structref.define_proxy(Box, BoxType, ["x", "y"])

@nb.njit(inline="never")
def heavy(r, q):
    x = r.x
    for i in range(q.shape[0]):
        x[i] = np.sin(q[i]) * r.y
        if x[i] > 10.0:
            raise ValueError("too big")

@nb.njit
def reader(r, q, w):
    x = w.x
    same = True
    for i in range(q.shape[0]):
        if x[i] != q[i]:
            same = False
            break
    if same:
        return 1
    heavy(r, q)
    for i in range(q.shape[0]):
        x[i] = q[i]
    return 0

@nb.njit
def keeper(r, q):
    for i in range(q.shape[0]):
        r.x[i] += q[i]
    return r

@nb.njit
def drive(r, q, w, n):
    r0, w0 = get_refcount(r), get_refcount(w)
    s = 0
    for k in range(n):
        q[0] = k
        s += reader(r, q, w)
    r1, w1 = get_refcount(r), get_refcount(w)
    kept = keeper(r, q)
    r2 = get_refcount(r)
    return s, r1 - r0, w1 - w0, r2 - r0, kept.y

r, w = Box(np.ones(4), 2.0), Box(np.ones(4), 1.0)
q = np.zeros(4)
print("drive", *drive(r, q, w, 50))
ir = reader.inspect_llvm(reader.signatures[0])
fn = [f for f in re.split(r"\n(?=define )", ir) if re.match(r"define [^@]*@_ZN8__main__\d+reader", f)][0]
print("argument counts", sum(1 for l in fn.splitlines() if re.search(r"@NRT_(incref|decref)\(ptr %arg\.", l)))
print("stats", biped_sim.refprune.STATS.arguments)
'''


def _probe(tmp_path, prune: str) -> dict[str, list[str]]:
    out = run_fresh(_PROBE, env={"VLA_BIPED_ARG_PRUNE": prune, "NUMBA_CACHE_DIR": str(tmp_path / f"cache{prune}")})
    assert out.returncode == 0, out.stderr
    return {line.split()[0]: line.split()[1:] for line in out.stdout.splitlines() if line.strip()}


def test_compiled_counts_go_and_the_objects_counts_stay(tmp_path):
    on, off = _probe(tmp_path, "1"), _probe(tmp_path, "0")
    # the control: numba alone keeps the counts on reader's arguments
    assert int(off["argument"][1]) > 0
    assert int(on["argument"][1]) == 0
    assert int(on["stats"][0]) > 0 and int(off["stats"][0]) == 0
    for res in (on, off):
        s, dr, dw, dk, y = res["drive"]
        # the same results; the borrowed records' counts are back where they were after 50
        # calls, and the record ``keeper`` returned holds one more
        assert (s, dr, dw, dk, y) == ("0", "0", "0", "1", "2.0")


_LOAD_ORDER = r'''
import sys
first = sys.argv[1]
if first == "numba":
    import numba
import biped_sim
from biped_sim import refprune
print("numba_after_biped_sim", "numba" in sys.modules)
import numba.core.codegen as cg
print("installed", refprune._installed, cg.CPUCodeLibrary._optimize_final_module.__module__)
'''


@pytest.mark.parametrize("first", ["biped_sim", "numba"])
def test_the_pass_is_installed_whichever_loads_first_and_biped_sim_alone_loads_no_numba(first):
    out = run_fresh(_LOAD_ORDER, first, unset=("VLA_BIPED_ARG_PRUNE",), timeout=120)
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert lines["numba_after_biped_sim"] == ("True" if first == "numba" else "False")
    assert lines["installed"] == "True biped_sim.refprune"
