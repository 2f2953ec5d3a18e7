"""lapsim.circuit and ``lapsim circuit``: the circuit fingerprint.

References: the closed form of a constant-radius circle (v = sqrt(mu g R), so T ~ mu^-1/2 and
nothing else matters without resistances), one-at-a-time central differences of solve_qss
for the factorial's elasticities, and the real Fuji log's raw samples for the logged phases.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from lapsim.analysis import (
    BRAKE_ON_PA,
    FULL_THROTTLE,
    LapTrace,
    circuit_fingerprint,
    closest_known,
    fingerprint,
    fingerprint_distance,
    lap_time_sensitivity,
    logged_trace,
)
from lapsim.cli import main
from lapsim.logs import read_log, select_lap, track_from_log
from lapsim.solvers.qss import solve_qss
from lapsim.model import EXAMPLE_TRACK, EXAMPLE_VEHICLE, load_vehicle, track_from_segments

ROOT = Path(__file__).resolve().parents[1]
FUJI_DIR = ROOT.parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
FUJI_2 = FUJI_DIR / "fuji_sfj_lap_2m00_433.csv"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"
needs_fuji = pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def circle():
    radius = 80.0
    return track_from_segments(["left"], [2 * math.pi * radius], [radius], window=1), radius


def test_circle_without_resistances_elasticities_in_closed_form(circle, car):
    track, radius = circle
    ideal = car.with_params(drag_coefficient=0.0, rolling_resistance_u0=0.0, rolling_resistance_u1=0.0, effects={})
    lap = solve_qss(track, ideal)
    mu, g = ideal.friction_coefficient, ideal.gravity
    assert lap.lap_time == pytest.approx(2 * math.pi * radius / math.sqrt(mu * g * radius), rel=1e-3)
    e = lap_time_sensitivity(track, ideal)
    assert e["mu"] == pytest.approx(-0.5, abs=1e-3)          # T = 2 pi R / sqrt(mu g R)
    for name in ("CdA", "mass", "power"):
        assert e[name] == pytest.approx(0.0, abs=1e-6), name
    fp = fingerprint(_sim_trace(track, ideal), track, ideal, sensitivity=False)
    assert fp["braking"]["events"] == 0 and fp["phases"]["braking_share"] == 0.0
    assert fp["phases"]["cornering_share"] == pytest.approx(1.0)
    assert fp["top_speed"]["time_above_90pct_s"] == pytest.approx(lap.lap_time, rel=1e-9)


def _sim_trace(track, vehicle):
    from lapsim.analysis import simulated_trace

    return simulated_trace(track, solve_qss(track, vehicle))


def test_factorial_elasticities_match_central_differences(track, car):
    e = lap_time_sensitivity(track, car)
    h = 0.01
    fields = {"mu": "friction_coefficient", "CdA": "drag_coefficient", "mass": "mass"}
    for name, field in fields.items():
        p0 = getattr(car, field)
        up = solve_qss(track, car.with_params(**{field: p0 * math.exp(h)})).lap_time
        down = solve_qss(track, car.with_params(**{field: p0 * math.exp(-h)})).lap_time
        assert e[name] == pytest.approx((math.log(up) - math.log(down)) / (2 * h), abs=0.01), name
    up = solve_qss(track, car.with_params(**{"power_loss.torque_scale": math.exp(h)})).lap_time
    down = solve_qss(track, car.with_params(**{"power_loss.torque_scale": math.exp(-h)})).lap_time
    assert e["power"] == pytest.approx((math.log(up) - math.log(down)) / (2 * h), abs=0.01)
    assert e["mu"] < 0 and e["power"] < 0 and e["CdA"] > 0 and e["mass"] > 0
    T = solve_qss(track, car).lap_time
    assert e["seconds_per_percent"]["mu"] == pytest.approx(e["mu"] * T / 100, rel=0.01)


def test_phases_of_a_hand_made_trace(circle, car):
    track, _ = circle
    n = track.s.size
    step = np.full(n, 0.01)
    braking = np.zeros(n, bool)
    braking[: n // 4] = True
    full = np.zeros(n, bool)
    full[n // 4: n // 4 + n // 2] = True
    trace = LapTrace(track.s, np.full(n, 20.0), step, braking, full, float(step.sum()), "simulated")
    fp = fingerprint(trace, track, car, sensitivity=False)
    assert fp["phases"]["braking_share"] == pytest.approx((n // 4) / n)
    assert fp["phases"]["full_throttle_share"] == pytest.approx((n // 2) / n)
    assert fp["phases"]["part_throttle_share"] == pytest.approx(1 - (n // 4 + n // 2) / n)


def test_example_circuit_fingerprint_is_consistent(track, car):
    fp = circuit_fingerprint(track, car, name="example")
    ph = fp["phases"]
    assert ph["full_throttle_share"] + ph["braking_share"] + ph["part_throttle_share"] == pytest.approx(1.0)
    classes = fp["corners_by_speed_class"]
    speeds = np.array(classes["apex_speeds_kmh"])
    assert classes["slow"] == (speeds < 100).sum() and classes["fast"] == (speeds > 160).sum()
    assert classes["slow"] + classes["medium"] + classes["fast"] == fp["braking"]["events"] == speeds.size
    table = solve_qss(track, car).table
    assert fp["top_speed"]["kmh"] == pytest.approx(table["v"].max() * 3.6)
    for event in fp["braking"]["list"]:
        assert event["drop_kmh"] >= 8.0 and 0 < event["peak_decel_g"] < 2.5
    assert fingerprint_distance(fp, fp) == 0.0


def test_closest_known_is_the_nearest(track, car, circle):
    ring, _ = circle
    a = circuit_fingerprint(track, car, name="example")
    b = circuit_fingerprint(ring, car, name="ring")
    slower = circuit_fingerprint(track, car.with_params(mass=1.02 * car.mass), name="example, heavier")
    found = closest_known(a, [b, slower])
    assert found["circuit"] == "example, heavier"
    assert [r["circuit"] for r in found["ranking"]] == ["example, heavier", "ring"]
    assert found["ranking"][0]["distance"] < found["ranking"][1]["distance"]


@needs_fuji
def test_fuji_logged_phases_against_the_raw_samples():
    lap = select_lap(read_log(FUJI), "fastest")
    track = track_from_log(lap, ds=1.0)
    vehicle = load_vehicle(SUPERFJ)
    fp = fingerprint(logged_trace(lap, track), track, vehicle, sensitivity=False)
    data = lap.data
    dt = np.diff(data["time"].to_numpy())
    brake = data["brake"].to_numpy()[:-1] > BRAKE_ON_PA
    full = ~brake & (data["throttle"].to_numpy()[:-1] >= FULL_THROTTLE)
    assert fp["phases"]["braking_share"] == pytest.approx(dt[brake].sum() / dt.sum(), abs=0.02)
    assert fp["phases"]["full_throttle_share"] == pytest.approx(dt[full].sum() / dt.sum(), abs=0.02)
    v = data["speed"].to_numpy() * 3.6
    assert fp["top_speed"]["kmh"] == pytest.approx(v.max(), abs=0.5)      # 209.4 km/h (SOURCE.md)
    above = dt[0.5 * (v[1:] + v[:-1]) >= 0.9 * fp["top_speed"]["kmh"]].sum()
    assert fp["top_speed"]["time_above_90pct_s"] == pytest.approx(above, abs=0.5)
    assert fp["lap_time_s"] == pytest.approx(117.476)


@needs_fuji
@pytest.mark.skipif(not FUJI_2.exists(), reason=f"second Fuji log not found at {FUJI_DIR}")
def test_cli_circuit_fuji_is_closest_to_fuji(tmp_path, capsys):
    """Fuji lap 7 against the bundled circuit and another Fuji lap (a log): the known circuit
    closest to Fuji is Fuji."""
    out = tmp_path / "fp.json"
    code, stdout, err = run_cli(["circuit", "--log", FUJI, "--vehicle", SUPERFJ, "--compare", EXAMPLE_TRACK,
                                 "--compare", FUJI_2, "--json", out], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["source"] == "logged" and doc["simulated"]["source"] == "simulated"
    assert [c["circuit"] for c in doc["compared"]] == ["example_circuit", "fuji_sfj_lap_2m00_433 lap 8"]
    assert doc["known"] == ["example_circuit", "fuji_sfj_lap_2m00_433 lap 8"]   # bundled and compared: once
    ranking = doc["closest_known"]["ranking"]
    assert doc["closest_known"]["circuit"] == "fuji_sfj_lap_2m00_433 lap 8"
    assert ranking[0]["distance"] < 0.5 * ranking[1]["distance"]
    for key in ("mu", "CdA", "mass", "power"):
        assert math.isfinite(doc["sensitivity"][key])
    assert "closest known circuit: fuji_sfj_lap_2m00_433 lap 8" in stdout
    assert stdout.splitlines()[0].count("|") == 2                         # three circuits side by side


def test_cli_circuit_track(tmp_path, capsys):
    out = tmp_path / "fp.json"
    code, stdout, err = run_cli(["circuit", "--track", EXAMPLE_TRACK, "--json", out], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["vehicle"] == load_vehicle(EXAMPLE_VEHICLE).name
    assert doc["known"] == [] and doc["closest_known"]["circuit"] is None   # itself is not "known" to itself


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", ["json is the track", "missing compare", "unwritable json"])
def test_cli_circuit_bad_input(tmp_path, capsys, case):
    before = _digest(EXAMPLE_TRACK)
    blocker = tmp_path / "file"
    blocker.write_text("x\n")
    json_path = {"json is the track": EXAMPLE_TRACK, "unwritable json": blocker / "fp.json"}.get(case,
                                                                                              tmp_path / "fp.json")
    args = ["circuit", "--track", EXAMPLE_TRACK, "--json", json_path]
    if case == "missing compare":
        args += ["--compare", tmp_path / "nope.csv"]
    code, stdout, err = run_cli(args, capsys)
    assert code == 2, (case, stdout, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lapsim circuit: error: ")
    assert _digest(EXAMPLE_TRACK) == before and not (tmp_path / "fp.json").exists()
