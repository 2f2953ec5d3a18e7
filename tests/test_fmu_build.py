"""The Modelica -> FMU build: interface contract, validation, staleness, reproducibility, errors."""

import shutil
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmpy.validation import validate_fmu

from lapsim.build import DEFAULT_MODEL, HASH_MEMBER, build_fmu, build_fmus, default_fmu_path, fmu_source_hash, generation_date
from lapsim.errors import BuildError, FmuError
from lapsim.solvers.fmu import CarFmu, check_fmu_current
from lapsim.build import LIBRARY_NAME, MODELICA_DIR, source_hash

LIBRARY = MODELICA_DIR / LIBRARY_NAME
COMMITTED = default_fmu_path()

PARAMETERS = (
    ["mass", "drag_coefficient", "frontal_area", "air_density", "driveline_efficiency",
     "rolling_resistance_u0", "rolling_resistance_u1", "wheel_radius", "final_drive_ratio",
     "rev_limit", "gravity"]
    + [f"gear_ratio[{i}]" for i in range(1, 7)]
    + [f"engine_speed_table[{i}]" for i in range(1, 17)]
    + [f"engine_torque_table[{i}]" for i in range(1, 17)]
)
OUTPUTS = ["v", "s", "a_x", "engine_speed", "engine_torque", "traction_force", "drag_force", "rolling_force"]


VARIANTS = ["LapSim.Vehicles.PointMassCar", "LapSim.Vehicles.ExtendedCar"]


@pytest.mark.parametrize("version", ["3.0", "2.0"])
@pytest.mark.parametrize("model", VARIANTS)
def test_committed_fmus_match_the_modelica_sources(model, version):
    fmu = default_fmu_path(model, version)
    assert fmu.is_file(), f"{fmu} is missing: run lapsim build-fmu --all"
    assert fmu_source_hash(fmu) == source_hash(LIBRARY), "stale FMU: run lapsim build-fmu --all and commit it"


@pytest.mark.parametrize("model", VARIANTS)
def test_committed_fmus_validate_and_dump(model, capsys):
    fmu = str(default_fmu_path(model))
    assert validate_fmu(fmu) == []
    fmpy.dump(fmu)
    out = capsys.readouterr().out
    assert "Model Exchange" in out and "Co-Simulation" in out


def test_interface_contract():
    md = fmpy.read_model_description(str(COMMITTED))
    by_name = {v.name: v for v in md.modelVariables}
    for name in ["throttle", "brake_force", "gear"]:
        assert by_name[name].causality == "input"
    for name in OUTPUTS:
        assert by_name[name].causality == "output", name
    for name in PARAMETERS:
        assert by_name[name].causality == "parameter" and by_name[name].variability == "tunable", name
    states = [d.variable.derivative.name for d in md.derivatives]
    assert sorted(states) == ["s", "v"]
    assert by_name["v"].initial == "exact" and by_name["s"].initial == "exact"
    assert md.numberOfEventIndicators > 0  # abs/min/max/if switches are exposed
    assert by_name["v"].unit == "m/s" and by_name["engine_speed"].unit == "rad/s"


def test_rebuild_leaves_the_committed_fmus_byte_identical(tmp_path, monkeypatch):
    """Both FMI versions, rebuilt from unchanged sources, equal the committed files bit for bit."""
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    outputs = {version: tmp_path / version / "car.fmu" for version in ("3.0", "2.0")}
    build_fmus(DEFAULT_MODEL, outputs)
    for version, path in outputs.items():
        assert validate_fmu(str(path)) == []
        assert path.read_bytes() == default_fmu_path(DEFAULT_MODEL, version).read_bytes(), version
    assert fmu_source_hash(outputs["3.0"]) == source_hash(LIBRARY)


def test_generation_date_comes_from_source_date_epoch_only(monkeypatch):
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    assert generation_date() is None
    with zipfile.ZipFile(COMMITTED) as archive:
        assert "generationDateAndTime" not in archive.read("modelDescription.xml").decode()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1800000000")
    assert generation_date() == "2027-01-15T08:00:00Z"
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(BuildError, match="SOURCE_DATE_EPOCH"):
        generation_date()


