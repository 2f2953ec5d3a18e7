"""lapsim identify: a vehicle file from a log.

References are independent of the code under test: the synthetic logs come from
``lapsim.analysis._synth`` driving known vehicles (the truth is the vehicle the FMU was given); the
coast-down check integrates the textbook's longitudinal equation (Eq. 4.12, grade included)
in closed form; the real Fuji lap is judged by ``lapsim compare`` against the hand-made file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lapsim.cli import main
from lapsim.identify._vehicle import _fill_gears, _match_gears, _torque_table, identify_log, identify_vehicle
from lapsim.units import RPM
from lapsim.logs import write_aim_csv
from lapsim.analysis import synthesize, write_synthetic_log
from lapsim.model import EXAMPLE_TRACK, load_track, track_from_segments
from lapsim.model import EXAMPLE_VEHICLE, MAX_TABLE_POINTS, load_vehicle, save_vehicle

ROOT = Path(__file__).resolve().parents[1]
FUJI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"
G = 9.81


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def drag_strip():
    """Two 1300 m straights, a 40 m hairpin and two 10 m square turns: every gear is used at full load."""
    l1, r1, r2 = 1300.0, 40.0, 10.0
    return track_from_segments(
        ["straight", "left", "straight", "left", "straight", "left"],
        [l1, math.pi * r1, l1, math.pi * r2 / 2, 2 * r1 - 2 * r2, math.pi * r2 / 2],
        [0, r1, 0, r2, 0, r2], upsample=4, window=3, base_step_m=2.0, name="drag strip")


def touring_truth():
    return load_vehicle(EXAMPLE_VEHICLE)


def touring_base(truth):
    """What a user might start from: wrong drag, grip, torque, gears and u0; R, final drive, eta, u1 right."""
    return truth.with_params(drag_coefficient=0.30, friction_coefficient=1.0, rolling_resistance_u0=0.02,
                             gear_ratios=tuple(g * 1.05 for g in truth.gear_ratios),
                             engine_torque_table=tuple(0.8 * t for t in truth.engine_torque_table))


def formula_truth():
    """A light RWD formula car that is not the bundled Super FJ file (which is its base)."""
    v = load_vehicle(SUPERFJ)
    return v.with_params(name="modified Super FJ", drag_coefficient=0.80, friction_coefficient=1.45,
                         gear_ratios=(2.6, 1.9, 1.5, 1.25, 1.08),
                         engine_torque_table=tuple(1.1 * t for t in v.engine_torque_table))


@pytest.fixture(scope="module")
def logs(tmp_path_factory, drag_strip):
    folder = tmp_path_factory.mktemp("identify")
    out = {}
    for key, truth in (("touring", touring_truth()), ("formula", formula_truth())):
        session = synthesize(drag_strip, truth, laps=3, seed=3)
        out[key] = (write_synthetic_log(folder / f"{key}.csv", session), session, truth)
    return out


def _without(path: Path, session, *drop: str) -> Path:
    frame = session.channels.drop(columns=list(drop))
    target = path.with_name(path.stem + "_no_" + "_".join(drop) + ".csv")
    return write_aim_csv(target, frame, session.metadata)


def _cda(v):
    return v.drag_coefficient * v.frontal_area


def _recovery(result, truth) -> dict:
    v, lf = result.vehicle, result.longitudinal
    nodes = lf.nodes
    return {
        "gear_err_pct": 100 * (np.asarray(v.gear_ratios) / np.asarray(truth.gear_ratios) - 1),
        "torque_err_pct": 100 * (lf.torque / truth.engine_torque(nodes) - 1),
        "peak_torque": (float(lf.torque.max()), max(truth.engine_torque_table)),
        "cda": (_cda(v), _cda(truth)),
        "mu": (v.friction_coefficient, truth.friction_coefficient),
        "u0": (v.rolling_resistance_u0, truth.rolling_resistance_u0, result.values["rolling_resistance_u0"].source),
        "shift_rpm": (v.shift_speed / RPM, truth.shift_speed / RPM),
        "nodes_rpm": nodes / RPM,
    }


def _print_recovery(label, rec, result, truth):
    print(f"\n{label}: truth vs identified")
    print("  gear ratios truth     ", np.round(truth.gear_ratios, 4))
    print("  gear ratios identified", np.round(result.vehicle.gear_ratios, 4),
          "err %", np.round(rec["gear_err_pct"], 3))
    print(f"  torque nodes {rec['nodes_rpm'][0]:.0f}-{rec['nodes_rpm'][-1]:.0f} rpm, err % "
          f"{np.round(rec['torque_err_pct'], 2)}")
    print(f"  peak torque identified {rec['peak_torque'][0]:.1f} N m, truth {rec['peak_torque'][1]:.1f} N m "
          f"({100 * (rec['peak_torque'][0] / rec['peak_torque'][1] - 1):+.2f} %)")
    print(f"  CdA identified {rec['cda'][0]:.4f} m^2, truth {rec['cda'][1]:.4f} m^2 "
          f"({100 * (rec['cda'][0] / rec['cda'][1] - 1):+.2f} %)")
    print(f"  mu identified {rec['mu'][0]:.4f}, truth {rec['mu'][1]:.4f} "
          f"({100 * (rec['mu'][0] / rec['mu'][1] - 1):+.2f} %; the driver uses 99.5-100 % of it)")
    print(f"  u0 {rec['u0'][0]:.4f} ({rec['u0'][2]}), truth {rec['u0'][1]:.4f}; shift rpm "
          f"{rec['shift_rpm'][0]:.0f} vs {rec['shift_rpm'][1]:.0f}")
    print("  not identified:", json.dumps(result.not_identified))


def _check_recovery(rec):
    assert np.all(np.abs(rec["gear_err_pct"]) < 1.0), rec["gear_err_pct"]
    assert np.all(np.abs(rec["torque_err_pct"]) < 5.0), rec["torque_err_pct"]
    peak, peak_true = rec["peak_torque"]
    assert abs(peak / peak_true - 1) < 0.05
    cda, cda_true = rec["cda"]
    assert abs(cda / cda_true - 1) < 0.10
    mu, mu_true = rec["mu"]
    assert abs(mu / mu_true - 1) < 0.03
    u0, _, _ = rec["u0"]
    assert 0.003 <= u0 <= 0.04  # plausible is all that is asked
    assert abs(rec["shift_rpm"][0] / rec["shift_rpm"][1] - 1) < 0.03


# ----------------------------------------------------------------------------- synthetic recovery
@pytest.mark.slow
def test_touring_car_fwd_recovered_from_its_synthetic_log(logs):
    path, _, truth = logs["touring"]
    result = identify_log(path, truth.mass, base=touring_base(truth))
    rec = _recovery(result, truth)
    print("\n" + "=" * 70)
    _print_recovery("touring car (FWD, 6 gears), drag strip, 3 laps", rec, result, truth)
    _check_recovery(rec)
    assert result.values["gear_ratios"].source == "log"
    assert result.values["cda_m2"].source == "log" and result.values["friction_coefficient"].source == "log"
    assert result.values["driveline_efficiency"].source == "base"
    # the synthetic driver never lifts without braking: the coast-down says it cannot be done
    assert "coastdown" in result.not_identified and "not identifiable" in result.not_identified["coastdown"]
    # the synthetic brake system: pressure 80 bar at max_brake_force
    gain = result.values["brake_gain_m_s2_per_bar"].value
    assert gain == pytest.approx(truth.max_brake_force / 80.0 / truth.mass, rel=0.03)
    assert not result.grip.downforce_indicated


def test_formula_car_rwd_recovered_from_its_synthetic_log(logs):
    path, _, truth = logs["formula"]
    result = identify_log(path, truth.mass, drive="RWD", base=SUPERFJ)
    rec = _recovery(result, truth)
    _print_recovery("modified Super FJ (RWD, 5 gears), base = bundled superfj.toml", rec, result, truth)
    _check_recovery(rec)
    assert result.vehicle.drive == "RWD" and result.values["drive"].source == "given"
    assert result.values["mass_kg"].source == "given"


def test_no_rpm_channel_still_gives_grip_and_drag(logs):
    path, session, truth = logs["formula"]
    result = identify_log(_without(path, session, "engine_speed"), truth.mass, base=SUPERFJ)
    print("\nno rpm channel: not identified:", json.dumps(result.not_identified))
    for key in ("gear_ratios", "engine_torque_nm", "shift_rpm"):
        assert "rpm" in result.not_identified[key]
    assert result.values["gear_ratios"].source == "base"
    assert result.vehicle.gear_ratios == load_vehicle(SUPERFJ).gear_ratios
    assert abs(result.vehicle.friction_coefficient / truth.friction_coefficient - 1) < 0.03
    # drag still comes from the braking phases (brake pressure against deceleration)
    assert result.values["cda_m2"].source == "log"
    assert abs(_cda(result.vehicle) / _cda(truth) - 1) < 0.10


def test_no_throttle_channel_still_gives_gears_and_a_torque_envelope(logs, tmp_path, capsys):
    path, session, truth = logs["touring"]
    log = _without(path, session, "throttle")
    out = tmp_path / "car.toml"
    code, text, err = run_cli(["identify", "--log", log, "--mass-kg", truth.mass, "--base", EXAMPLE_VEHICLE,
                               "--out", out, "--json", tmp_path / "id.json"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "id.json").read_text())
    print("\nno throttle channel: not identified:", json.dumps(doc["not_identified"]))
    assert "throttle" in doc["not_identified"]["coastdown"]
    assert doc["torque"]["mode"] == "acceleration envelope"
    assert "not identified: coastdown" in text
    v = load_vehicle(out)
    assert np.all(np.abs(np.asarray(v.gear_ratios) / truth.gear_ratios - 1) < 0.01)
    t = np.asarray(doc["torque"]["torque_nm"])
    w = np.asarray(doc["torque"]["rpm"]) * RPM
    assert np.all(np.abs(t / truth.engine_torque(w) - 1) < 0.15)  # an envelope, looser than the throttle fit


@pytest.mark.slow
def test_downforce_shows_as_an_envelope_growing_with_v2():
    truth = formula_truth().with_params(**{"downforce.cl_a_m2": 1.5})
    session = synthesize(load_track(EXAMPLE_TRACK), truth, laps=3, seed=5)
    result = identify_vehicle(session.channels, truth.mass, base=load_vehicle(SUPERFJ))
    grip = result.grip
    print(f"\ndownforce ClA 1.5 m^2, mu 1.45 hidden in the log: envelope slope {grip.slope_per_v2:.3e} "
          f"+- {grip.slope_se:.1e} g s^2/m^2, mu0 {grip.intercept_g * 9.80665 / G:.3f}, ClA {grip.cl_a_m2:.2f} m^2")
    assert grip.downforce_indicated
    assert grip.cl_a_m2 == pytest.approx(1.5, rel=0.2)
    assert grip.intercept_g * 9.80665 / G == pytest.approx(1.45, rel=0.05)
    assert any("downforce" in n for n in result.notes)
    # written into the identified vehicle; mu is the grip used at the apexes with the downforce
    # taken off the load: the synthetic driver corners at the limit, so it is the hidden mu
    assert result.vehicle.effects["downforce"]["cl_a_m2"] == pytest.approx(grip.cl_a_m2)
    assert result.vehicle.friction_coefficient == pytest.approx(1.45, rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("mu_braking", [1.05, None], ids=["ellipse", "circle"])
def test_braking_grip_below_the_cornering_grip_is_written_as_the_friction_ellipse(mu_braking):
    """Issue 18: a car that corners at 1.45 g and brakes at 1.05 g is written with the ellipse's
    braking mu; a car on the circle keeps the circle (no false ellipse)."""
    truth = formula_truth()
    if mu_braking is not None:
        truth = truth.with_params(effects={"friction_ellipse": {"mu_braking": mu_braking, "mu_traction": 1.45,
                                                                "exponent": 2.0}})
    session = synthesize(load_track(EXAMPLE_TRACK), truth, laps=3, seed=8)
    result = identify_vehicle(session.channels, truth.mass, base=load_vehicle(SUPERFJ))
    grip = result.grip
    print(f"\nhidden braking mu {mu_braking} (cornering 1.45): braking grip used {grip.braking_mu:.3f} "
          f"+- {grip.braking_mu_se:.3f} over {len(grip.braking_zones)} zones, apex mu {grip.apex_mu:.3f}")
    assert len(grip.braking_zones) >= 6
    assert result.vehicle.friction_coefficient == pytest.approx(1.45, rel=0.05)
    if mu_braking is None:
        assert "friction_ellipse" not in result.vehicle.effects
        assert grip.braking_mu == pytest.approx(1.45, rel=0.08)
    else:
        ellipse = result.vehicle.effects["friction_ellipse"]
        assert ellipse["mu_braking"] == pytest.approx(mu_braking, rel=0.05)
        assert ellipse["mu_traction"] == pytest.approx(result.vehicle.friction_coefficient)
        assert result.values["friction_ellipse.mu_braking"].source == "log"


# ----------------------------------------------------------------------------- coast-down
def _coast_log(cda=0.8, u0=0.015, mass=1150.0, rho=1.2, u1=7e-6, noise=0.03, seed=1):
    """Clutch-in coasts integrated from textbook Eq. 4.12 over a hilly road, no rpm channel."""
    rng = np.random.default_rng(seed)
    k2 = (0.5 * rho * cda + u1 * mass * G) / mass
    dt, rows, t0, s = 0.05, [], 0.0, 0.0
    for v0 in (60.0, 45.0, 33.0, 24.0, 18.0):
        v, t = v0, 0.0
        while t < 10.0:
            grade = 0.03 * math.sin(2 * math.pi * s / 900.0)      # d(altitude)/ds
            decel = k2 * v * v + G * u0 + G * grade / math.sqrt(1 + grade * grade)
            rows.append((t0 + t, v, -decel, 600.0 + 0.03 * 900.0 / (2 * math.pi) * (1 - math.cos(2 * math.pi * s / 900.0))))
            # exact enough: RK2 on the speed, trapezoid on the distance
            vm = v - 0.5 * dt * decel
            gm = 0.03 * math.sin(2 * math.pi * (s + 0.5 * dt * v) / 900.0)
            dm = k2 * vm * vm + G * u0 + G * gm / math.sqrt(1 + gm * gm)
            s += dt * vm
            v -= dt * dm
            t += dt
        t0 += t + 3.0  # a gap: the car is driven back up to speed off the log
    time, speed, acc, alt = map(np.array, zip(*rows))
    n = time.size
    return pd.DataFrame({"time": time, "speed": speed + rng.normal(0, 0.3 / 3.6, n),
                         "lon_acc": acc + rng.normal(0, noise * 9.80665, n), "altitude": alt + rng.normal(0, 0.1, n),
                         "throttle": np.zeros(n), "brake": np.zeros(n),
                         "lat_acc": rng.normal(0, noise * 9.80665, n)})


def test_coastdown_regression_recovers_cda_and_u0_over_a_hilly_road():
    base = load_vehicle(EXAMPLE_VEHICLE)   # rho 1.2, u1 7e-6, A 2.0: the same as the data
    data = _coast_log()
    result = identify_vehicle(data, 1150.0, base=base.with_params(drag_coefficient=0.25, rolling_resistance_u0=0.03))
    c = result.coast
    print(f"\ncoast-down: {c.n_phases} phases, {c.duration_s:.0f} s; CdA {_cda(result.vehicle):.4f} (0.8), "
          f"u0 {result.vehicle.rolling_resistance_u0:.4f} (0.015) +- {c.u0_se:.4f}")
    assert c.identified and c.n_phases == 5
    assert _cda(result.vehicle) == pytest.approx(0.8, rel=0.05)
    assert result.values["cda_m2"].source == "log"
    assert "coast-down" in result.values["cda_m2"].note
    assert result.vehicle.rolling_resistance_u0 == pytest.approx(0.015, abs=0.003)
    doc = result.to_dict()
    assert doc["coastdown"]["cda_m2"] == pytest.approx(0.8, rel=0.05) and doc["coastdown"]["cda_se_m2"] > 0
    assert doc["values"]["rolling_resistance_u0"]["source"] == "log"
    # without the grade correction the answer would be off: the hills are 3 %
    flat = identify_vehicle(data.drop(columns=["altitude"]), 1150.0, base=base)
    assert abs(flat.coast.u0 - 0.015) > abs(c.u0 - 0.015)


def test_coastdown_in_gear_is_flagged_as_an_upper_bound():
    from lapsim.identify import GearFit, fit_coastdown, prepare_samples

    s = prepare_samples(_coast_log())
    in_gear = GearFit(True, gear=np.zeros(s.n, int), log_ratio=np.full(s.n, math.log(30.0)))
    c = fit_coastdown(s, in_gear, gravity=G)
    assert c.identified and c.in_gear_fraction == 1.0
    assert any("engine braking" in n and "upper bounds" in n for n in c.notes)


def test_coastdown_not_identifiable_from_one_short_lift():
    data = _coast_log()
    short = data[data["time"] < 1.5]
    longer = pd.concat([short, pd.DataFrame({"time": short["time"] + 2.0, "speed": 40.0, "lon_acc": 1.0,
                                             "throttle": 1.0, "brake": 0.0, "altitude": 600.0, "lat_acc": 0.0})])
    result = identify_vehicle(longer.sort_values("time"), 1150.0)
    assert not result.coast.identified
    assert "not identifiable" in result.not_identified["coastdown"]
    assert result.values["cda_m2"].source == "default"   # no --base: the bundled defaults


# ----------------------------------------------------------------------------- helpers
def test_gear_matching_keeps_order_and_fills_unused_gears():
    base = np.array([2.5, 1.85, 1.48, 1.24, 1.07]) * 3.2
    observed = np.array([1.856, 1.426, 1.144, 0.985]) * 3.2   # Fuji: 2nd to 5th
    assert _match_gears(observed, base) == [1, 2, 3, 4]
    ratios, sources = _fill_gears({1: 1.856, 2: 1.426, 3: 1.144, 4: 0.985}, (2.5, 1.85, 1.48, 1.24, 1.07), 5)
    assert ratios[0] == 2.5 and sources[0] == "base"
    # a base first gear below the identified second is replaced by the log's step
    ratios, sources = _fill_gears({1: 2.6, 2: 2.0}, (2.5, 1.85, 1.48), 3)
    assert ratios[0] > 2.6 and ratios == sorted(ratios, reverse=True) and "adjusted" in sources[0]


def test_torque_table_fits_the_file_limit():
    class Fit:
        nodes = np.linspace(4000, 6000, 12) * RPM
        torque = np.linspace(200, 220, 12)

    base = load_vehicle(EXAMPLE_VEHICLE)
    speeds, torques, sources = _torque_table(Fit, base)
    assert len(speeds) <= MAX_TABLE_POINTS and np.all(np.diff(speeds) > 0)
    assert speeds[0] == base.engine_speed_table[0] and speeds[-1] == base.engine_speed_table[-1]
    assert sources.count("log") == 12
    # scaled to meet the identified curve at the ends
    k = speeds.index(Fit.nodes[0])
    assert torques[k] == 200


# ----------------------------------------------------------------------------- CLI
@pytest.mark.slow
def test_cli_writes_vehicle_report_and_json(logs, tmp_path, capsys):
    path, _, truth = logs["formula"]
    out, report, js = tmp_path / "car.toml", tmp_path / "id.html", tmp_path / "id.json"
    code, text, err = run_cli(["identify", "--log", path, "--mass-kg", truth.mass, "--drive", "RWD",
                               "--base", SUPERFJ, "--lap", "fastest", "--out", out, "--report", report,
                               "--json", js], capsys)
    assert code == 0, err
    v = load_vehicle(out)
    assert v.drive == "RWD" and 1 <= len(v.gear_ratios) <= 6 and len(v.engine_torque_table) <= 16
    doc = json.loads(js.read_text())
    for key in ("gear_ratios", "cda_m2", "friction_coefficient", "engine_torque_nm", "driveline_efficiency"):
        assert {"value", "source", "uncertainty", "unit", "note"} <= set(doc["values"][key])
    assert doc["values"]["driveline_efficiency"]["source"] == "base"
    assert "assumed" in doc["values"]["driveline_efficiency"]["note"]
    assert doc["data"].startswith("lap ")
    html = report.read_text()
    assert html.count("data:image/png;base64,") == 5
    for heading in ("Gears and shift points", "Full-load torque", "coast-down", "Grip envelope", "Not identified"):
        assert heading in html
    assert "friction_coefficient" in text and "(log)" in text


@pytest.mark.parametrize("case", ["missing", "not a log", "negative mass", "zero mass", "huge mass", "nan mass",
                                  "bad lap", "bad base"])
def test_cli_bad_input_is_one_line_and_exit_2(case, tmp_path, capsys, logs):
    path = logs["touring"][0]
    text = tmp_path / "notes.txt"
    text.write_text("this is not a logger export\njust words\n")
    args = {"missing": ["--log", tmp_path / "nope.csv", "--mass-kg", 500],
            "not a log": ["--log", text, "--mass-kg", 500],
            "negative mass": ["--log", path, "--mass-kg", -5],
            "zero mass": ["--log", path, "--mass-kg", 0],
            "huge mass": ["--log", path, "--mass-kg", 1e9],
            "nan mass": ["--log", path, "--mass-kg", "nan"],
            "bad lap": ["--log", path, "--mass-kg", 500, "--lap", "first"],
            "bad base": ["--log", path, "--mass-kg", 500, "--base", tmp_path / "nope.toml"]}[case]
    out = tmp_path / "car.toml"
    code, _, err = run_cli(["identify", *args, "--out", out, "--report", tmp_path / "r.html"], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("lapsim identify: error:")
    assert not out.exists() and not (tmp_path / "r.html").exists()


# ----------------------------------------------------------------------------- the real Fuji lap
@pytest.mark.slow
@pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")
def test_real_fuji_lap_identified_file_beats_the_hand_made_one(tmp_path, capsys, numbers_shown):
    out, report, js = tmp_path / "superfj_identified.toml", tmp_path / "id.html", tmp_path / "id.json"
    code, text, err = run_cli(["identify", "--log", FUJI, "--mass-kg", 490, "--drive", "RWD", "--base", SUPERFJ,
                               "--out", out, "--report", report, "--json", js], capsys)
    assert code == 0, err
    identified = load_vehicle(out)
    doc = json.loads(js.read_text())
    assert "m3rlin45/libxrk" in report.read_text()
    metrics = {}
    other_lap = FUJI_DIR / "fuji_sfj_lap_2m00_433.csv"
    for label, vehicle, log in (("identified", out, FUJI), ("hand-made", SUPERFJ, FUJI),
                                ("identified, other lap", out, other_lap)):
        mjson = tmp_path / f"{label}.json"
        code, _, err = run_cli(["compare", "--log", log, "--vehicle", vehicle, "--track-from-log",
                                "--report", tmp_path / f"{label}.html", "--json", mjson], capsys)
        assert code == 0, err
        metrics[label] = json.loads(mjson.read_text())
    with numbers_shown:
        print("\n" + "=" * 70)
        print("Fuji Super FJ lap 1:57.476, lapsim identify --mass-kg 490 --drive RWD --base superfj.toml")
        print(text)
        print("identified vehicle file:\n" + out.read_text())
        for label, m in metrics.items():
            print(f"compare --track-from-log, {label:10s}: lap time {m['lap_time_simulated_s']:.3f} s "
                  f"(measured {m['lap_time_measured_s']:.3f}), error {m['lap_time_error_pct']:+.3f} %, "
                  f"speed RMSE {m['speed_rmse_kmh']:.3f} km/h, top speed {m['top_speed_simulated_kmh']:.1f} "
                  f"(measured {m['top_speed_measured_kmh']:.1f}) km/h, sectors "
                  + ", ".join(f"{d:+.2f}" for d in m["sector_deltas_s"]) + " s")
    ident, hand = metrics["identified"], metrics["hand-made"]
    assert abs(ident["lap_time_error_pct"]) < abs(hand["lap_time_error_pct"])
    # mu is the grip used at the apexes, below the envelope (the most the car gave); on the next lap
    # (2:00.433) the file predicts the lap time better than the same file with the envelope's mu
    # (issue 18 asks for 2 %: see the README for what this lap gives)
    envelope_mu = doc["values"]["friction_envelope"]["value"]
    assert identified.friction_coefficient < envelope_mu
    with_envelope = tmp_path / "envelope_mu.toml"
    save_vehicle(identified.with_params(friction_coefficient=envelope_mu), with_envelope)
    code, _, err = run_cli(["compare", "--log", other_lap, "--vehicle", with_envelope, "--track-from-log",
                            "--report", tmp_path / "env.html", "--json", tmp_path / "env.json"], capsys)
    assert code == 0, err
    envelope_error = json.loads((tmp_path / "env.json").read_text())["lap_time_error_pct"]
    with numbers_shown:
        print(f"other lap 2:00.433: identified {metrics['identified, other lap']['lap_time_error_pct']:+.3f} %, "
              f"with the envelope's mu {envelope_mu:.3f}: {envelope_error:+.3f} %")
    assert abs(metrics["identified, other lap"]["lap_time_error_pct"]) < abs(envelope_error)
    # the car brakes at 1.0 g and corners at 1.3-1.5 g: the file carries the friction ellipse, and
    # it predicts the next lap within 2 % (issue 18), better than the same file on the circle
    ellipse = identified.effects["friction_ellipse"]
    assert ellipse["mu_braking"] < identified.friction_coefficient - 0.15
    assert abs(metrics["identified, other lap"]["lap_time_error_pct"]) < 2.0
    circle = tmp_path / "circle.toml"
    save_vehicle(identified.with_params(effects={k: v for k, v in identified.effects.items()
                                                 if k != "friction_ellipse"}), circle)
    code, _, err = run_cli(["compare", "--log", other_lap, "--vehicle", circle, "--track-from-log",
                            "--report", tmp_path / "circle.html", "--json", tmp_path / "circle.json"], capsys)
    assert code == 0, err
    circle_rmse = json.loads((tmp_path / "circle.json").read_text())["speed_rmse_kmh"]
    with numbers_shown:
        print(f"other lap 2:00.433: speed RMSE {metrics['identified, other lap']['speed_rmse_kmh']:.3f} km/h "
              f"with the ellipse (mu_braking {ellipse['mu_braking']:.3f}), {circle_rmse:.3f} on the circle")
    assert metrics["identified, other lap"]["speed_rmse_kmh"] < circle_rmse
    assert ident["speed_rmse_kmh"] < hand["speed_rmse_kmh"]
    # what the log can and cannot give on this lap
    assert doc["values"]["overall_ratios"]["source"] == "log" and len(doc["gears"]["clusters"]) == 4
    assert [c["gear"] for c in doc["gears"]["clusters"]] == [2, 3, 4, 5]
    assert identified.gear_ratios[0] == load_vehicle(SUPERFJ).gear_ratios[0]  # first gear is never used
    assert "coastdown" in doc["not_identified"]
    assert doc["values"]["friction_coefficient"]["source"] == "log"
    assert 1.0 < identified.friction_coefficient < 2.0
