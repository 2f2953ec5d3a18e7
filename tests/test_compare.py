"""lapsim.analysis._compare and ``lapsim compare``: simulation against measurement.

The references are independent of the code under test: lap times straight from the two
LapResults, RMSE sums written out by hand or computed over the logger's time samples, sector
times read off the simulated tables directly.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lapsim.cli import main
from lapsim.analysis import (
    Comparison,
    braking_points_and_apexes,
    compare_lap,
    measured_on_grid,
    speed_rmse_batch,
)
from lapsim.errors import LapsimError
from lapsim.logs import Lap
from lapsim.logs import write_aim_csv
from lapsim.solvers.qss import LapResult, qss_batch, solve_qss
from lapsim.model import EXAMPLE_TRACK
from lapsim.model import EXAMPLE_VEHICLE

FUJI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
SUPERFJ = Path(__file__).resolve().parents[1] / "python" / "lapsim" / "data" / "superfj.toml"
KMH = 3.6
EARTH_R = 6378137.0


# ============================================================================ fixtures / helpers
@pytest.fixture(scope="module")
def base(track, car):
    return solve_qss(track, car)


@pytest.fixture(scope="module")
def draggy(track, car):
    return solve_qss(track, car.with_params(drag_coefficient=1.1 * car.drag_coefficient))


def closed_profile(result: LapResult, track):
    """(s, t, v) of a closed QSS lap including the point back at the line (s = L, t = lap time)."""
    tab = result.table
    s = np.append(tab["s"].to_numpy(), track.length)
    t = np.append(tab["t"].to_numpy(), result.lap_time)
    v = np.append(tab["v"].to_numpy(), tab["v"].iloc[0])
    return s, t, v


def lap_by_distance(result: LapResult, track, *, stretch: float = 1.0) -> Lap:
    """A measured-like Lap with one sample per simulated point (distance optionally stretched)."""
    s, t, v = closed_profile(result, track)
    data = pd.DataFrame({"time": t, "distance": s * stretch, "speed": v})
    return Lap(number=1, t_start=0.0, t_end=result.lap_time, lap_time=result.lap_time, data=data,
               source="synthetic")


def time_samples(result: LapResult, track, rate: float = 20.0):
    """The simulated lap as a logger would sample it: uniform time steps (s, t, v, a_x, a_y)."""
    s, t, v = closed_profile(result, track)
    tab = result.table
    tk = np.arange(0.0, result.lap_time, 1.0 / rate)
    tk = np.append(tk, result.lap_time)
    sk = np.interp(tk, t, s)
    vk = np.interp(tk, t, v)
    ax = np.interp(sk, s[:-1], tab["a_x"].to_numpy())
    ay = np.interp(sk, s[:-1], tab["a_y"].to_numpy())
    return sk, tk, vk, ax, ay


def lap_by_time(result: LapResult, track, rate: float = 20.0) -> Lap:
    sk, tk, vk, ax, ay = time_samples(result, track, rate)
    data = pd.DataFrame({"time": tk, "distance": sk, "speed": vk, "lat_acc": ay, "lon_acc": ax})
    return Lap(number=1, t_start=0.0, t_end=result.lap_time, lap_time=result.lap_time, data=data,
               source="synthetic-20Hz")


# ============================================================================ compare_lap: synthetic
def test_same_simulation_is_a_perfect_match(track, base):
    cmp = compare_lap(lap_by_distance(base, track), base, track_length=track.length)
    m = cmp.metrics
    assert isinstance(cmp, Comparison)
    assert m["lap_time_error_pct"] == pytest.approx(0.0, abs=1e-9)
    assert m["speed_rmse_kmh"] < 1e-6
    assert m["speed_rmse_unweighted_kmh"] < 1e-6
    assert max(abs(d) for d in m["sector_deltas_s"]) < 1e-6
    assert m["distance_scale"] == pytest.approx(1.0, abs=1e-12)
    assert m["top_speed_measured_kmh"] == pytest.approx(m["top_speed_simulated_kmh"])
    assert m["lap_time_measured_s"] == pytest.approx(base.lap_time)
    assert json.loads(json.dumps(m)) == m  # JSON-ready
    for key in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh",
                "speed_rmse_unweighted_kmh", "max_speed_error_kmh", "max_speed_error_at_m",
                "min_speed_error_kmh", "min_speed_error_at_m", "sector_deltas_s", "distance_scale",
                "top_speed_measured_kmh", "top_speed_simulated_kmh"):
        assert key in m, key


def test_same_simulation_without_track_length_infers_the_closing_step(track, base):
    m = compare_lap(lap_by_distance(base, track), base).metrics
    assert m["lap_length_simulated_m"] == pytest.approx(track.length, rel=1e-12)
    assert m["speed_rmse_kmh"] < 1e-6


def test_more_drag_is_slower_with_the_papers_sign(track, base, draggy):
    assert draggy.lap_time > base.lap_time  # premise
    m = compare_lap(lap_by_distance(base, track), draggy, track_length=track.length).metrics
    expected = 100.0 * (draggy.lap_time - base.lap_time) / base.lap_time
    assert m["lap_time_error_pct"] > 0
    assert m["lap_time_error_pct"] == pytest.approx(expected, rel=1e-12)
    assert m["speed_rmse_kmh"] > 0.5
    # the simulation is slower nearly everywhere: the most negative error is the big one (drag helps
    # braking, so the draggy car may be a little faster late in a braking zone)
    assert m["min_speed_error_kmh"] < -1.0
    assert m["max_speed_error_kmh"] < 0.25 * abs(m["min_speed_error_kmh"])
    assert m["top_speed_simulated_kmh"] < m["top_speed_measured_kmh"]
    # the largest deficit is where the speed is highest (drag ~ v^2): at the fastest point +- 300 m
    s, _, v = closed_profile(base, track)
    assert abs(m["min_speed_error_at_m"] - s[np.argmax(v)]) < 300.0


def test_weighted_rmse_against_a_direct_sum_on_the_track_grid(track, base, draggy):
    m = compare_lap(lap_by_distance(base, track), draggy, track_length=track.length).metrics
    vb = base.table["v"].to_numpy()
    vd = draggy.table["v"].to_numpy()
    w = track.ds / vb                       # time spent at each point of the closed grid
    ref = KMH * math.sqrt(np.sum(w * (vd - vb) ** 2) / np.sum(w))
    ref_unweighted = KMH * math.sqrt(np.mean((vd - vb) ** 2))
    assert m["speed_rmse_kmh"] == pytest.approx(ref, rel=5e-3)
    assert m["speed_rmse_unweighted_kmh"] == pytest.approx(ref_unweighted, rel=5e-3)
    # drag costs speed where the car is fast, so weighting by time lowers the RMSE
    assert m["speed_rmse_kmh"] < m["speed_rmse_unweighted_kmh"]


def test_weighted_rmse_is_the_rmse_over_the_loggers_time_samples(track, base, draggy):
    """The paper's 'RMSE based on time step distribution': a plain RMSE over uniform time samples."""
    lap = lap_by_time(base, track, rate=20.0)
    m = compare_lap(lap, draggy, track_length=track.length).metrics
    sd, _, vd = closed_profile(draggy, track)
    sk, vk = lap.data["distance"].to_numpy(), lap.data["speed"].to_numpy()
    ref = KMH * math.sqrt(np.mean((np.interp(sk, sd, vd) - vk) ** 2))
    assert m["speed_rmse_kmh"] == pytest.approx(ref, rel=0.02)
    assert abs(m["speed_rmse_kmh"] - ref) < abs(m["speed_rmse_unweighted_kmh"] - ref)


