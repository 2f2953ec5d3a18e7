"""The command line under careless and hostile input (issue 13): nothing lost, nothing silently wrong.

Every refused run must exit 2 with one line on stderr naming the file and the problem, no
traceback, and leave every file that was there byte for byte and mtime for mtime as it was.
"""

from __future__ import annotations

import math
import os
import shutil
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from lapsim import __version__
from lapsim._io import check_outputs, write_all
from lapsim.cli import main
from lapsim.cli._common import HELP
from lapsim.cli._main import build_parser
from lapsim.errors import EstimationError, OutputError, VehicleError
from lapsim.model import EXAMPLE_TRACK, EXAMPLE_VEHICLE

DATA = EXAMPLE_VEHICLE.parent
SUPERFJ = DATA / "superfj.toml"
FUJI_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
needs_fuji = pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")
UNWRITABLE = "/proc/lapsim-no-such-dir/out"      # /proc refuses new folders, even to root


def run(capsys, *args):
    """(exit code, stdout, stderr) of ``lapsim args`` in this process."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as stop:          # argparse: --help, --version, usage errors
        code = stop.code
    out, err = capsys.readouterr()
    return code, out, err


def snapshot(folder: Path) -> dict:
    """Every file under ``folder``: bytes and mtime (ns)."""
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_refused(code, err, *words):
    """Exit 2, the last stderr line is the one error line and names ``words``; no traceback."""
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines, "nothing on stderr"
    error = lines[-1]
    assert ": error: " in error, err
    assert sum(": error: " in line for line in lines) == 1, err
    for word in words:
        assert word in error, (word, error)
    return error


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A scratch folder (the current directory) with copies of the bundled inputs."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(EXAMPLE_TRACK, tmp_path / "circuit.csv")
    shutil.copy(EXAMPLE_VEHICLE, tmp_path / "car.toml")
    shutil.copy(SUPERFJ, tmp_path / "sfj.toml")
    if FUJI.exists():
        shutil.copy(FUJI, tmp_path / "log.csv")
    return tmp_path


def _vehicle_file(folder: Path, name: str, **changes) -> Path:
    """The touring car with TOML lines replaced: key=new value text."""
    text = EXAMPLE_VEHICLE.read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        lines.append(f"{key} = {changes[key]}" if key in changes else line)
    path = folder / name
    path.write_text("\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------------- all-or-nothing
def test_write_all_leaves_every_old_file_when_a_later_one_fails(tmp_path):
    old = tmp_path / "old.html"
    old.write_text("old report")
    before = snapshot(tmp_path)
    with pytest.raises(OutputError, match="cannot write /proc/"):
        write_all([(old, "new report"), (UNWRITABLE + "/j.json", "{}")])
    assert snapshot(tmp_path) == before


def test_write_all_undoes_the_renames_when_one_fails(tmp_path, monkeypatch):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")
    before = snapshot(tmp_path)
    real = os.replace
    calls = []

    def failing_second(src, dst):
        calls.append(dst)
        if Path(dst) == b:
            raise PermissionError(13, "Permission denied", str(dst))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", failing_second)
    with pytest.raises(OutputError, match="b.txt: Permission denied"):
        write_all([(a, "new a"), (b, "new b")])
    monkeypatch.setattr(os, "replace", real)
    assert snapshot(tmp_path) == {a: before[a]}          # a restored, b never created, no temp left


def test_write_all_writes_everything_and_creates_folders(tmp_path):
    written = write_all([(tmp_path / "x" / "a.txt", "A"), (tmp_path / "b.bin", b"\x00B"), (None, "skip"),
                         (tmp_path / "c.txt", None)])
    assert [p.name for p in written] == ["a.txt", "b.bin"]
    assert (tmp_path / "x" / "a.txt").read_text() == "A" and (tmp_path / "b.bin").read_bytes() == b"\x00B"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.txt", "b.bin", "x"]


def test_check_outputs_sees_an_input_through_a_symlink_a_hard_link_and_dot_slash(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    log = tmp_path / "log.csv"
    log.write_text("data")
    (tmp_path / "link.csv").symlink_to(log)
    os.link(log, tmp_path / "hard.csv")
    for output in ("log.csv", "./log.csv", str(log), "link.csv", "hard.csv", "sub/../log.csv"):
        with pytest.raises(OutputError, match="is the input --log"):
            check_outputs({"--report": output}, {"--log": "log.csv"})
    with pytest.raises(OutputError, match="--report and --json name the same file"):
        check_outputs({"--report": "r.html", "--json": "./r.html"}, {})
    with pytest.raises(OutputError, match="is a folder"):
        check_outputs({"--report": str(tmp_path)}, {})
    check_outputs({"--report": "new/deeper/r.html"}, {"--log": "log.csv"})
    assert not (tmp_path / "new").exists()            # the probe folder was removed again


@needs_fuji
def test_compare_with_an_unwritable_json_keeps_the_old_report(capsys, work):
    (work / "old.html").write_text("the report of yesterday")
    before = snapshot(work)
    code, out, err = run(capsys, "compare", "--log", "log.csv", "--vehicle", "sfj.toml", "--report", "old.html",
                         "--json", UNWRITABLE + "/j.json")
    assert_refused(code, err, "--json", "/proc/", "No such file or directory")
    assert snapshot(work) == before and out == ""


def test_lap_with_an_unwritable_plot_keeps_the_old_csv(capsys, work):
    (work / "exist.csv").write_text("yesterday's lap")
    before = snapshot(work)
    code, out, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "car.toml", "--out", "exist.csv",
                         "--plot", UNWRITABLE + "/p.png")
    assert_refused(code, err, "--plot", "/proc/")
    assert snapshot(work) == before


def test_lap_fails_at_the_final_write_and_keeps_the_old_csv(capsys, work, monkeypatch):
    """The plot folder vanishes between the check and the write: still nothing changes."""
    import lapsim._io as io

    (work / "exist.csv").write_text("yesterday's lap")
    before = snapshot(work)
    real_stage = io._stage

    def stage(path, data):
        if path.suffix == ".png":
            raise PermissionError(13, "Permission denied", str(path))
        return real_stage(path, data)

    monkeypatch.setattr(io, "_stage", stage)
    code, out, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "car.toml", "--out", "exist.csv",
                         "--plot", "p.png")
    assert_refused(code, err, "p.png", "Permission denied")
    assert snapshot(work) == before


# ----------------------------------------------------------------------------- outputs over inputs
@needs_fuji
@pytest.mark.parametrize("report", ["log.csv", "./log.csv", "link.csv"])
def test_compare_refuses_to_write_the_report_over_the_log(capsys, work, report):
    (work / "link.csv").symlink_to(work / "log.csv")
    before = snapshot(work)
    code, _, err = run(capsys, "compare", "--log", "log.csv", "--vehicle", "sfj.toml", "--report", report)
    assert_refused(code, err, "--report", "is the input --log", "refusing to overwrite")
    assert snapshot(work) == before


@needs_fuji
def test_estimate_refuses_to_write_over_its_vehicle_file(capsys, work):
    shutil.copy(SUPERFJ, work / "mine.toml")
    before = snapshot(work)
    code, _, err = run(capsys, "estimate", "--log", "log.csv", "--vehicle", "mine.toml", "--out", "mine.toml")
    assert_refused(code, err, "--out mine.toml", "is the input --vehicle")
    assert snapshot(work) == before


def test_lap_refuses_to_write_the_table_over_the_track(capsys, work):
    before = snapshot(work)
    code, _, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "car.toml", "--out", "./circuit.csv")
    assert_refused(code, err, "--out", "is the input --track")
    assert snapshot(work) == before


# ----------------------------------------------------------------------------- unwritable, per command
_UNWRITABLE_RUNS = {
    "build-fmu": ["build-fmu", "--out", UNWRITABLE + "/f.fmu"],
    "compare": ["compare", "--log", "log.csv", "--vehicle", "sfj.toml", "--report", UNWRITABLE + "/r.html"],
    "lap": ["lap", "--track", "circuit.csv", "--vehicle", "car.toml", "--out", UNWRITABLE + "/l.csv"],
    "synth": ["synth", "--track", "circuit.csv", "--vehicle", "car.toml", "--out", UNWRITABLE + "/s.csv"],
    "diagnose": ["diagnose", "--log", "log.csv", "--vehicle", "sfj.toml", "--json", UNWRITABLE + "/d.json"],
    "estimate": ["estimate", "--log", "log.csv", "--vehicle", "sfj.toml", "--out", UNWRITABLE + "/c.toml"],
    "estimate-run-dir": ["estimate", "--log", "log.csv", "--vehicle", "sfj.toml", "--out", "c.toml",
                         "--run-dir", UNWRITABLE + "/run"],
    "identify": ["identify", "--log", "log.csv", "--mass-kg", "490", "--out", UNWRITABLE + "/i.toml"],
}


@pytest.mark.parametrize("name", list(_UNWRITABLE_RUNS))
def test_every_command_refuses_an_unwritable_output_in_one_line(capsys, work, name):
    """Checked before any work (the log files need not even be read): exit 2, the file named."""
    (work / "log.csv").touch()
    before = snapshot(work)
    code, out, err = run(capsys, *_UNWRITABLE_RUNS[name])
    assert_refused(code, err, "/proc/lapsim-no-such-dir", "cannot write")
    assert snapshot(work) == before and out == ""


def test_wot_has_no_output_file_and_refuses_a_bad_vehicle_path(capsys, work):
    code, _, err = run(capsys, "wot", "--vehicle", "nope.toml")
    assert_refused(code, err, "nope.toml", "not found")


def test_estimate_run_folder_errors_are_one_line(tmp_path):
    """montecarlo.run_monte_carlo itself (not only the CLI's check) names the folder."""
    from lapsim.calibrate import run_monte_carlo

    class Flat:
        fingerprint = "flat"

        def evaluate(self, params, workers=None):
            n = len(next(iter(params.values())))
            return np.ones(n), np.ones(n)

    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(EstimationError, match="run folder .*: cannot write.*give a writable --run-dir"):
        run_monte_carlo(Flat(), {"x": (0.0, 1.0)}, 20, run_dir=blocker / "run", progress=False)


def test_dask_without_distributed_is_one_line(monkeypatch):
    from lapsim.calibrate import _montecarlo as montecarlo

    monkeypatch.setitem(sys.modules, "distributed", None)     # import distributed -> ImportError
    with pytest.raises(EstimationError, match=r"--dask needs dask.distributed: pip install"):
        montecarlo._run_dask(None, ["x"], np.zeros((2, 1)), [(0, 2)], [0], "local", None, "f" * 16)


# ----------------------------------------------------------------------------- tracebacks before
def test_a_one_billion_metre_segment_is_an_error_not_memory_exhaustion(capsys, work):
    (work / "huge.csv").write_text("type,length_m,radius_m\nstraight,1e9,0\nleft,100,50\n")
    code, _, err = run(capsys, "lap", "--track", "huge.csv", "--vehicle", "car.toml")
    assert_refused(code, err, "huge", "longer than any circuit")


@needs_fuji
def test_a_grid_step_that_would_exhaust_memory_is_refused(capsys, work):
    code, _, err = run(capsys, "compare", "--log", "log.csv", "--vehicle", "sfj.toml", "--report", "r.html",
                       "--ds", "1e-7")
    assert_refused(code, err, "--ds")
    assert not (work / "r.html").exists()


def test_track_resampling_guard(track):
    from lapsim.errors import TrackError

    with pytest.raises(TrackError, match="grid points"):
        track.resampled(1e-6)


# ----------------------------------------------------------------------------- confident nonsense
def test_an_all_zero_torque_table_is_an_error(capsys, work):
    _vehicle_file(work, "zero.toml", engine_torque_nm="[" + ", ".join(["0"] * 14) + "]")
    before = snapshot(work)
    code, out, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "zero.toml", "--out", "l.csv")
    assert_refused(code, err, "zero.toml", "engine_torque_nm", "cannot move")
    assert snapshot(work) == before


