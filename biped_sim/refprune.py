"""Reference-count pruning of borrowed arguments, a pass over the LLVM IR numba builds.

numba's calling convention lends a compiled function its arguments: the caller holds a
reference to every record (structref) and array it passes for as long as the call lasts.
Inside, numba's lowering counts the argument up where it binds it to a local (an atomic add
on the owner's counter, ``NRT_incref``) and down where the local dies (``NRT_decref``), one
pair on every path through the function.  numba's own pruning pass removes such a pair only
when the two meet in a simple pattern (one block, a diamond, a fan-out with no loop between
them); across a loop, which is where the kernels hold their records, the pair stays.  The
closed loop's period made 87 such counts on records that numba could not prune (session 14,
``biped_sim`` kernels), each an atomic add or subtract.

This pass removes every count on an argument whose reference the function provably does not
keep: the argument's pointer is used only to read through it (``getelementptr``, ``load``),
compared (``icmp``), handed to another function (which, by the same convention, counts
what it keeps itself) or counted (``NRT_incref``/``NRT_decref`` on exactly that argument).
Stored anywhere, returned, merged in a ``phi``/``select``, put into an aggregate, turned
into an integer or touched any other way, the argument keeps all its counts.  Then the
function's own counts on it add up to zero on every path (numba's leak on a raise path
becomes no count at all), and the caller's reference keeps the object alive throughout,
so removing them changes no count anyone sees after the call.

It runs on each library's module just before numba's module optimisation
(``CPUCodeLibrary._optimize_final_module``: inlining, numba's own pruning, LLVM -O3), when
the library's functions have had their function-level passes (so a local bound to an
argument is the argument's own SSA value) and the libraries it calls are linked in, already
pruned.  The arithmetic is untouched: the same bits (``test/test_refprune.py``; the five
default walks, README "Speed").

``VLA_BIPED_ARG_PRUNE=0`` turns the pass off for a process (``1``, the default, on); the
setting is part of the numba cache folder's key (:mod:`biped_sim`).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import re
import sys
from dataclasses import dataclass


@dataclass
class PruneStats:
    """What the pass removed and left, summed over the compiles it saw."""
    functions: int = 0          # functions with at least one argument pruned
    arguments: int = 0          # arguments whose counts were removed
    operations: int = 0         # NRT_incref/NRT_decref calls removed
    kept: int = 0               # counted arguments left as they were (the pointer escapes)


STATS = PruneStats()

_IDENT = r"(?:%[-\w.$]+|%\"[^\"]*\")"
_NRT_OP = re.compile(r"^(?:(?:tail|musttail|notail) )?call void @NRT_(?:incref|decref)\(ptr (?:noundef )?(" + _IDENT
                     + r")\)")
_CALL = re.compile(r"^(?:%\S+ = )?(?:(?:tail|musttail|notail) )?call ")
# the callee: the first name directly followed by its argument list
_CALLEE = re.compile(r"\s(@[-\w.$]+|@\"[^\"]*\"|%[-\w.$]+|%\"[^\"]*\")\(")
# the NRT functions that only read a meminfo (anything else of NRT's may count or free)
_NRT_READERS = ("@NRT_MemInfo_data_fast", "@NRT_MemInfo_data")


def enabled_from_env() -> bool:
    """``VLA_BIPED_ARG_PRUNE``: unset or ``1`` on, ``0`` off; anything else is refused."""
    v = os.environ.get("VLA_BIPED_ARG_PRUNE", "1").strip()
    if v not in ("0", "1"):
        raise ValueError(f"VLA_BIPED_ARG_PRUNE must be 0 or 1, got {v!r}")
    return v == "1"


def _split_params(header: str) -> list[str]:
    """The names of the ``ptr`` parameters of a ``define`` line."""
    m = re.search(r"@(?:\"[^\"]*\"|[-\w.$]+)\(", header)
    if m is None:
        raise ValueError(f"no function name in {header[:80]!r}")
    depth, params, cur = 0, [], []
    for ch in header[m.end():]:
        if ch in "([{<":
            depth += 1
        elif ch in ")]}>":
            if depth == 0:
                params.append("".join(cur))
                break
            depth -= 1
        elif ch == "," and depth == 0:
            params.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    names = []
    for p in params:
        words = p.split()
        if len(words) >= 2 and words[0] == "ptr" and words[-1].startswith("%"):
            names.append(words[-1])
    return names


def _use_is_borrow(line: str, name: str) -> bool:
    """Whether ``line``'s use of the pointer ``name`` (not a count on it) keeps no reference."""
    s = line.strip()
    p = re.escape(name) + r"(?![-\w.$])"
    if re.match(r"^%\S+ = getelementptr\b[^,]*, ptr " + p, s):
        return len(re.findall(p, s)) == 1          # the base only, not an index
    if re.match(r"^%\S+ = load (?:volatile )?[^,]*, ptr " + p, s):
        return True
    if re.match(r"^%\S+ = icmp (?:eq|ne) ptr ", s):
        return True
    if _CALL.match(s):
        m = _CALLEE.search(s)
        if m is None:
            return False
        callee = m.group(1)
        if callee.startswith("%"):                   # an indirect call: the pointer may be the callee
            return False
        if callee.startswith(("@NRT_", "@nrt_")) and callee not in _NRT_READERS:
            return False
        return True
    return False