def test_hand_computed_tiny_example():
    # measured 10, 20, 40 m/s at 0, 1, 2 m; simulated 12, 20, 36 m/s: errors +2, 0, -4
    # cells 0.5, 1, 0.5 m -> time weights 0.05, 0.05, 0.0125 s
    # weighted: (0.05*4 + 0.0125*16) / 0.1125 = 0.4 / 0.1125;  per metre: (0.5*4 + 0.5*16) / 2 = 5
    lap = Lap(number=1, t_start=0.0, t_end=0.075, lap_time=0.075, source="tiny",
              data=pd.DataFrame({"time": [0.0, 0.0667, 0.075], "distance": [0.0, 1.0, 2.0],
                                 "speed": [10.0, 20.0, 40.0]}))
    sim = LapResult(lap_time=0.08, method="qss",
                    table=pd.DataFrame({"t": [0.0, 0.07, 0.08], "s": [0.0, 1.0, 2.0], "v": [12.0, 20.0, 36.0]}))
    m = compare_lap(lap, sim, ds=1.0, sectors=[1.0]).metrics
    assert m["speed_rmse_kmh"] == pytest.approx(KMH * math.sqrt(0.4 / 0.1125), rel=1e-12)
    assert m["speed_rmse_unweighted_kmh"] == pytest.approx(KMH * math.sqrt(5.0), rel=1e-12)
    assert m["max_speed_error_kmh"] == pytest.approx(2.0 * KMH)
    assert m["max_speed_error_at_m"] == 0.0
    assert m["min_speed_error_kmh"] == pytest.approx(-4.0 * KMH)
    assert m["min_speed_error_at_m"] == 2.0
    assert m["sector_deltas_s"] == pytest.approx([0.07 - 0.0667, 0.01 - 0.0083])
    assert m["lap_time_error_pct"] == pytest.approx(100 * (0.08 - 0.075) / 0.075)
    assert m["top_speed_simulated_kmh"] == pytest.approx(36.0 * KMH)


