"""The package's shape: what imports what, and that the runtime runs without the compiler."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "lapsim"
MODULES = sorted(PACKAGE.rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _subpackage(module: str) -> str:
    """The public face that owns a module: ``lapsim.solvers.qss._solver`` -> ``lapsim.solvers.qss``."""
    parts = module.split(".")
    for i, part in enumerate(parts):
        if part.startswith("_") and not part.startswith("__"):
            return ".".join(parts[:i])
    return module


def _imports(path: Path, top_level_only: bool):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.level:
            package = _module_name(path) if path.name == "__init__.py" else _module_name(path).rsplit(".", 1)[0]
            base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
            yield (f"{base}.{node.module}" if node.module else base), [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno


def test_no_module_reaches_into_another_subpackage_private_parts():
    offences = []
    for path in MODULES:
        owner = _subpackage(_module_name(path))
        for module, names, line in _imports(path, top_level_only=False):
            if not module.startswith("lapsim"):
                continue
            target = _subpackage(module)
            if target != owner and target != "lapsim" and module != target:
                offences.append(f"{path.relative_to(PACKAGE)}:{line} imports private module {module}")
            if target != owner:
                offences += [f"{path.relative_to(PACKAGE)}:{line} imports private name {module}.{n}"
                             for n in names if n.startswith("_") and n != "__version__"]
    assert offences == []


def test_no_module_imports_another_modules_underscore_name():
    """Issue 10: a helper that other modules use has a public name in its (private) module;
    importing a private module of one's own subpackage (``from lapsim.calibrate import _lsq``)
    is fine."""
    def is_module(module: str, name: str) -> bool:
        folder = PACKAGE.parent.joinpath(*module.split("."))
        return (folder / f"{name}.py").is_file() or (folder / name / "__init__.py").is_file()

    offences = [f"{path.relative_to(PACKAGE)}:{line} imports {module}.{n}"
                for path in MODULES for module, names, line in _imports(path, top_level_only=False)
                if module.startswith("lapsim")
                for n in names if n.startswith("_") and not n.startswith("__") and not is_module(module, n)]
    assert offences == [], "\n".join(offences)


def test_subpackages_import_each_other_without_cycles():
    graph: dict[str, set[str]] = {}
    for path in MODULES:
        owner = _subpackage(_module_name(path))
        for module, _, _ in _imports(path, top_level_only=True):
            if module.startswith("lapsim.") and _subpackage(module) != owner:
                graph.setdefault(owner, set()).add(_subpackage(module))
    state: dict[str, int] = {}

    def visit(node, trail):
        if state.get(node) == 1:
            raise AssertionError("import cycle: " + " -> ".join(trail + [node]))
        if state.get(node) == 2:
            return
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            visit(nxt, trail + [node])
        state[node] = 2

    for node in sorted(graph):
        visit(node, [])


# Verifies the claim that a user who only runs FMUs does not need pymoca or casadi: the
# compiler's packages are made unimportable, then a QSS lap and an FMU driver lap are run.
_WITHOUT_COMPILER = textwrap.dedent("""
    import importlib.abc, sys
    class NoCompiler(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in ("casadi", "pymoca"):
                raise ImportError(f"No module named {name!r}", name=name)
    sys.meta_path.insert(0, NoCompiler())
    from lapsim.model import EXAMPLE_TRACK, EXAMPLE_VEHICLE, load_track, load_vehicle
    from lapsim.solvers.qss import solve_qss
    from lapsim.solvers.fmu import drive_lap
    import lapsim.calibrate, lapsim.logs, lapsim.reporting, lapsim.analysis, lapsim.identify, lapsim.cli
    track, car = load_track(EXAMPLE_TRACK), load_vehicle(EXAMPLE_VEHICLE)
    qss, fmu = solve_qss(track, car), drive_lap(track, car)
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("casadi", "pymoca"))
    print(f"{qss.lap_time:.6f} {fmu.lap_time:.6f} {loaded}")