def _prune_function(lines: list[str], stats: PruneStats) -> list[str]:
    try:
        params = _split_params(lines[0])
    except ValueError:
        return lines
    body = lines[1:]
    drop: set[int] = set()
    for name in params:
        if name in ("%retptr", "%excinfo"):
            continue
        tok = re.compile(re.escape(name) + r"(?![-\w.$])")
        ops, borrowed = [], True
        for i, line in enumerate(body):
            if not tok.search(line):
                continue
            m = _NRT_OP.match(line.strip())
            if m and m.group(1) == name:
                ops.append(i)
            elif not _use_is_borrow(line, name):
                borrowed = False
                break
        if not ops:
            continue
        if borrowed:
            drop.update(ops)
            stats.arguments += 1
            stats.operations += len(ops)
        else:
            stats.kept += 1
    if not drop:
        return lines
    stats.functions += 1
    return [lines[0]] + [line for i, line in enumerate(body) if i not in drop]


def prune_ir(text: str, stats: PruneStats | None = None) -> str:
    """The LLVM IR module ``text`` with the counts on borrowed arguments removed (see the
    module docstring); ``stats`` (default: this process's :data:`STATS`) is added to."""
    stats = STATS if stats is None else stats
    out: list[str] = []
    fn: list[str] | None = None
    for line in text.split("\n"):
        if fn is None:
            if line.startswith("define "):
                fn = [line]
            else:
                out.append(line)
        else:
            fn.append(line)
            if line == "}":
                out.extend(_prune_function(fn, stats))
                fn = None
    if fn is not None:                               # not a whole function: leave it
        out.extend(fn)
    return "\n".join(out)


_installed = False


def install() -> None:
    """Run :func:`prune_ir` on every library numba finalises in this process, before its
    module optimisation.  Idempotent."""
    global _installed
    if _installed:
        return
    import warnings

    import llvmlite.binding as llvm
    from numba.core import codegen

    original = getattr(codegen.CPUCodeLibrary, "_optimize_final_module", None)
    if original is None:
        # a private hook of numba (0.68.1 pinned): without it the kernels are the same,
        # only with numba's own counts
        warnings.warn("biped_sim.refprune: this numba has no CPUCodeLibrary._optimize_final_module; "
                      "the pass is not installed", RuntimeWarning, stacklevel=2)
        _installed = True
        return

    def _optimize_final_module(self):
        module = self._final_module
        text = str(module)
        if "@NRT_incref" in text:
            pruned = prune_ir(text)
            if pruned != text:
                new = llvm.parse_assembly(pruned)
                new.name = module.name
                new.verify()
                self._final_module = new
        original(self)

    codegen.CPUCodeLibrary._optimize_final_module = _optimize_final_module
    _installed = True


class _InstallAfterCodegen(importlib.abc.MetaPathFinder):
    """Finds numba's codegen module as the path finder does, and has its loader run
    :func:`install` right after the module is executed (before anything can compile)."""

    def find_spec(self, name, path, target=None):
        if name != "numba.core.codegen":
            return None
        sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is not None and spec.loader is not None:
            exec_module = spec.loader.exec_module

            def exec_then_install(module):
                exec_module(module)
                install()
            spec.loader.exec_module = exec_then_install
        return spec


def install_when_numba_loads() -> None:
    """:func:`install` now if numba's codegen is loaded, otherwise as soon as it is, so that
    importing :mod:`biped_sim` does not import numba (0.3 s) for what compiles nothing (the
    CLI's help, ``biped topic``, loading a model file)."""
    if "numba.core.codegen" in sys.modules:
        install()
    elif not any(isinstance(f, _InstallAfterCodegen) for f in sys.meta_path):
        sys.meta_path.insert(0, _InstallAfterCodegen())