@pytest.mark.parametrize("sectors", [3, 7, [500.0, 1234.5, 3000.0]])
def test_sector_deltas_sum_to_the_lap_time_difference(track, base, draggy, sectors):
    m = compare_lap(lap_by_time(base, track), draggy, sectors=sectors, track_length=track.length).metrics
    deltas = m["sector_deltas_s"]
    assert len(deltas) == (sectors if isinstance(sectors, int) else len(sectors) + 1)
    assert sum(deltas) == pytest.approx(draggy.lap_time - base.lap_time, abs=1e-9)
    assert all(d > 0 for d in deltas)  # more drag loses time in every sector
    # the first sector read directly off the two tables
    b1 = m["sector_boundaries_m"][1]
    sb, tb, _ = closed_profile(base, track)
    sd, td, _ = closed_profile(draggy, track)
    assert deltas[0] == pytest.approx(np.interp(b1, sd, td) - np.interp(b1, sb, tb), abs=2e-3)


def test_small_length_difference_is_rescaled_and_reported(track, base, draggy):
    m = compare_lap(lap_by_distance(base, track, stretch=1.02), base, track_length=track.length).metrics
    assert m["distance_scale"] == pytest.approx(1.02, rel=1e-9)
    assert m["speed_rmse_kmh"] < 1e-6  # the same trace, only stretched
    assert m["lap_length_measured_m"] == pytest.approx(1.02 * track.length)


@pytest.mark.parametrize("stretch", [1.035, 0.95])
def test_wrong_track_length_is_an_error(track, base, stretch):
    with pytest.raises(LapsimError, match=r"track and log lengths differ by [-+]?\d+(\.\d+)? %"):
        compare_lap(lap_by_distance(base, track, stretch=stretch), base, track_length=track.length)


def test_fmu_style_table_by_time_past_the_line(track, base):
    """A table by time (many rows per metre when slow, a few rows past the line) aligns too."""
    sk, tk, vk, ax, _ = time_samples(base, track, rate=100.0)
    over = tk[-1] + np.arange(1, 6) * 0.01
    s_over = track.length + vk[-1] * (over - tk[-1])
    tab = pd.DataFrame({"t": np.append(tk, over), "s": np.append(sk, s_over), "v": np.append(vk, [vk[-1]] * 5)})
    fmu = LapResult(lap_time=base.lap_time, table=tab, method="fmu")
    m = compare_lap(lap_by_distance(base, track), fmu, track_length=track.length).metrics
    assert m["method"] == "fmu"
    assert m["lap_time_error_pct"] == pytest.approx(0.0, abs=1e-9)
    assert m["speed_rmse_kmh"] < 0.05
    assert m["distance_scale"] == pytest.approx(1.0)


def test_bad_inputs_to_compare_lap(track, base):
    lap = lap_by_distance(base, track)
    with pytest.raises(LapsimError, match="sectors"):
        compare_lap(lap, base, sectors=0)
    with pytest.raises(LapsimError, match="ds"):
        compare_lap(lap, base, ds=-1.0)
    no_speed = Lap(number=3, t_start=0, t_end=1, lap_time=1, data=lap.data.drop(columns=["speed"]))
    with pytest.raises(LapsimError, match="speed"):
        compare_lap(no_speed, base)