@pytest.mark.parametrize("command", [["lap", "--track", "circuit.csv"], ["wot"]])
def test_a_microgram_car_is_an_error(capsys, work, command):
    _vehicle_file(work, "tiny.toml", mass_kg="1e-6")
    code, out, err = run(capsys, *command, "--vehicle", "tiny.toml")
    assert_refused(code, err, "tiny.toml", "mass_kg", "not the mass of a car")
    assert out == ""


@pytest.mark.parametrize("duration", ["-5", "0", "nan", "inf", "1e9"])
def test_wot_duration_must_be_a_sensible_time(capsys, work, duration):
    code, out, err = run(capsys, "wot", "--duration", duration)
    assert_refused(code, err, "--duration")
    assert out == ""


@needs_fuji
def test_the_fuji_log_against_the_wrong_circuit_warns_on_stderr_and_in_the_report(capsys, work):
    """Also: the repairs made while reading the log reach stderr, one numbered line each."""
    code, out, err = run(capsys, "compare", "--log", "log.csv", "--vehicle", "sfj.toml", "--track", "circuit.csv",
                         "--report", "r.html")
    assert code == 0
    lines = err.strip().splitlines()
    assert lines[0].startswith("lapsim compare: warning 1: log.csv: throttle (Throttle-pct): 1263 samples above")
    assert lines[1].startswith("lapsim compare: warning 2: the curvature of circuit does not follow "
                               "a_y/v^2 of lap 7")
    assert "wrong circuit" in lines[1] and len(lines) == 2
    page = (work / "r.html").read_text()
    assert "does not follow a_y/v^2" in page and "1263 samples above 100 %" in page


