"""Lap distance and circuit from logs with noisy GPS, against a circuit built independently.

The reference circuit, speed profile, noise and AiM file come from tests/gps_circuit.py, which
uses no lapsim code: straights, clothoids and arcs with an exact length and exact apex radii.
"""

import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import gps_circuit
from lapsim.cli import main
from lapsim.analysis import compare_lap
from lapsim.errors import LapsimWarning, TrackError
from lapsim.logs import read_log, split_laps, track_from_log
from lapsim.solvers.qss import solve_qss
from lapsim.model import Track
from lapsim.model import load_vehicle

ROOT = Path(__file__).resolve().parents[1]
FUJI = ROOT.parent / "shared" / "data" / "aim_sfj_fuji" / "fuji_sfj_lap_1m57_476.csv"
GPS_NOISE_TOOL = ROOT.parent / "shared" / "tools" / "gps_noise.py"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"


@pytest.fixture(scope="module")
def circuit():
    return gps_circuit.make_circuit()


@pytest.fixture(scope="module")
def true_lap_time(circuit, car):
    """QSS lap time of the car on the exact circuit (1 m grid)."""
    n = int(round(circuit.length))
    s = np.arange(n) * (circuit.length / n)
    exact = Track("exact", s, np.interp(s, circuit.s, circuit.curvature),
                  x=np.interp(s, circuit.s, circuit.x), y=np.interp(s, circuit.s, circuit.y))
    return solve_qss(exact, car).lap_time


def build(path):
    """Laps and the circuit of a log, with the LapsimWarnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        laps = split_laps(read_log(path))
        track = track_from_log(laps[0], ds=1.0)
    return laps, track, [str(w.message) for w in caught if issubclass(w.category, LapsimWarning)]


def apex_radius_errors(track, circuit):
    """Relative error of the circuit's radius at each exact apex (mean |curvature| over +-3 m)."""
    errors = []
    for s_apex, radius, sign in circuit.apexes:
        where = s_apex * track.length / circuit.length
        near = np.abs((track.s - where + track.length / 2) % track.length - track.length / 2) <= 3.0
        assert np.all(np.sign(track.curvature[near]) == sign)
        errors.append(1.0 / np.mean(np.abs(track.curvature[near])) / radius - 1.0)
    return np.array(errors)


@pytest.mark.parametrize("gps_hz", [10.0, 20.0])
@pytest.mark.parametrize("sigma_m", [0.3, 1.0])
def test_white_gps_noise_three_laps(tmp_path, circuit, car, true_lap_time, sigma_m, gps_hz):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, laps=3, gps_hz=gps_hz, white_m=sigma_m, seed=11)
    laps, track, caught = build(path)
    assert caught == []
    assert len(laps) == 3
    for lap in laps:
        assert lap.distance_source == "speed" and lap.distance_scale == 1.0
        assert abs(lap.length / circuit.length - 1) < 0.003
        assert abs(lap.gps_path_length / circuit.length - 1) < 0.003
        assert lap.gps_noise_m == pytest.approx(sigma_m, rel=0.15)      # the noise is estimated
    assert abs(track.length / circuit.length - 1) < 0.003
    lap_time = solve_qss(track, car).lap_time
    assert abs(lap_time / true_lap_time - 1) < 0.003
    errors = apex_radius_errors(track, circuit)
    assert np.all(np.abs(errors) < 0.05), errors
    # the heading of the fused curvature turns exactly once over the lap
    assert np.sum(track.curvature) * track.ds == pytest.approx(2 * math.pi, abs=0.01)
    print(f"\nwhite {sigma_m} m {gps_hz:g} Hz: lap {100 * (laps[0].length / circuit.length - 1):+.3f} %, "
          f"circuit {100 * (track.length / circuit.length - 1):+.3f} %, "
          f"QSS {100 * (lap_time / true_lap_time - 1):+.3f} %, apex radii {np.round(100 * errors, 1)} %")