# ============================================================================ batch cost
def test_speed_rmse_batch_against_a_loop():
    rng = np.random.default_rng(3)
    S = rng.uniform(10, 60, size=(37, 211))
    m = rng.uniform(10, 60, size=211)
    w = rng.uniform(0.01, 0.1, size=211)
    ref = np.array([math.sqrt(sum(w[j] * (S[i, j] - m[j]) ** 2 for j in range(211)) / w.sum())
                    for i in range(37)])
    assert speed_rmse_batch(S, m, w) == pytest.approx(ref, rel=1e-12)
    assert speed_rmse_batch(S, m, w, chunk_rows=5) == pytest.approx(ref, rel=1e-12)
    assert float(speed_rmse_batch(S[4], m, w)) == pytest.approx(ref[4], rel=1e-12)
    assert speed_rmse_batch(np.tile(m, (3, 1)), m, w) == pytest.approx(np.zeros(3), abs=1e-12)
    with pytest.raises(LapsimError):
        speed_rmse_batch(S, m[:-1], w)
    with pytest.raises(LapsimError):
        speed_rmse_batch(S, m, -w)


def test_measured_on_grid_with_qss_batch_matches_compare_lap(track, car, base, draggy):
    lap = lap_by_distance(base, track)
    speed, weights = measured_on_grid(lap, track)
    assert speed.shape == weights.shape == track.s.shape
    assert speed == pytest.approx(base.table["v"].to_numpy(), rel=1e-9)
    assert weights.sum() == pytest.approx(base.lap_time, rel=2e-3)  # the weights are the time spent
    cd = car.drag_coefficient
    batch = qss_batch(track, car, {"drag_coefficient": np.array([cd, 1.1 * cd, 1.2 * cd])}, return_speed=True)
    rmse = KMH * speed_rmse_batch(batch.speed, speed, weights)
    ref = compare_lap(lap, draggy, track_length=track.length).metrics["speed_rmse_kmh"]
    assert rmse[0] < 1e-6
    assert rmse[1] == pytest.approx(ref, rel=5e-3)
    assert rmse[2] > rmse[1]
    with pytest.raises(LapsimError, match="differ by"):
        measured_on_grid(lap_by_distance(base, track, stretch=1.1), track)


# ============================================================================ markers
def test_braking_points_and_apexes_on_a_wave_with_wiggles():
    d = np.arange(0.0, 3000.0, 1.0)
    v = (120 + 40 * np.cos(2 * np.pi * (d - 250.0) / 1000.0) + 1.5 * np.sin(2 * np.pi * d / 37.0)) / KMH
    braking, apexes = braking_points_and_apexes(d, v)
    # maxima at 250, 1250, 2250 m; minima at 750, 1750, 2750 m
    assert len(braking) == 3 and len(apexes) == 3
    assert np.abs(d[braking] - [250, 1250, 2250]).max() < 40
    assert np.abs(d[apexes] - [750, 1750, 2750]).max() < 40
    # wiggles of 3 km/h peak to peak alone are no corners
    flat = (150 + 1.5 * np.sin(2 * np.pi * d / 37.0)) / KMH
    b2, a2 = braking_points_and_apexes(d, flat)
    assert b2.size == 0 and a2.size == 0


def test_braking_points_and_apexes_on_a_qss_lap(track, base):
    s, _, v = closed_profile(base, track)
    braking, apexes = braking_points_and_apexes(s, v)
    assert braking.size >= 3 and apexes.size >= 3
    merged = sorted([(i, "b") for i in braking] + [(i, "a") for i in apexes])
    kinds = [k for _, k in merged]
    assert all(kinds[i] != kinds[i + 1] for i in range(len(kinds) - 1))  # they alternate
    for i in braking:
        assert v[i] >= v[max(0, i - 1)] and v[i] >= v[i + 1]  # a local maximum
    for i in apexes:
        assert v[i] <= v[i - 1] and v[i] <= v[i + 1]  # a local minimum
        assert base.table["brake_force"].iloc[max(0, i - 3)] > 0 or base.table["a_x"].iloc[i - 3] < 0


