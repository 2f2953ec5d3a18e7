"""FMI 2.0 and 3.0, Model Exchange and Co-Simulation: each committed FMU run in fmpy against
the scipy reference of test_fmu_physics, and the binaries checked the way a foreign host
would meet them (bad value references, ISO C, libm, exported symbols, FMU state)."""

import contextlib
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu

from lapsim.build import VARIANTS, default_fmu_path
from test_fmu_physics import PARAMS, SCHEDULE, T_END, fmpy_input, reference_run

VERSIONS = ["3.0", "2.0"]
HEADERS = Path(fmpy.__file__).parent / "c-code"
HOST_SOURCE = Path(__file__).parent / "c" / "fmu_host.c"
COMMUNICATION_STEP = 0.01  # s
FMUS = [(model, version) for model in VARIANTS for version in VERSIONS]


def _fmu(version: str, model: str = VARIANTS[0]) -> str:
    return str(default_fmu_path(model, version))


def _simulate(version, fmi_type, schedule, **options):
    return fmpy.simulate_fmu(_fmu(version), fmi_type=fmi_type, stop_time=T_END, start_values=PARAMS,
                             input=fmpy_input(schedule, T_END), relative_tolerance=1e-8,
                             output=["v", "s"], **options)


def _on_grid(schedule, step=COMMUNICATION_STEP):
    """The schedule with each input change moved to the next communication point, as a
    fixed-step co-simulation master applies it."""
    return [(float(np.ceil(round(t / step, 9)) * step), *rest) for t, *rest in schedule]


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_matches_scipy(version):
    result = _simulate(version, "ModelExchange", SCHEDULE, output_interval=0.1)
    _, v_ref = reference_run(SCHEDULE, T_END, result["time"])
    assert result["v"].max() > 40.0 and result["v"][-1] > 1.0  # shifts, lift-off and braking all happen
    assert np.max(np.abs(result["v"] - v_ref)) <= 1e-4


@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_at_a_fixed_10_ms_step_matches_scipy(version):
    """Inputs change only at communication points, so the reference gets them there too."""
    schedule = _on_grid(SCHEDULE)
    assert schedule != SCHEDULE  # the upshift times really were off the grid
    result = _simulate(version, "CoSimulation", schedule, output_interval=COMMUNICATION_STEP)
    assert np.allclose(np.diff(result["time"]), COMMUNICATION_STEP)
    _, v_ref = reference_run(schedule, T_END, result["time"])
    assert result["v"].max() > 40.0 and result["v"][-1] > 1.0
    assert np.max(np.abs(result["v"] - v_ref)) <= 5e-3


@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_in_fmpy_follows_the_exact_schedule(version):
    """fmpy cuts the communication step at input changes: the exact reference then holds."""
    result = _simulate(version, "CoSimulation", SCHEDULE, output_interval=COMMUNICATION_STEP)
    _, v_ref = reference_run(SCHEDULE, T_END, result["time"])
    assert np.max(np.abs(result["v"] - v_ref)) <= 5e-3


@contextlib.contextmanager
def _co_simulation_in_initialization(version: str):
    """The PointMassCar FMU of ``version`` as a Co-Simulation instance in initialization mode:
    yields (instance, value references by name, set_real, get_real)."""
    md = fmpy.read_model_description(_fmu(version))
    refs = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory() as unzipped:
        fmpy.extract(_fmu(version), unzipdir=unzipped)
        slave = fmpy.instantiate_fmu(unzipped, md, fmi_type="CoSimulation")
        fmi3 = version == "3.0"
        if not fmi3:
            slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode(**({"startTime": 0.0} if fmi3 else {}))
        yield (slave, refs, slave.setFloat64 if fmi3 else slave.setReal,
               slave.getFloat64 if fmi3 else slave.getReal)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_state_restores_and_serializes_in_co_simulation(version):
    with _co_simulation_in_initialization(version) as (slave, refs, set_real, get_real):
        set_real([refs["throttle"], refs["gear"]], [1.0, 1.0])
        slave.exitInitializationMode()

        def run(t0, t1):
            for k in range(round((t1 - t0) / COMMUNICATION_STEP)):
                slave.doStep(t0 + k * COMMUNICATION_STEP, COMMUNICATION_STEP)
            return get_real([refs["v"], refs["s"]])

        run(0.0, 2.0)
        saved = slave.getFMUState()
        blob = slave.serializeFMUState(saved)
        first = run(2.0, 4.0)
        slave.setFMUState(saved)
        again = run(2.0, 4.0)
        slave.setFMUState(slave.deserializeFMUState(blob))
        from_bytes = run(2.0, 4.0)
        slave.terminate()
        slave.freeInstance()
    assert first[0] > 5.0
    assert again == first and from_bytes == first  # bit-for-bit: the state is the whole instance