@needs_fuji
def test_curvature_check_accepts_the_logs_own_circuit_and_refuses_a_mirror_image():
    from lapsim.analysis import circuit_mismatch
    from lapsim.logs import read_log, select_lap, track_from_log
    from lapsim.model import Track, load_track

    lap = select_lap(read_log(FUJI), "fastest")
    own = track_from_log(lap)
    assert circuit_mismatch(lap, own) == []
    mirror = Track(own.name, own.s, -own.curvature)
    assert "mirror image" in circuit_mismatch(lap, mirror)[0]
    assert "wrong circuit" in circuit_mismatch(lap, load_track(EXAMPLE_TRACK).resampled(1.0))[0]


def _log_with_speed_gap(src: Path, dst: Path, t_from: float, t_to: float) -> None:
    """The AiM export with the GPS Speed cells emptied for t_from <= time <= t_to (a logger dropout)."""
    out = []
    for line in src.read_text(encoding="utf-8").split("\n"):
        if line.startswith('"') and line[1:2].isdigit():
            cells = line.split(",")
            if t_from <= float(cells[0].strip('"')) <= t_to:
                cells[1] = '""'
            line = ",".join(cells)
        out.append(line)
    dst.write_text("\n".join(out), encoding="utf-8")


@needs_fuji
def test_a_ten_second_speed_gap_is_refused_for_calibration(capsys, work):
    _log_with_speed_gap(work / "log.csv", work / "gap.csv", 800.0, 810.0)
    before = snapshot(work)
    code, out, err = run(capsys, "estimate", "--log", "gap.csv", "--vehicle", "sfj.toml", "--out", "fit.toml")
    error = assert_refused(code, err, "gap.csv", "lap 7", "speed", "10.1 s", "--allow-gaps")
    assert "refused for calibration" in error
    assert err.strip() == error          # a run that fails before its work prints the error alone
    assert snapshot(work) == before