# ============================================================================ CLI
def write_synthetic_log(path: Path, result: LapResult, track, *, gps: bool = True, lead: float = 3.0) -> Path:
    """An AiM export of the simulated lap at 20 Hz, with beacon markers at the lap's start and end."""
    s, t, v = closed_profile(result, track)
    L, T = track.length, result.lap_time
    ts = np.arange(0.0, T + 2 * lead, 0.05)          # session time
    tl = np.mod(ts - lead, T)                          # lap time, periodic
    sk = np.interp(tl, t, s)
    df = pd.DataFrame({"time": ts, "speed": np.interp(tl, t, v),
                       "lat_acc": np.interp(sk, s[:-1], result.table["a_y"].to_numpy()),
                       "lon_acc": np.interp(sk, s[:-1], result.table["a_x"].to_numpy())})
    if gps:
        tx, ty = np.append(track.x, track.x[0]), np.append(track.y, track.y[0])
        x, y = np.interp(sk, s, tx), np.interp(sk, s, ty)
        lat0, lon0 = 35.37, 138.93
        df["latitude"] = lat0 + np.degrees(y / EARTH_R)
        df["longitude"] = lon0 + np.degrees(x / (EARTH_R * math.cos(math.radians(lat0))))
    return write_aim_csv(path, df, {"session": "synthetic", "vehicle": "touring car",
                                    "beacon_markers_s": [lead, lead + T]})


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_synthetic_log_against_its_own_track(tmp_path, track, base, capsys):
    log = write_synthetic_log(tmp_path / "synthetic.csv", base, track)
    report, metrics = tmp_path / "out" / "report.html", tmp_path / "out" / "metrics.json"
    code, out, err = run_cli(["compare", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                              "--report", report, "--json", metrics], capsys)
    assert code == 0, err
    m = json.loads(metrics.read_text())
    assert m["lap_time_measured_s"] == pytest.approx(base.lap_time, abs=1e-3)
    assert abs(m["lap_time_error_pct"]) < 1e-2
    assert m["speed_rmse_kmh"] < 0.5
    lines = dict(line.split(": ", 1) for line in out.strip().splitlines())
    assert set(lines) == {"lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh"}
    assert float(lines["speed_rmse_kmh"]) == pytest.approx(m["speed_rmse_kmh"], abs=1e-3)
    assert report.read_text().count("data:image/png;base64,") == 3


def test_cli_fmu_method_uses_driver_drive_lap(tmp_path, track, base, capsys, monkeypatch):
    import lapsim.solvers.fmu  # the CLI takes drive_lap from the public face

    calls = []

    def fake_drive_lap(trk, vehicle):
        calls.append((trk.length, vehicle.name))
        sk, tk, vk, _, _ = time_samples(base, track, rate=50.0)
        return LapResult(lap_time=base.lap_time, table=pd.DataFrame({"t": tk, "s": sk, "v": vk}), method="fmu")

    monkeypatch.setattr(lapsim.solvers.fmu, "drive_lap", fake_drive_lap)
    log = write_synthetic_log(tmp_path / "synthetic.csv", base, track, gps=False)
    metrics = tmp_path / "m.json"
    code, out, err = run_cli(["compare", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                              "--method", "fmu", "--report", tmp_path / "r.html", "--json", metrics], capsys)
    assert code == 0, err
    assert len(calls) == 1 and calls[0][0] == pytest.approx(track.length, rel=1e-3)
    m = json.loads(metrics.read_text())
    assert m["method"] == "fmu"
    assert abs(m["lap_time_error_pct"]) < 1e-2 and m["speed_rmse_kmh"] < 0.5