@pytest.mark.parametrize("model, version", FMUS)
def test_every_fmu_validates_with_both_interfaces(model, version):
    fmu = _fmu(version, model)
    assert validate_fmu(fmu) == []
    md = fmpy.read_model_description(fmu)
    assert md.fmiVersion == version
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.defaultExperiment is not None and float(md.defaultExperiment.stopTime) > 0
    time_variable = next(v for v in md.modelVariables if v.name == "time")
    assert time_variable.causality == "independent" and time_variable.valueReference == 0
    with zipfile.ZipFile(fmu) as archive:
        # no layered-standard directory without a valid manifest
        assert not [n for n in archive.namelist() if n.endswith("fmi-ls-manifest.xml")]


def _unzip(fmu: str, target: Path) -> Path:
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(target)
    return target


@pytest.mark.parametrize("model, version", FMUS)
def test_sources_are_iso_c99(model, version, tmp_path):
    sources = _unzip(_fmu(version, model), tmp_path) / "sources"
    for source in sorted(sources.glob("*.c")):
        result = subprocess.run(
            ["gcc", "-std=c99", "-pedantic", "-Werror", "-Wall", f"-I{sources}", f"-I{HEADERS}",
             "-fsyntax-only", str(source)], capture_output=True, text=True)
        assert result.returncode == 0, f"{source.name}:\n{result.stderr}"


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    host = tmp_path_factory.mktemp("host") / "fmu_host"
    # linked without -lm on purpose: the FMU binary must bring libm itself
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", f"-I{HEADERS}", "-o", str(host), str(HOST_SOURCE), "-ldl"],
                   check=True, capture_output=True)
    return host


@pytest.mark.parametrize("model, version", FMUS)
def test_c_host_gets_an_error_status_for_bad_value_references(model, version, c_host, tmp_path):
    fmu = _fmu(version, model)
    md = fmpy.read_model_description(fmu)
    unzipped = _unzip(fmu, tmp_path)
    platform = "x86_64-linux" if version == "3.0" else "linux64"
    binary = unzipped / "binaries" / platform / f"{md.coSimulation.modelIdentifier}.so"
    n_references = max(v.valueReference for v in md.modelVariables) + 1
    output = next(v.valueReference for v in md.modelVariables if v.name.startswith("der("))  # never settable
    result = subprocess.run([str(c_host), str(binary), version[0], md.guid, str(n_references), str(output)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr  # a crash is a negative code
    assert "FAIL" not in result.stdout and result.stdout.count("ok ") > 30


@pytest.mark.parametrize("model, version", FMUS)
def test_binary_needs_libm_and_exports_only_fmi_functions(model, version, tmp_path):
    unzipped = _unzip(_fmu(version, model), tmp_path)
    (binary,) = (unzipped / "binaries").glob("*/*.so")
    dynamic = subprocess.run(["readelf", "-d", str(binary)], capture_output=True, text=True, check=True).stdout
    assert "[libm.so.6]" in dynamic
    symbols = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True,
                             check=True).stdout.split()
    exported = [s for s in symbols[2::3]]
    prefix = "fmi3" if version == "3.0" else "fmi2"
    assert exported and all(s.startswith(prefix) for s in exported), exported


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("fmi_type", ["ModelExchange", "CoSimulation"])
def test_modelica_asserts_refuse_an_impossible_parameter(version, fmi_type, capfd):
    # fmpy's default logger prints the FMU's messages (a custom logger= callback would be
    # freed while fmpy's global FMI 2 callbacks still point at it)
    with pytest.raises(Exception, match="ExitInitializationMode"):
        fmpy.simulate_fmu(_fmu(version), fmi_type=fmi_type, stop_time=1.0, start_values={"mass": -5.0})
    printed = "".join(capfd.readouterr())
    assert "assertion failed: the vehicle mass m must be positive" in printed, printed


@pytest.mark.parametrize("version", VERSIONS)
def test_a_refused_parameter_change_between_steps_keeps_the_old_value(version):
    with _co_simulation_in_initialization(version) as (slave, refs, set_real, get_real):
        slave.exitInitializationMode()
        slave.doStep(0.0, COMMUNICATION_STEP)
        set_real([refs["mass"]], [900.0])  # a legal change between steps is taken
        with pytest.raises(Exception):
            set_real([refs["driveline_efficiency"]], [1.5])
        assert get_real([refs["mass"], refs["driveline_efficiency"]]) == [900.0, 0.8]
        slave.doStep(COMMUNICATION_STEP, COMMUNICATION_STEP)
        slave.terminate()
        slave.freeInstance()


@pytest.mark.parametrize("version", VERSIONS)
def test_lapsim_session_reports_the_failed_assert_as_one_clear_error(version):
    from lapsim.errors import FmuError
    from lapsim.solvers.fmu import CarFmu

    with pytest.raises(FmuError, match="refused the parameters: .*the rolling radius must be positive"):
        CarFmu(_fmu(version)).session({"wheel_radius": 0.0})