@needs_fuji
def test_compare_says_where_it_bridged_a_speed_gap(capsys, work):
    _log_with_speed_gap(work / "log.csv", work / "gap.csv", 800.0, 810.0)
    code, out, err = run(capsys, "compare", "--log", "gap.csv", "--vehicle", "sfj.toml", "--report", "r.html")
    assert code == 0
    bridged = [line for line in err.splitlines() if "bridged linearly" in line]
    assert len(bridged) == 1 and "10.1 s" in bridged[0]
    assert "bridged linearly" in (work / "r.html").read_text()


@needs_fuji
def test_speed_gap_weighs_nothing_in_the_calibration_cost(work):
    from lapsim.analysis import channel_gaps, measured_on_grid
    from lapsim.logs import read_log, select_lap, track_from_log

    _log_with_speed_gap(work / "log.csv", work / "gap.csv", 800.0, 810.0)
    clean = select_lap(read_log(work / "log.csv"), 7)
    gap = select_lap(read_log(work / "gap.csv"), 7)
    (name, t_a, t_b), = channel_gaps(gap, ("speed",), 2.0)
    assert name == "speed" and t_b - t_a == pytest.approx(10.1, abs=0.01)
    track = track_from_log(clean)
    _, w_clean = measured_on_grid(clean, track)
    _, w_gap = measured_on_grid(gap, track)
    zero = w_gap == 0
    d = gap.data["distance"].to_numpy()
    t = gap.data["time"].to_numpy()
    gap_length = np.interp(t_b, t, d) - np.interp(t_a, t, d)
    # the zero-weight points cover the gap's distance (about 10 s at ~100 km/h), nothing else
    assert zero.sum() * track.ds == pytest.approx(gap_length, abs=3 * track.ds)
    assert np.all(w_clean[~zero] > 0) and not np.any(w_clean == 0)