def test_cli_fmu_method_without_drive_lap_is_a_clear_error(tmp_path, track, base, capsys, monkeypatch):
    import lapsim.solvers.fmu

    monkeypatch.delattr(lapsim.solvers.fmu, "drive_lap")
    log = write_synthetic_log(tmp_path / "synthetic.csv", base, track, gps=False)
    code, out, err = run_cli(["compare", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                              "--method", "fmu", "--report", tmp_path / "r.html"], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "drive_lap" in err
    assert not (tmp_path / "r.html").exists()


@pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")
@pytest.mark.slow
def test_cli_real_fuji_lap_end_to_end(tmp_path, capsys, numbers_shown):
    report, metrics, plot = tmp_path / "fuji.html", tmp_path / "fuji.json", tmp_path / "speed.png"
    code, out, err = run_cli(["compare", "--log", FUJI, "--vehicle", SUPERFJ, "--track-from-log",
                              "--report", report, "--json", metrics, "--speed-plot", plot], capsys)
    assert code == 0, err
    m = json.loads(metrics.read_text())
    assert m["lap_time_measured_s"] == pytest.approx(117.476, abs=0.05)
    for key, value in m.items():
        if isinstance(value, float):
            assert math.isfinite(value), key
    assert all(math.isfinite(d) for d in m["sector_deltas_s"])
    assert sum(m["sector_deltas_s"]) == pytest.approx(m["lap_time_simulated_s"] - m["lap_time_measured_s"],
                                                      abs=1e-6)
    assert m["top_speed_measured_kmh"] == pytest.approx(209.4, abs=0.1)  # SOURCE.md: 59.6 to 209.4 km/h
    assert abs(m["distance_scale"] - 1.0) < 0.01  # the track is the log's own GPS path
    assert 0 < m["speed_rmse_kmh"] < 60 and 0 < m["lap_time_simulated_s"] < 300
    text = report.read_text()
    assert text.count("data:image/png;base64,") == 3
    assert "m3rlin45/libxrk" in text and "MIT" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.splitlines()[0] == f"lap_time_measured_s: {m['lap_time_measured_s']:.3f}"
    with numbers_shown:
        print("\nFuji Super FJ, uncalibrated superfj.toml, QSS on the track from the log:")
        for key in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh",
                    "speed_rmse_unweighted_kmh", "top_speed_measured_kmh", "top_speed_simulated_kmh",
                    "max_speed_error_kmh", "max_speed_error_at_m", "min_speed_error_kmh",
                    "min_speed_error_at_m", "sector_deltas_s", "distance_scale"):
            print(f"  {key}: {m[key]}")


def _bad_vehicle(tmp_path: Path) -> Path:
    text, count = re.subn(r"(?m)^mass_kg\s*=.*$", "mass_kg = -1200.0", EXAMPLE_VEHICLE.read_text())
    assert count == 1
    path = tmp_path / "bad_car.toml"
    path.write_text(text)
    return path


def _bad_cases(tmp_path: Path, track, base):
    good_log = write_synthetic_log(tmp_path / "good.csv", base, track, gps=False)
    garbage = tmp_path / "garbage.csv"
    garbage.write_text("this is not\x00 a log file\n\n\n")
    no_speed = tmp_path / "no_speed.csv"
    write_aim_csv(no_speed, pd.DataFrame({"time": np.arange(0, 100, 0.05), "throttle": 0.5}),
                  {"beacon_markers_s": [10.0, 90.0]})
    short_track = tmp_path / "short.csv"
    a = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    pd.DataFrame({"x_m": 300 * np.cos(a), "y_m": 300 * np.sin(a)}).to_csv(short_track, index=False)
    v = ["--vehicle", EXAMPLE_VEHICLE]
    t = ["--track", EXAMPLE_TRACK]
    return {
        "missing log": ["--log", tmp_path / "nope.csv", *v, *t],
        "malformed log": ["--log", garbage, *v, *t],
        "missing speed channel": ["--log", no_speed, *v, "--track-from-log"],
        "missing vehicle": ["--log", good_log, "--vehicle", tmp_path / "nope.toml", *t],
        "impossible vehicle": ["--log", good_log, "--vehicle", _bad_vehicle(tmp_path), *t],
        "missing track": ["--log", good_log, *v, "--track", tmp_path / "nope_track.csv"],
        "wrong track": ["--log", good_log, *v, "--track", short_track],
        "no such lap": ["--log", good_log, *v, *t, "--lap", "42"],
        "bad lap argument": ["--log", good_log, *v, *t, "--lap", "quickest"],
        "bad sectors": ["--log", good_log, *v, *t, "--sectors", "a,b"],
        "bad ds": ["--log", good_log, *v, *t, "--ds", "-2"],
    }


CASES = ["missing log", "malformed log", "missing speed channel", "missing vehicle", "impossible vehicle",
         "missing track", "wrong track", "no such lap", "bad lap argument", "bad sectors", "bad ds"]


@pytest.mark.parametrize("case", CASES)
def test_cli_bad_input_exit_2_one_line_nothing_written(tmp_path, track, base, capsys, case):
    args = _bad_cases(tmp_path, track, base)[case]
    out_dir = tmp_path / "out"
    code, out, err = run_cli(["compare", *args, "--report", out_dir / "r.html", "--json", out_dir / "m.json",
                              "--speed-plot", out_dir / "s.png"], capsys)
    assert code == 2, (case, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("lapsim compare: error: ")
    assert out == ""
    assert not out_dir.exists() or not any(out_dir.iterdir())
    if case == "wrong track":
        assert "differ by" in err