""")


@pytest.mark.slow
def test_runtime_laps_without_pymoca_and_casadi():
    done = subprocess.run([sys.executable, "-c", _WITHOUT_COMPILER], capture_output=True, text=True,
                          timeout=300, cwd=PACKAGE.parents[1])
    assert done.returncode == 0, done.stderr
    qss_time, fmu_time, loaded = done.stdout.split(maxsplit=2)
    assert loaded.strip() == "[]"
    assert abs(float(fmu_time) / float(qss_time) - 1.0) < 0.01


def test_building_without_the_compiler_is_a_one_line_error():
    script = _WITHOUT_COMPILER.split("from lapsim.model")[0] + textwrap.dedent("""
        import sys
        from lapsim.cli import main
        sys.exit(main(["build-fmu", "--out", "/tmp/never-written.fmu"]))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=PACKAGE.parents[1])
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "build extra" in lines[0] and "Traceback" not in done.stderr


def test_one_geodesy_implementation():
    """Latitude/longitude become metres in one place (issue 10: laps and track had two rules that
    differed by 1e-5 relative, so a log's lap gate and its circuit disagreed by centimetres)."""
    owners = sorted(p.relative_to(PACKAGE).as_posix() for p in MODULES
                    if "6378137" in p.read_text(encoding="utf-8"))
    assert owners == ["model/_geodesy.py"]


MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 120


def _functions(node, prefix=""):
    """(qualified name, first line, length in lines) of every function and method below ``node``."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield prefix + child.name, child.lineno, child.end_lineno - child.lineno + 1
        scope = isinstance(child, (ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
        yield from _functions(child, f"{prefix}{child.name}." if scope else prefix)


def test_modules_and_functions_stay_small():
    """Issue 10: every module at most 800 lines, every function or method at most 120 (a larger
    one is split by idea, its code moved unchanged)."""
    offenders = []
    for path in MODULES:
        text = path.read_text(encoding="utf-8")
        where = path.relative_to(PACKAGE).as_posix()
        lines = len(text.splitlines())
        if lines > MAX_MODULE_LINES:
            offenders.append(f"{where}: module of {lines} lines (at most {MAX_MODULE_LINES})")
        offenders += [f"{where}:{line} {name}: {length} lines (at most {MAX_FUNCTION_LINES})"
                      for name, line, length in _functions(ast.parse(text)) if length > MAX_FUNCTION_LINES]
    assert not offenders, "too large:\n" + "\n".join(offenders)


#: where a unit literal belongs: units.py defines them, the textbook's data are the book's own figures
UNIT_LITERAL_HOMES = {"units.py", "textbook/_book.py"}
#: numbers that are a unit in disguise: km/h per m/s and its inverse, the unit g, rpm <-> rad/s
_UNIT_NUMBERS = {3.6: "3.6 (km/h: lapsim.units.KMH)", 1 / 3.6: "1/3.6 (km/h: lapsim.units.KMH)",
                 9.80665: "9.80665 (the unit g: lapsim.units.G0)",
                 2 * 3.141592653589793 / 60: "2 pi/60 (rpm: lapsim.units.RPM)",
                 60 / (2 * 3.141592653589793): "60/(2 pi) (rpm: 1 / lapsim.units.RPM)"}
#: rpm factors written out (on ast.unparse of an arithmetic expression)
_PI = r"(?:math|np|numpy)\.pi"
_RPM_FACTORS = [rf"\b60(?:\.0*)? / \(2(?:\.0*)? \* {_PI}\)", rf"\b2(?:\.0*)? \* {_PI} / 60\b",
                rf"{_PI} / 30\b", rf"\b30(?:\.0*)? / {_PI}", rf"{_PI} \* 2(?:\.0*)? / 60\b"]


def _unit_literals(text: str):
    """(line, what) of every unit literal in the code of a module: numbers and arithmetic only,
    so comments and docstrings may name them; expressions inside f-strings are included."""
    import math
    import re

    found = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Constant) and type(node.value) is float:
            found.update((node.lineno, what) for number, what in _UNIT_NUMBERS.items()
                         if math.isclose(node.value, number, rel_tol=1e-4))
        elif isinstance(node, ast.BinOp):
            code = ast.unparse(node)
            found.update((node.lineno, f"{match.group(0)} (rpm: lapsim.units.RPM)")
                         for match in (re.search(pattern, code) for pattern in _RPM_FACTORS) if match)
    return sorted(found)


def test_units_are_written_once():
    """Issue 10: km/h, the unit g and rpm are lapsim.units.KMH, G0 and RPM; no module writes the
    number itself (the car's own gravity is Vehicle.gravity, model._vehicle.DEFAULT_GRAVITY)."""
    offenders = [f"{path.relative_to(PACKAGE).as_posix()}:{line} {what}"
                 for path in MODULES if path.relative_to(PACKAGE).as_posix() not in UNIT_LITERAL_HOMES
                 for line, what in _unit_literals(path.read_text(encoding="utf-8"))]
    assert not offenders, "unit literals outside lapsim/units.py:\n" + "\n".join(offenders)


def test_the_unit_literal_check_sees_code_not_prose():
    code = textwrap.dedent('''
        """Speeds in km/h are m/s * 3.6; 9.80665 m/s^2 is one g."""
        import math
        import numpy as np
        # 60 / (2 * math.pi) rpm per rad/s
        a = v * 3.6
        b = f"{v / 3.6:.0f} km/h at {w * 60.0 / (2.0 * math.pi):.0f} rpm"
        c = rpm * np.pi / 30
        d = 2 * math.pi / 60.0
        e = a_y / 9.80665
        f = "3.6"
        g = 3.61 + 36 + 60 / 2
    ''')
    assert [line for line, _ in _unit_literals(code)] == [6, 7, 7, 8, 9, 10]


def test_every_subpackage_says_what_it_is_for_and_exports_its_names():
    """Issue 10: each subpackage's __init__ has a docstring and an __all__ whose names it defines,
    imports, or holds as a subpackage (lapsim.build's compiler names come from its __getattr__)."""
    offenders = []
    for path in sorted(PACKAGE.rglob("__init__.py")):
        if path.parent == PACKAGE:
            continue   # the top package holds only __version__
        where = path.relative_to(PACKAGE).as_posix()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if ast.get_docstring(tree) is None:
            offenders.append(f"{where}: no docstring")
        exported = [node.value for node in tree.body if isinstance(node, ast.Assign)
                    and any(getattr(t, "id", None) == "__all__" for t in node.targets)]
        if not exported:
            offenders.append(f"{where}: no __all__")
            continue
        names = ast.literal_eval(exported[0])
        if len(names) != len(set(names)):
            offenders.append(f"{where}: __all__ lists a name twice")
        defined = {n for n in names if (path.parent / n).is_dir()} | {
            a.asname or a.name for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))
            for a in node.names} | {
            getattr(t, "id", None) for node in tree.body if isinstance(node, ast.Assign) for t in node.targets} | {
            node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}
        lazy = any(isinstance(node, ast.FunctionDef) and node.name == "__getattr__" for node in tree.body)
        offenders += [f"{where}: __all__ names {n!r}, which it does not define" for n in names
                      if n not in defined and not lazy]
    assert not offenders, "\n".join(offenders)