@needs_fuji
def test_without_gps_the_track_source_says_curvature_not_gps(capsys, work):
    text = (work / "log.csv").read_text(encoding="utf-8")
    (work / "nogps.csv").write_text(text.replace('"GPS Latitude","GPS Longitude"', '"Lat_x","Lon_x"'),
                                    encoding="utf-8")
    code, out, err = run(capsys, "compare", "--log", "nogps.csv", "--vehicle", "sfj.toml", "--track-from-log",
                         "--report", "r.html")
    assert code == 0
    assert any("curvature a_y/v^2 of lap 7" in line and "warning" in line for line in err.splitlines())
    page = (work / "r.html").read_text()
    assert "curvature a_y/v^2 of lap 7 (the lap has no complete GPS path)" in page
    assert "GPS path of lap" not in page and "GPS path of the lap" not in page


# ----------------------------------------------------------------------------- vehicle sanity
def test_vehicle_plausibility_warnings_name_the_key(capsys, work):
    _vehicle_file(work, "light.toml", mass_kg="50")
    code, out, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "light.toml")
    assert code == 0
    assert "light.toml: [vehicle] mass_kg = 50 kg is implausible" in err
    assert all(line.startswith("lapsim lap: warning ") for line in err.strip().splitlines())


def test_2000_nm_from_1_5_litres_is_implausible(car):
    from lapsim.model import plausibility_warnings, vehicle_from_dict, vehicle_to_dict

    data = vehicle_to_dict(car)
    data["powertrain"]["displacement_l"] = 1.5
    data["powertrain"]["engine_torque_nm"] = [2000.0] * len(data["powertrain"]["engine_torque_nm"])
    heavy = vehicle_from_dict(data, "big.toml")
    assert heavy.engine_displacement == pytest.approx(1.5e-3)
    lines = plausibility_warnings(heavy, "big.toml")
    assert any("2000 N m from 1.5 L" in line for line in lines)
    assert plausibility_warnings(car, "car.toml") == []
    assert vehicle_from_dict(vehicle_to_dict(heavy), "again") == heavy      # the optional key round-trips


@pytest.mark.parametrize("changes, message", [
    ({"mass": 1e-6}, "not the mass of a car"),
    ({"mass": 1e6}, "not the mass of a car"),
    ({"engine_torque_table": (0.0,) * 14}, "zero everywhere"),
    ({"engine_torque_table": (1.0,) * 14}, "cannot move"),
    ({"drag_coefficient": 1e4}, "no speed is reachable"),
])
def test_impossible_cars_are_errors(car, changes, message):
    with pytest.raises(VehicleError, match=message):
        car.with_params(**changes)


def test_top_speed_estimate_matches_the_closed_form(car):
    """One gear, constant torque, a high rev limit: drive = rolling + drag at v = sqrt((F - m g u0) / k)."""
    from lapsim.model import top_speed_estimate

    one_gear = car.with_params(gear_ratios=(1.0,), engine_torque_table=(200.0, 200.0),
                               engine_speed_table=(100.0, 3000.0), rev_limit=3000.0, shift_speed=2900.0,
                               rolling_resistance_u1=0.0)
    force = 200.0 * one_gear.final_drive_ratio * one_gear.driveline_efficiency / one_gear.wheel_radius
    k = 0.5 * one_gear.air_density * one_gear.drag_coefficient * one_gear.frontal_area
    expected = math.sqrt((force - one_gear.mass * one_gear.gravity * one_gear.rolling_resistance_u0) / k)
    assert expected < 3000.0 * one_gear.wheel_radius / one_gear.final_drive_ratio   # drag-limited, not revs
    # the estimate is the last grid speed below the crossing: within one grid step (512 points)
    step = (3000.0 - 100.0) / 511 * one_gear.wheel_radius / one_gear.final_drive_ratio
    assert expected - step <= top_speed_estimate(one_gear) <= expected


# ----------------------------------------------------------------------------- help and version
def test_version(capsys):
    code, out, err = run(capsys, "--version")
    assert code == 0 and out.strip() == f"lapsim {__version__}"


