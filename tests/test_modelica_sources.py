"""The Modelica sources against a second, independent parser (modparc) and the library's
conventions a real tool checks: documented classes, bound inputs, fixed states, experiments."""

import re

import modparc
import pytest

from lapsim.build import LIBRARY_NAME, MODELICA_DIR, source_files

LIBRARY = MODELICA_DIR / LIBRARY_NAME
FILES = source_files(LIBRARY)
IDS = [str(p.relative_to(LIBRARY)) for p in FILES]


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_modparc_parses_every_file(path):
    assert modparc.parse(path.read_text(encoding="utf-8")) is not None


def test_modparc_rejects_a_syntax_error():
    # the control: the parser really checks (a missing semicolon after a declaration)
    with pytest.raises(Exception):
        modparc.parse("within LapSim;\nmodel Bad\n  Real x(start = 1)\nequation\n  der(x) = -x;\nend Bad;\n")


@pytest.mark.parametrize("path", FILES, ids=IDS)
def test_every_class_documents_its_governing_equation_or_purpose(path):
    text = path.read_text(encoding="utf-8")
    assert re.search(r'annotation\s*\(.*Documentation\s*\(\s*info\s*=\s*"<html>', text, flags=re.S), path.name
    if "/Components/" in path.as_posix() and path.name != "package.mo":
        assert "<pre>" in re.search(r'info\s*=\s*"(.*?)"', text, flags=re.S).group(1), "no equation shown"


ASSEMBLIES = [p for p in FILES if p.parent.name in ("Vehicles", "Examples")]


@pytest.mark.parametrize("path", ASSEMBLIES, ids=[p.name for p in ASSEMBLIES])
def test_component_inputs_are_bound_by_modifiers_not_equations(path):
    """In an assembly, an equation whose left side is a component's variable (car.gear = ...)
    sets an input that a real tool wants as a binding modifier (car(gear = ...)); ports are
    joined by connect() instead."""
    text = re.sub(r"//[^\n]*", "", path.read_text(encoding="utf-8"))
    equations = text.split("equation", 1)[1] if "equation" in text else ""
    assert not re.findall(r"^\s*[A-Za-z_]\w*\.\w+\s*=", equations, flags=re.M)


def test_vehicles_have_an_experiment_and_fixed_states():
    for name in ("PointMassCar", "ExtendedCar"):
        assert re.search(r"experiment\s*\(\s*StartTime", (LIBRARY / "Vehicles" / f"{name}.mo").read_text())
    partial = (LIBRARY / "Vehicles" / "PartialCar.mo").read_text()
    for state in ("v", "s"):
        assert re.search(rf"\b{state}\(start = 0, fixed = true\)", partial)