def test_wandering_gps_noise(tmp_path, circuit, car, true_lap_time):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, gps_hz=10.0, white_m=0.2, markov_m=1.0, markov_tau_s=3.0, seed=5)
    laps, track, caught = build(path)
    assert caught == []
    assert abs(laps[0].length / circuit.length - 1) < 0.003
    assert abs(track.length / circuit.length - 1) < 0.003
    assert abs(solve_qss(track, car).lap_time / true_lap_time - 1) < 0.003
    assert np.all(np.abs(apex_radius_errors(track, circuit)) < 0.05)


def test_gps_only_logger_gets_the_length(tmp_path, circuit):
    # without lat_acc the line is GPS geometry alone: the length still holds
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, gps_hz=10.0, white_m=0.3, seed=2, lat_acc=False)
    laps, track, _ = build(path)
    assert abs(track.length / circuit.length - 1) < 0.003
    assert np.sum(track.curvature) * track.ds == pytest.approx(2 * math.pi, abs=0.01)


def test_wheel_speed_scale_error_is_corrected(tmp_path, circuit):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=0.5, speed_scale=1.03, seed=4)
    laps, track, caught = build(path)
    for lap in laps:
        assert lap.distance_source == "speed scaled to GPS"
        assert lap.distance_scale == pytest.approx(1 / 1.03, rel=0.002)
        assert abs(lap.length / circuit.length - 1) < 0.003
    assert any("scaled by 0.97" in message for message in caught)
    assert abs(track.length / circuit.length - 1) < 0.003


def test_speed_offset_is_not_taken_for_a_scale_error(tmp_path, circuit):
    # a speed offset stretches slow parts more than fast ones: not one factor, so not corrected
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=0.3, speed_offset_kmh=8.0, seed=4)
    laps, _, caught = build(path)
    assert all(lap.distance_source == "speed" for lap in laps)
    assert any("not by one constant factor" in message for message in caught)


def test_500_m_gps_jump_is_dropped_with_a_warning(tmp_path, circuit, car, true_lap_time):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=0.3, jump_m=500.0, seed=6)
    laps, track, caught = build(path)
    assert any("3 GPS fixes up to 500 m off the line" in message for message in caught)
    assert abs(track.length / circuit.length - 1) < 0.003
    assert abs(solve_qss(track, car).lap_time / true_lap_time - 1) < 0.003


def test_gps_far_noisier_than_a_receiver_is_an_error(tmp_path, circuit):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=10.0, seed=1)
    laps = split_laps(read_log(path))
    with pytest.raises(TrackError, match=r"GPS positions scatter (9|10)\.\d m per axis.*--track"):
        track_from_log(laps[0])


def test_lat_acc_of_the_wrong_sign_is_not_fused(tmp_path, circuit):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=0.3, seed=1, lat_acc_sign=-1.0)
    laps, track, caught = build(path)
    assert any(re.search(r"lat_acc / speed\^2 is -(0\.9\d|1\.0\d) times the GPS curvature", message)
               and "not used" in message and "positive to the right" in message for message in caught)
    assert np.sum(track.curvature) * track.ds == pytest.approx(2 * math.pi, abs=0.01)


