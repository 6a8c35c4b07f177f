"""The contact kernel's stage modules (biped_sim/contact/): their imports form the documented
chain (each module imports only the stages listed before it in the package docstring, so
there is no cycle), every file stays under the source size limit, and the package exports
the names the rest of the code reads as ``C.<name>``; the records of a step (contact.state,
the closed loop's chunk) document every field and ``Modes`` names the mode slots."""

import ast
import re
from pathlib import Path

import numpy as np

import biped_sim.contact as C

PKG = Path(C.__file__).parent
ROOT = PKG.parent.parent


def _documented_order():
    """The stage modules in the order of the package docstring's table."""
    return re.findall(r"^``(\w+)``\s", C.__doc__, flags=re.M)


def _stage_imports(path):
    """The sibling modules a module imports (``from .x import ...``)."""
    tree = ast.parse(path.read_text())
    return {node.module for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module}


def test_the_docstring_lists_every_stage_module_once():
    order = _documented_order()
    files = sorted(p.stem for p in PKG.glob("*.py") if p.stem != "__init__")
    assert sorted(order) == files and len(set(order)) == len(order)


def test_each_stage_imports_only_the_stages_before_it():
    order = _documented_order()
    for i, name in enumerate(order):
        deps = _stage_imports(PKG / f"{name}.py")
        later = deps - set(order[:i])
        assert not later, f"contact/{name}.py imports {sorted(later)}, listed after it (or itself)"


def test_stage_files_stay_under_the_size_limit():
    for p in PKG.glob("*.py"):
        n = len(p.read_text().splitlines())
        assert n < 800, f"{p.name}: {n} lines"


def test_the_package_exports_what_the_code_reads():
    used = set()
    for pkg in ("biped_sim", "biped_control", "biped_vision", "vla_biped", "test"):
        for f in (ROOT / pkg).rglob("*.py"):      # (a folder that is not there yields nothing)
            text = f.read_text()
            if re.search(r"import contact as C\b", text):
                used |= {n.attr for n in ast.walk(ast.parse(text))
                         if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "C"}
    assert used, "no user of biped_sim.contact found"
    missing = sorted(n for n in used if not hasattr(C, n))
    assert not missing, missing


def test_the_step_records_document_every_field():
    """HybridState and Scratch name each field at the start of a line of their docstring; the
    closed loop's chunk records give each field a comment."""
    import inspect

    import biped_control.loop as L

    for rec in (C.HybridState, C.Scratch):
        missing = [f for f in rec._fields if not re.search(rf"^\s*{f}\s", rec.__doc__, flags=re.M)]
        assert not missing, f"{rec.__name__}: {missing} undocumented"
    for rec in (L.ControlInputs, L.VisionInputs, L.ControlFrames, L.ChunkOutputs):
        src = inspect.getsource(rec)
        missing = [f for f in rec._fields if not re.search(rf"^\s*{f}: .*# \S", src, flags=re.M)]
        assert not missing, f"{rec.__name__}: {missing} undocumented"


def test_modes_name_the_mode_slots():
    a = np.zeros(C.MODE_LEN, dtype=np.int64)
    m = C.Modes(a)
    names = {"support_slipping": C.M_Y1, "support_point": C.M_Q1, "support_slip_sign": C.M_SS, "free_toe": C.M_CT,
             "free_heel": C.M_CH, "free_tangential": C.M_FT, "free_slip_sign": C.M_FS, "stick_point": C.M_AP,
             "airborne": C.M_AIRBORNE, "just_left": C.M_JUSTLEFT, "pulled": C.M_PULL,
             "slip_blocked": C.M_SLIPBLOCK, "held": C.M_HOLD}
    assert len(set(names.values())) == C.M_STOP     # every slot before the stops, once
    for name, slot in names.items():
        setattr(m, name, -1)
        assert a[slot] == -1 and getattr(m, name) == -1 and np.count_nonzero(a) == 1
        a[:] = 0
    m.set_stop(3, 1)
    assert a[C.M_STOP + 3] == 1 and m.stop(3) == 1
    a[:] = 0
    assert not m.free_contact and not m.free_slips
    m.free_heel, m.free_tangential = 1, C.SLIP
    assert m.free_contact and m.free_slips