#: function-local imports that are allowed: the optional compiler and cluster (a guard), and the
#: imports that would close a cycle if they were at the top (module, imported module)
OPTIONAL_DEPENDENCIES = {"casadi", "pymoca", "distributed"}
LOCAL_IMPORTS_ALLOWED = {
    ("analysis/_circuit.py", "lapsim.calibrate"),    # calibrate imports analysis
    ("reporting/_html.py", "lapsim.analysis"),       # analysis imports reporting
    ("calibrate/_diagnose.py", "lapsim.build"),      # build_fmu: the build extra (pymoca, casadi)
}
#: cli/ imports each command's libraries when the command runs (start-up time of ``lapsim --help``)
LAZY_IMPORT_FOLDERS = ("cli/",)


def test_imports_are_at_the_module_top():
    """Issue 10: imports at the module top unless an optional dependency needs a guard (or the
    import would close a cycle: the list above); the command line is exempt."""
    offenders = []
    for path in MODULES:
        where = path.relative_to(PACKAGE).as_posix()
        if where.startswith(LAZY_IMPORT_FOLDERS):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        functions = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        for node in {id(n): n for f in functions for n in ast.walk(f)
                     if isinstance(n, (ast.Import, ast.ImportFrom))}.values():
            modules = ([a.name for a in node.names] if isinstance(node, ast.Import)
                       else [node.module or ""] if node.level == 0 else [f"(relative) {node.module}"])
            for module in modules:
                if module.split(".")[0] in OPTIONAL_DEPENDENCIES or (where, module) in LOCAL_IMPORTS_ALLOWED:
                    continue
                offenders.append(f"{where}:{node.lineno} imports {module} inside a function")
    assert not offenders, "\n".join(sorted(offenders))
