"""Fuzz test of the command line (issue 13): random argument combinations and corrupted inputs.

For every command, hypothesis draws a combination of options whose values come from pools of
good, bad and hostile values (missing files, folders, a file of the wrong kind, truncated and
byte-mutated copies of the real inputs, inputs named as outputs, unwritable paths, NaN, negative
and huge numbers).  Each run happens in this process in a scratch folder and must:

* end with exit 0 or 2 (or 130 when it was still running after RUN_LIMIT_S and got the Ctrl-C
  that the test sends by SIGALRM: a long valid run must stop cleanly), with no traceback and at
  most one error line on stderr;
* touch no file but the outputs it was given (byte compare and mtime of every other file, and
  no new file elsewhere), and write no output at all unless it exits 0.

The default profile runs FUZZ_EXAMPLES examples (well under a minute); the slow one many more.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lapsim.cli import main
from lapsim.model import EXAMPLE_TRACK, EXAMPLE_VEHICLE

FUJI = Path(__file__).resolve().parents[2] / "shared" / "data" / "aim_sfj_fuji" / "fuji_sfj_lap_1m57_476.csv"
RUN_LIMIT_S = 6
FUZZ_EXAMPLES = 25
UNWRITABLE = "/proc/lapsim-fuzz/out.x"

# ---------------------------------------------------------------------------- value pools
GOOD_LOG = "log.csv" if FUJI.exists() else "synth_missing.csv"
LOGS = [GOOD_LOG, "trunc.csv", "mutant.csv", "empty.csv", "garbage.bin", "car.toml", "missing.csv", "adir",
        UNWRITABLE, "loop.csv"]
VEHICLES = ["car.toml", "car.toml", "mutant.toml", "trunc.toml", "empty.csv", "circuit.csv", "missing.toml", "adir",
            "loop.csv"]
TRACKS = ["circuit.csv", "circuit.csv", "mutant_track.csv", "trunc_track.csv", "empty.csv", "car.toml",
          "missing.csv", "adir"]
OUTPUTS = ["out_a.x", "sub/out_b.x", "out_a.x", "keep.txt", "car.toml", "circuit.csv", GOOD_LOG, "adir",
           UNWRITABLE, "link_to_car.toml", "./out_c.x", ""]
NUMBERS = ["-5", "0", "nan", "inf", "-inf", "1e9", "abc", "", "2", "0.5", "1"]
LAPS = ["fastest", "all", "7", "0", "-1", "99", "abc", ""]

# option -> pool; FLAG means a switch.  Valid runs of build-fmu, synth, diagnose and the FMU
# method take tens of seconds: they are here with the values that can be valid, and the
# RUN_LIMIT_S interrupt ends them (the interrupt path is then what is tested).
FLAG = object()
COMMANDS = {
    "lap": {"--track": TRACKS, "--vehicle": VEHICLES, "--method": ["qss", "qss", "bogus"],
            "--out": OUTPUTS, "--plot": OUTPUTS, "--json": FLAG},
    "wot": {"--vehicle": VEHICLES, "--duration": NUMBERS, "--json": FLAG, "--fmu": ["missing.fmu", "car.toml",
                                                                                     "adir"]},
    "compare": {"--log": LOGS, "--vehicle": VEHICLES, "--track": TRACKS, "--report": OUTPUTS, "--json": OUTPUTS,
                "--speed-plot": OUTPUTS, "--lap": LAPS, "--ds": NUMBERS, "--sectors": ["3", "0", "1500,", "a,b",
                                                                                       "-1", "1e9,"]},
    "synth": {"--track": TRACKS, "--vehicle": VEHICLES, "--out": OUTPUTS, "--laps": NUMBERS,
              "--format": ["aim", "motec", "xls"], "--effect": ["downforce.cl_a_m2=0.5", "x", "a.b=c"],
              "--seed": NUMBERS},
    "estimate": {"--log": LOGS, "--vehicle": VEHICLES, "--out": OUTPUTS, "--json": OUTPUTS, "--report": OUTPUTS,
                 "--samples": ["20", "0", "-3", "abc", "1e9"], "--doe-runs": ["0", "-1", "4"],
                 "--params": ["mu", "auto", "", "nope", "mu,mu"], "--range": ["mu=1:2", "mu=2:1", "x", "mu=a:b"],
                 "--run-dir": OUTPUTS, "--ds": NUMBERS, "--resume": FLAG, "--allow-gaps": FLAG,
                 "--no-fmu": FLAG, "--quiet": FLAG, "--lap": LAPS, "--test-log": LOGS},
    "identify": {"--log": LOGS, "--mass-kg": NUMBERS, "--out": OUTPUTS, "--report": OUTPUTS, "--json": OUTPUTS,
                 "--lap": LAPS, "--drive": ["FWD", "XWD"], "--base": VEHICLES, "--final-drive": NUMBERS},
    "diagnose": {"--log": LOGS, "--vehicle": VEHICLES, "--json": OUTPUTS, "--report": OUTPUTS, "--out": OUTPUTS,
                 "--fmu-out": OUTPUTS, "--track": TRACKS, "--no-fmu-check": FLAG, "--quiet": FLAG,
                 "--gps-smoothing": NUMBERS},
    # never the real models: a build writes fmu/ of the repository by default (--all always does)
    "build-fmu": {"--model": ["No.Such.Model", "", "LapSim.Nothing"], "--out": OUTPUTS,
                  "--backend": ["auto", "casadi", "gcc"]},
}
REQUIRED = {"lap": ["--track", "--vehicle"], "compare": ["--log", "--vehicle", "--report"],
            "synth": ["--track", "--vehicle", "--out"], "estimate": ["--log", "--vehicle", "--out"],
            "identify": ["--log", "--mass-kg", "--out"], "diagnose": ["--log", "--vehicle", "--json"],
            "wot": [], "build-fmu": ["--model"]}
OUTPUT_OPTIONS = {"--out", "--plot", "--report", "--json", "--speed-plot", "--run-dir", "--fmu-out", "--figure"}


def _setup(folder: Path, mutation) -> None:
    """The inputs of one example: good copies, truncated and mutated copies, hostile names."""
    shutil.copy(EXAMPLE_TRACK, folder / "circuit.csv")
    shutil.copy(EXAMPLE_VEHICLE, folder / "car.toml")
    (folder / "keep.txt").write_text("an unrelated file that must survive")
    (folder / "empty.csv").write_bytes(b"")
    (folder / "garbage.bin").write_bytes(bytes(range(256)) * 4)
    (folder / "adir").mkdir()
    (folder / "link_to_car.toml").symlink_to(folder / "car.toml")
    (folder / "loop.csv").symlink_to(folder / "loop.csv")
    sources = {"mutant.toml": EXAMPLE_VEHICLE, "mutant_track.csv": EXAMPLE_TRACK}
    if FUJI.exists():
        shutil.copy(FUJI, folder / "log.csv")
        sources["mutant.csv"] = FUJI
    where, junk = mutation
    for name, source in [("trunc.toml", EXAMPLE_VEHICLE), ("trunc_track.csv", EXAMPLE_TRACK)] + (
            [("trunc.csv", FUJI)] if FUJI.exists() else []):
        data = source.read_bytes()
        (folder / name).write_bytes(data[: int(len(data) * where)])
    for name, source in sources.items():
        data = source.read_bytes()
        at = int(len(data) * where)
        (folder / name).write_bytes(data[:at] + junk + data[at + len(junk):])


def _state(folder: Path) -> dict:
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            p = Path(root) / name
            if p.is_symlink():
                out[p] = ("link", os.readlink(p))
            else:
                out[p] = (p.read_bytes(), p.stat().st_mtime_ns)
    return out


@contextmanager
def _time_limit(seconds: int):
    """Ctrl-C (SIGINT) after ``seconds``: what a user does to a run that takes too long."""
    def interrupt(signum, frame):
        os.kill(os.getpid(), signal.SIGINT)

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@st.composite
def command_lines(draw):
    command = draw(st.sampled_from(sorted(COMMANDS)))
    options = COMMANDS[command]
    # 1 in 20 required options left out (a usage error); never build-fmu's --model: a real build
    required = [o for o in REQUIRED[command] if command == "build-fmu" or draw(st.integers(0, 19))]
    optional = draw(st.lists(st.sampled_from(sorted(set(options) - set(required))), unique=True, max_size=5))
    chosen = required + optional
    argv = [command]
    for option in chosen:
        pool = options[option]
        argv += [option] if pool is FLAG else [option, draw(st.sampled_from(pool))]
    mutation = (draw(st.floats(0.0, 1.0)), draw(st.binary(min_size=1, max_size=40)))
    return argv, mutation


def _allowed_outputs(argv: list[str], folder: Path) -> set[Path]:
    """Files the run may create or change: the named outputs and their documented companions."""
    allowed = set()
    named = {}
    for i, word in enumerate(argv[:-1]):
        if word in OUTPUT_OPTIONS:
            named[word] = argv[i + 1]
    for option, value in named.items():
        if value:
            allowed.add((folder / value).resolve())
    command = argv[0]
    if command == "estimate" and "--out" in named and "--run-dir" not in named and named["--out"]:
        out = folder / named["--out"]
        allowed.add((out.parent / (out.stem + ".estimate-run")).resolve())
    if command == "diagnose" and "--json" in named and named["--json"]:
        json_path = folder / named["--json"]
        allowed |= {json_path.with_suffix(".vehicle.toml").resolve(), json_path.with_suffix(".fmu").resolve()}
    return allowed


def _inside(path: Path, allowed: set[Path]) -> bool:
    resolved = path.resolve() if not path.is_symlink() else path
    return any(resolved == a or a in resolved.parents for a in allowed)


REPOSITORY = Path(__file__).resolve().parents[1]


def _repository_state() -> dict:
    """The committed FMUs and the bundled data: the defaults a command could write by mistake."""
    return {p: p.stat().st_mtime_ns for folder in ("fmu", "python/lapsim/data")
            for p in (REPOSITORY / folder).iterdir()}


def _check_one(argv, mutation, capsys):
    repository = _repository_state()
    with tempfile.TemporaryDirectory(prefix="lapsim-fuzz-") as tmp:
        folder = Path(tmp).resolve()
        _setup(folder, mutation)
        before = _state(folder)
        cwd = os.getcwd()
        os.chdir(folder)
        try:
            with _time_limit(RUN_LIMIT_S):
                try:
                    code = main(list(argv))
                except SystemExit as stop:             # argparse: a usage error or --help
                    code = stop.code
        finally:
            os.chdir(cwd)
        out, err = capsys.readouterr()
        assert code in (0, 2, 130), (argv, code, err)
        assert "Traceback" not in err and "Traceback" not in out, (argv, err)
        assert sum(": error: " in line for line in err.splitlines()) <= 1, (argv, err)
        if code == 2:
            assert err.strip().splitlines()[-1].count(": error: ") == 1, (argv, err)
        after = _state(folder)
        allowed = _allowed_outputs(argv, folder)
        for path, state in before.items():
            if not _inside(path, allowed):
                assert after.get(path) == state, (argv, path, "changed or removed", err)
        run_cache = ("manifest.json", "design.npy")      # estimate's run folder may keep what it did
        for path in after:
            if path not in before:
                assert _inside(path, allowed), (argv, path, "created outside the outputs", err)
                assert not path.name.endswith((".tmp", ".probe", ".old")), (argv, path, "left behind")
                if code != 0:
                    assert path.suffix == ".npz" or path.name in run_cache, (argv, path, "written by a failed run")
    assert _repository_state() == repository, (argv, "changed a file of the repository")


@settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(command_lines())
def test_cli_fuzz(capsys, case):
    _check_one(*case, capsys)


@pytest.mark.slow
@settings(max_examples=400, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                 HealthCheck.data_too_large])
@given(command_lines())
def test_cli_fuzz_many(capsys, case):
    _check_one(*case, capsys)