def run_cli(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_gps_all_zeros_is_one_line_error(tmp_path, circuit, capsys):
    path = tmp_path / "zeros.csv"
    gps_circuit.write_log(path, circuit, gps_all_zero=True)
    code, out, err = run_cli(["compare", "--log", path, "--vehicle", SUPERFJ, "--track-from-log",
                              "--report", tmp_path / "r.html"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "GPS" in err and "no fix" in err
    assert not (tmp_path / "r.html").exists()


@pytest.mark.slow
def test_cli_prints_circuit_warnings_on_stderr(tmp_path, circuit, capsys):
    path = tmp_path / "jump.csv"
    gps_circuit.write_log(path, circuit, white_m=0.3, jump_m=500.0, seed=6)
    code, out, err = run_cli(["compare", "--log", path, "--vehicle", SUPERFJ, "--track-from-log",
                              "--report", tmp_path / "r.html"], capsys)
    assert code == 0
    assert re.search(r"lapsim compare: warning \d+: lap 2: 3 GPS fixes up to 500 m off the line", err)


@pytest.mark.skipif(not (FUJI.exists() and GPS_NOISE_TOOL.exists()), reason="shared Fuji log or gps_noise.py absent")
@pytest.mark.slow
def test_fuji_with_added_gps_noise_compares_like_the_clean_log(tmp_path):
    noisy = tmp_path / "fuji_noisy.csv"
    subprocess.run([sys.executable, str(GPS_NOISE_TOOL), str(FUJI), str(noisy), "0.5", "1"], check=True)
    vehicle = load_vehicle(SUPERFJ)
    metrics = {}
    for name, path in (("clean", FUJI), ("noisy", noisy)):
        laps, track, caught = build(path)
        # the Fuji logger's gyro reads ~0.89 of the path's turn rate (mounting): calibrated, said once
        assert len(caught) == 1 and "yaw rate / speed is 0.8" in caught[0] and "calibrated" in caught[0]
        lap = laps[0]
        assert lap.lap_time == pytest.approx(117.476, abs=1e-9)
        assert 4500 < lap.length < 4520 and lap.distance_source == "speed"
        result = compare_lap(lap, solve_qss(track, vehicle), track_length=track.length)
        metrics[name] = (track.length, result.metrics["lap_time_simulated_s"], result.metrics["speed_rmse_kmh"])
    (l_clean, t_clean, rmse_clean), (l_noisy, t_noisy, rmse_noisy) = metrics["clean"], metrics["noisy"]
    assert rmse_clean <= 12.53                 # not worse than the flat 0.1 m smoothing it replaced
    assert abs(l_noisy / l_clean - 1) < 0.001
    assert abs(t_noisy / t_clean - 1) < 0.003
    assert abs(rmse_noisy - rmse_clean) < 1.0
    print(f"\nFuji clean: {l_clean:.1f} m, QSS {t_clean:.3f} s, RMSE {rmse_clean:.2f} km/h; "
          f"+0.5 m GPS noise: {l_noisy:.1f} m, QSS {t_noisy:.3f} s, RMSE {rmse_noisy:.2f} km/h")


def test_cli_warns_when_the_given_circuit_is_longer_than_the_logged_lap(tmp_path, circuit, capsys):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, white_m=0.3, seed=8)
    track_file = tmp_path / "bigger.csv"
    step = slice(None, None, 40)   # every 2 m
    rows = [f"{1.02 * x:.4f},{1.02 * y:.4f}" for x, y in zip(circuit.x[:-1][step], circuit.y[:-1][step])]
    track_file.write_text("x_m,y_m\n" + "\n".join(rows) + "\n")
    code, out, err = run_cli(["compare", "--log", path, "--vehicle", SUPERFJ, "--track", track_file,
                              "--report", tmp_path / "r.html"], capsys)
    assert code == 0
    assert re.search(r"warning \d+: lap 2: the logged lap is 2703 m, the circuit given 275\d m \(-2\.0 %; "
                     r"the GPS line of the log is 2703 m\)", err), err


def test_gps_smoothing_override_sets_the_rms_distance(tmp_path, circuit):
    path = tmp_path / "log.csv"
    gps_circuit.write_log(path, circuit, gps_hz=10.0, white_m=0.5, seed=9)
    laps = split_laps(read_log(path))
    chosen = laps[0].session.line()
    assert chosen.chosen_by == "gcv" and chosen.residual_rms_m == pytest.approx(0.5 * math.sqrt(2), rel=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LapsimWarning)
        track_from_log(laps[0], gps_smoothing_m=1.5)
    forced = laps[0].session.line(1.5)
    assert forced.chosen_by == "rms" and forced.residual_rms_m == pytest.approx(1.5, rel=0.01)
    assert forced.cutoff_m > 2 * chosen.cutoff_m