def _library_copy(tmp_path) -> Path:
    copy = tmp_path / LIBRARY_NAME
    shutil.copytree(LIBRARY, copy)
    return copy


def test_stale_fmu_is_detected(tmp_path):
    library = _library_copy(tmp_path)
    fmu = tmp_path / "car.fmu"
    shutil.copy(COMMITTED, fmu)
    check_fmu_current(fmu, library)
    engine = library / "Components" / "Engine.mo"
    engine.write_text(engine.read_text().replace("limiter_band = 5", "limiter_band = 6"))
    with pytest.raises(FmuError, match="stale"):
        check_fmu_current(fmu, library)


def test_missing_and_broken_fmu_give_clear_errors(tmp_path):
    with pytest.raises(FmuError, match="not found"):
        CarFmu(tmp_path / "nothing.fmu")
    broken = tmp_path / "broken.fmu"
    broken.write_bytes(b"not a zip")
    with pytest.raises(Exception) as info:
        CarFmu(broken)
    assert isinstance(info.value, (FmuError, BuildError))


def _add_model(library: Path, name: str, text: str) -> str:
    (library / "Examples" / f"{name}.mo").write_text(text)
    return f"{LIBRARY_NAME}.Examples.{name}"


@pytest.mark.parametrize(
    "body, message",
    [
        ("  Real x(start = 1);\nequation\n  der(x) = -x;\n  when x < 0.5 then\n  end when;\n", r"Bad\.mo:6: 'when'"),
        ("  Real x(start = 1);\nequation\n  der(x) = -pre(x);\n", r"Bad\.mo:5: 'pre\(\)'"),
        ("  Real x(start = 1)\nequation\n  der(x) = -x;\n", r"Bad\.mo:\d+: Modelica syntax error"),
    ],
)
def test_unsupported_constructs_name_file_and_line(tmp_path, body, message):
    library = _library_copy(tmp_path)
    model = _add_model(library, "Bad", f"within LapSim.Examples;\nmodel Bad\n{body}end Bad;\n")
    with pytest.raises(BuildError, match=message):
        build_fmu(model, output=tmp_path / "bad.fmu", library=library)
    assert not (tmp_path / "bad.fmu").exists()  # nothing half-written


def test_high_index_system_is_reported(tmp_path):
    # Two masses tied by a position constraint: index 3, needs index reduction.
    library = _library_copy(tmp_path)
    model = _add_model(library, "HighIndex", """within LapSim.Examples;
model HighIndex
  Real x1(start = 0);
  Real v1(start = 0);
  Real x2(start = 0);
  Real v2(start = 0);
  Real f;
equation
  der(x1) = v1;
  der(x2) = v2;
  der(v1) = 1 - f;
  der(v2) = f;
  x1 = x2;
end HighIndex;
""")
    with pytest.raises(BuildError, match="high-index"):
        build_fmu(model, output=tmp_path / "hi.fmu", library=library)


def test_nonlinear_algebraic_loop_is_reported(tmp_path):
    library = _library_copy(tmp_path)
    model = _add_model(library, "Loop", """within LapSim.Examples;
model Loop
  Real x(start = 1);
  Real z;
equation
  der(x) = -z;
  z ^ 3 + z = x;
end Loop;
""")
    with pytest.raises(BuildError, match="nonlinear algebraic loop"):
        build_fmu(model, output=tmp_path / "loop.fmu", library=library)


@pytest.mark.slow
def test_examples_flatten_and_build(tmp_path):
    for name in ["WideOpenThrottle", "CoastDown"]:
        fmu = build_fmu(f"LapSim.Examples.{name}", output=tmp_path / f"{name}.fmu")
        assert validate_fmu(str(fmu)) == []
        md = fmpy.read_model_description(str(fmu))
        assert md.defaultExperiment is not None and float(md.defaultExperiment.stopTime) > 0


def test_fmu_records_the_source_hash_member():
    with zipfile.ZipFile(COMMITTED) as archive:
        assert HASH_MEMBER in archive.namelist()
        root = ET.fromstring(archive.read("modelDescription.xml"))
    assert root.get("version") == f"modelica-sha256:{source_hash(LIBRARY)}"