@pytest.mark.parametrize("command", list(HELP))
def test_every_subcommand_help_has_a_description_and_an_example(capsys, command):
    code, out, _ = run(capsys, command, "--help")
    description, example = HELP[command]
    assert code == 0
    assert " ".join(description.split()[:6]) in " ".join(out.split())
    assert "example:" in out and example.split()[1] == command and example in out


def test_every_subcommand_is_in_the_help_table():
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    assert set(commands) == set(HELP)


def test_usage_errors_are_one_line(capsys):
    code, out, err = run(capsys, "lap", "--track")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("lapsim lap: error: argument --track: expected one argument")


# ----------------------------------------------------------------------------- progress bar
def test_progress_bar_shows_while_the_workers_run(monkeypatch):
    """A forced bar (progress=True, what a terminal gets) is drawn before the first chunk ends:
    the workers' wait loop redraws it, not only the chunk updates."""
    import io
    import time

    from lapsim.calibrate import _montecarlo as montecarlo

    class Slow:
        fingerprint = "slow"

        def evaluate(self, params, workers=None):
            time.sleep(1.6)
            n = len(next(iter(params.values())))
            return np.ones(n), np.ones(n)

    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    montecarlo.run_monte_carlo(Slow(), {"x": (0.0, 1.0)}, 40, chunk_size=20, progress=True, workers=2)
    text = stream.getvalue()
    assert "Monte Carlo:   0%" in text and "0/40" in text       # drawn while both chunks were running
    assert "40/40" in text.split("\r")[-1] or "40/40" in text    # and the finished bar stays


def test_python_warnings_are_numbered_one_line_warnings(capsys, work, monkeypatch):
    import warnings

    import lapsim.cli._lap as lap_command
    import lapsim.cli._common as cli

    def noisy(args):
        cli.console_of(args).warn("first")
        warnings.warn("something odd\nover two lines", RuntimeWarning)
        return 0

    monkeypatch.setattr(lap_command, "run", noisy)
    code, out, err = run(capsys, "lap", "--track", "circuit.csv", "--vehicle", "car.toml")
    assert code == 0
    assert err.splitlines() == ["lapsim lap: warning 1: first",
                                "lapsim lap: warning 2: RuntimeWarning: something odd over two lines"]


def test_ctrl_c_inside_the_fmu_is_one_line(capsys, work):
    """SIGINT while CVode runs a callback: fmpy reports a failed callback, the command says 'interrupted'."""
    import signal

    signal.signal(signal.SIGALRM, lambda *_: os.kill(os.getpid(), signal.SIGINT))
    signal.setitimer(signal.ITIMER_REAL, 1.5)
    try:
        code, out, err = run(capsys, "wot", "--duration", "3600")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
    assert code == 130 and err.strip().splitlines() == ["lapsim wot: interrupted"]


@needs_fuji
@pytest.mark.slow
def test_estimate_shows_its_progress_bar_on_a_terminal(work):
    SAMPLES = 40_000
    """The real command with stderr on a pseudo-terminal (80 columns): the bar is drawn while the
    Monte Carlo runs (part done, with a running clock), not only at the end, and is left on the screen."""
    import fcntl
    import pty
    import struct
    import subprocess
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "python")}
    proc = subprocess.Popen([sys.executable, "-m", "lapsim", "estimate", "--log", "log.csv", "--vehicle", "sfj.toml",
                             "--out", "fit.toml", "--samples", str(SAMPLES), "--doe-runs", "0", "--no-fmu"],
                            stdout=subprocess.DEVNULL, stderr=follower, stdin=subprocess.DEVNULL, env=env, cwd=work)
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:            # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    assert proc.wait(timeout=300) == 0
    frames = b"".join(chunks).decode("utf-8", "replace").split("\r")
    total = f"/{SAMPLES}"
    bars = [f for f in frames if "Monte Carlo:" in f and "lap" in f and total in f]
    # drawn while running: past the bar's 1 s delay with laps still to go (enough laps that a fast
    # machine is still at it after 1 s: 2000 were done before the delay once the kernel got faster)
    running = [f for f in bars if re.search(r" (\d+)" + total + r" \[00:0[1-9]", f)
               and int(re.search(r" (\d+)" + total, f).group(1)) < SAMPLES]
    assert running, bars[:5]
    assert f"{SAMPLES}{total}" in bars[-1]
