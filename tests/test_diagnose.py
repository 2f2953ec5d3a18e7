"""The hidden-effect suite: synth hides an effect in measured-like laps, diagnose must find it.

Every effect of the contract, and a control without one. Each case draws its magnitude and
its synth seed from a seeded generator, from a range where the effect is material for the
car, so the test author does not pick the easy value. The circuit is one the bundled cars
were not tuned on. The fits run on the quasi-steady solver; the before -> after gain is the
FMU driver lap against the held-out laps.
"""

import dataclasses
import html
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from lapsim.cli import main
from lapsim.calibrate import diagnose, track_with_log_elevation
from lapsim.logs import read_log, split_laps, track_from_log
from lapsim.analysis import SensorModel, synthesize, write_synthetic_log
from lapsim.model import Track, track_from_segments
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle, save_vehicle

RNG_SEED = 20261213


def diagnosis_circuit():
    """A closed loop of four 90-degree corners of very different radii: 3.2 km."""
    width, height, radii = 1300.0, 520.0, [28.0, 130.0, 55.0, 220.0]
    straights = [width - radii[3] - radii[0], height - radii[0] - radii[1],
                 width - radii[1] - radii[2], height - radii[2] - radii[3]]
    types, lengths, radius = [], [], []
    for straight, r in zip(straights, radii):
        types += ["straight", "left"]
        lengths += [straight, math.pi * r / 2]
        radius += [None, r]
    return track_from_segments(types, lengths, radius, name="diagnosis test circuit")


def diagnosis_circuit_driven(ds=1.0):
    """The diagnosis circuit as a car can drive it: the same four 90-degree corners (radii 28,
    130, 55 and 220 m), entered and left on clothoids (0.4 R long), and x, y integrated from
    that curvature, so that the GPS of a synthetic log traces the path the car drove.

    (:func:`diagnosis_circuit` is the paper's rolling-mean track: its x, y are the sharp arcs,
    which no car follows; a circuit built from its GPS is not the one it was driven on.)
    """
    radii, clothoid = [28.0, 130.0, 55.0, 220.0], 0.4
    width, height = 1300.0, 520.0

    def corner(radius):
        c = clothoid * radius
        return [(c, 0.0, 1.0 / radius), (math.pi / 2 * radius - c, 1.0 / radius, 1.0 / radius),
                (c, 1.0 / radius, 0.0)]

    def pieces(l3, l4):
        out = []
        for straight, r in zip([width - 500.0, height - 200.0, l3, l4], radii):
            out += [(straight, 0.0, 0.0)] + corner(r)
        return out

    def geometry(parts, step):
        lengths = np.array([p[0] for p in parts])
        starts = np.concatenate([[0.0], np.cumsum(lengths)])
        n = int(round(starts[-1] / step))
        s = np.linspace(0.0, starts[-1], n + 1)
        k = np.zeros_like(s)
        for (length, k0, k1), a in zip(parts, starts[:-1]):
            inside = (s >= a) & (s < a + length)
            k[inside] = k0 + (k1 - k0) * (s[inside] - a) / length
        heading = cumulative_simpson(k, x=s, initial=0.0)
        return s, k, cumulative_simpson(np.cos(heading), x=s, initial=0.0), \
            cumulative_simpson(np.sin(heading), x=s, initial=0.0)

    # the last two straights close the loop: the end point is linear in them (along -x and -y)
    _, _, x0, y0 = geometry(pieces(0.0, 0.0), 0.01)
    l3, l4 = x0[-1], y0[-1]
    assert l3 > 100 and l4 > 100
    s, k, x, y = geometry(pieces(l3, l4), 0.01)
    assert math.hypot(x[-1], y[-1]) < 1e-3
    n = int(round(s[-1] / ds))
    grid = np.arange(n) * (s[-1] / n)
    return Track("diagnosis test circuit, driven", grid, np.interp(grid, s, k), x=np.interp(grid, s, x),
                 y=np.interp(grid, s, y), closed=True)


def hilly(track, amplitude_m):
    """The same circuit over hills: two climbs and descents per lap."""
    elevation = amplitude_m * np.sin(2 * np.pi * 2 * track.s / track.length)
    return dataclasses.replace(track, elevation=elevation)


def powerful(car):
    """A turbocharged variant of the touring car: enough torque to be traction-limited."""
    return car.with_params(engine_torque_table=tuple(1.9 * t for t in car.engine_torque_table))


# effect -> (draw the hidden parameters from rng, key checked against the fit, vehicle, track)
CASES = {
    "none": (lambda rng: {}, None),
    "downforce": (lambda rng: {"cl_a_m2": rng.uniform(0.8, 2.0)}, "cl_a_m2"),
    "cornering_drag": (lambda rng: {"cornering_stiffness_n_per_rad": rng.uniform(6e4, 1.5e5)},
                       "cornering_stiffness_n_per_rad"),
    "grade": (lambda rng: {"elevation_scale": 1.0, "_amplitude_m": rng.uniform(8.0, 18.0)}, "elevation_scale"),
    "traction_limit": (lambda rng: {"cg_height_m": rng.uniform(0.45, 0.8)}, "cg_height_m"),
    "rotating_inertia": (lambda rng: {"engine_inertia_kg_m2": rng.uniform(0.15, 0.4), "wheel_inertia_kg_m2": 0.0},
                         "engine_inertia_kg_m2"),
    "wind": (lambda rng: {"speed_m_s": rng.uniform(5.0, 10.0), "direction_deg": rng.uniform(-180.0, 180.0)},
             "speed_m_s"),
    "shift_time": (lambda rng: {"shift_time_s": rng.uniform(0.2, 0.45)}, "shift_time_s"),
    "power_loss": (lambda rng: {"torque_scale": rng.uniform(0.82, 0.92)}, "torque_scale"),
    # less braking than cornering grip (the touring car's mu is 1.2): +0.5 to +1.0 % lap time
    "friction_ellipse": (lambda rng: {"mu_braking": rng.uniform(0.8, 0.95), "mu_traction": 1.2, "exponent": 2.0},
                         "mu_braking"),
}


def draw(effect):
    rng = np.random.default_rng([RNG_SEED, list(CASES).index(effect)])
    hidden = CASES[effect][0](rng)
    seed = int(rng.integers(0, 2**31))
    return hidden, seed


@pytest.fixture(scope="module")
def base_car():
    return load_vehicle(EXAMPLE_VEHICLE)


def hide_and_diagnose(effect, base_car, tmp_path, sensors=None):
    """Hide ``effect`` in three synthetic laps and diagnose them with the plain car.

    With ``sensors`` (a logger's noise model) the car drives :func:`diagnosis_circuit_driven`
    and the diagnosis builds the circuit from the log, as ``--track-from-log`` does; without, the
    diagnosis knows the circuit's layout but not its elevation, which comes from the log.
    """
    hidden, seed = draw(effect)
    circuit = diagnosis_circuit_driven() if sensors else diagnosis_circuit()
    car = powerful(base_car) if effect == "traction_limit" else base_car
    driven_on = circuit
    if effect == "grade":
        driven_on = hilly(circuit, hidden.pop("_amplitude_m"))
    truth = car.with_params(effects={effect: hidden}) if hidden else car
    session = synthesize(driven_on, truth, laps=3, seed=seed, **({"sensors": sensors} if sensors else {}))
    log_path = write_synthetic_log(tmp_path / f"{effect}.csv", session)
    laps = split_laps(read_log(log_path))
    assert len(laps) == 3
    fastest = min(laps, key=lambda lap: lap.lap_time)
    track = track_from_log(fastest, ds=1.0) if sensors else track_with_log_elevation(circuit, fastest)
    result = diagnose(track, car, laps, variant_fmu=tmp_path / "variant.fmu", circuit_from_log=bool(sensors))
    summary = result.to_json()
    print(f"\n{effect}: hidden {hidden} seed {seed} -> cause {summary['cause']} value {summary['value']} "
          f"+- {summary['uncertainty']}, FMU RMSE {summary['rmse_before_kmh']:.3f} -> {summary['rmse_after_kmh']:.3f} "
          f"km/h, lap time error {summary['lap_time_error_before_pct']:+.3f} -> "
          f"{summary['lap_time_error_after_pct']:+.3f} %, noise floor {summary['noise_floor_kmh']:.3f}, "
          f"circuit noise {summary['circuit_noise_kmh']:.3f}")
    return hidden, result, summary


def check_named(effect, hidden, result, summary):
    if effect == "none":
        assert summary["cause"] == "none"
        return
    assert summary["cause"] == effect  # one effect named: a string, and no second effect taken
    assert [step["taken"] for step in summary["steps"]][:1] == [True]
    key = CASES[effect][1]
    assert summary["parameter"] == f"{effect}.{key}"
    assert summary["value"] == pytest.approx(hidden[key], rel=0.25)
    gain = 1.0 - summary["rmse_after_kmh"] / summary["rmse_before_kmh"]
    assert gain >= 0.5
    assert result.variant_fmu is not None and result.variant_fmu.is_file()


@pytest.mark.slow
@pytest.mark.parametrize("effect", list(CASES))
def test_hidden_effect_is_found(effect, base_car, tmp_path):
    check_named(effect, *hide_and_diagnose(effect, base_car, tmp_path))


# Not met yet: the circuit from the noisy log (lap time within 0.13 % of the true one) leaves a
# held-out residual after cornering_drag (found within 0.2 %) that downforce 0.27 m^2 cuts by
# 10.6 % against the 10 % threshold. The lap-to-lap noise floor cannot see a circuit error
# common to every lap; the diagnosis does not yet know how uncertain a logged circuit is.
@pytest.mark.slow
@pytest.mark.parametrize("effect", list(CASES))
def test_hidden_effect_is_found_through_1_m_of_gps_noise(effect, base_car, tmp_path):
    """Issue 17: the same causes when the logger's GPS has 1.0 m of white noise per axis (20 Hz)
    and the circuit, elevation included, comes from that log.  (Without the circuit's own noise
    in the floor, downforce was taken after cornering drag: it fitted the curvature ripple that
    the log's circuit has on its fast arcs, step gain 0.118 against 0.10.)"""
    check_named(effect, *hide_and_diagnose(effect, base_car, tmp_path, SensorModel(gps_white_m=1.0)))


@pytest.mark.slow
def test_a_control_log_from_a_wandering_gps_is_none_on_its_own_circuit(base_car, tmp_path):
    # the default logger (Gauss-Markov GPS error 0.4 m, accelerometer and speed noise), nothing
    # hidden, the circuit from the log: its noise is no effect (without the circuit's noise in
    # the floor this answered "unexplained", friction_ellipse gaining 0.27 on the ripple)
    session = synthesize(diagnosis_circuit_driven(), base_car, laps=3, seed=2, sensors=SensorModel())
    laps = split_laps(read_log(write_synthetic_log(tmp_path / "log.csv", session)))
    track = track_from_log(min(laps, key=lambda lap: lap.lap_time), ds=1.0)
    summary = diagnose(track, base_car, laps, fmu_check=False, circuit_from_log=True).to_json()
    assert summary["cause"] == "none", summary["steps"]
    assert summary["circuit_noise_kmh"] > 0


@pytest.mark.slow
def test_one_lap_whose_circuit_alone_goes_wrong_does_not_hide_an_effect(base_car, tmp_path):
    # 10 Hz GPS with 1 m of noise: one lap alone gives a circuit far off (the mean over the
    # laps made the circuit noise 36.7 km/h and the hidden downforce "none"); the median does not
    check_named("downforce", *hide_and_diagnose("downforce", base_car, tmp_path,
                                                SensorModel(gps_white_m=1.0, gps_rate_hz=10)))


@pytest.mark.slow
@pytest.mark.parametrize("gps_white_m", [1.0, 0.3])
def test_circuit_noise_is_what_the_circuit_from_the_log_costs_against_the_true_one(base_car, tmp_path, gps_white_m):
    # the reference is independent of the estimate: the car's QSS lap on the circuit built from
    # all three laps against its lap on the circuit the log was driven on
    from lapsim.calibrate import circuit_noise_kmh
    from lapsim.solvers.qss import solve_qss

    circuit = diagnosis_circuit_driven()
    session = synthesize(circuit, base_car, laps=3, seed=11, sensors=SensorModel(gps_white_m=gps_white_m))
    laps = split_laps(read_log(write_synthetic_log(tmp_path / "log.csv", session)))
    from_log = track_from_log(laps[0], ds=1.0)

    def speed(track):
        table = solve_qss(track, base_car).table
        grid = np.linspace(0.0, 1.0, 3000, endpoint=False)
        return np.interp(grid, table["s"].to_numpy() / track.length, table["v"].to_numpy(), period=1.0)

    actual = 3.6 * float(np.sqrt(np.mean((speed(from_log) - speed(circuit)) ** 2)))
    estimate = circuit_noise_kmh(from_log, base_car, laps)
    print(f"\nGPS {gps_white_m} m: circuit noise estimate {estimate:.3f} km/h, actual {actual:.3f}")
    assert 0.5 <= estimate / actual <= 2.0
    assert circuit_noise_kmh(from_log, base_car, laps[:1]) == 0.0


# Pairs hidden together: both must be named (in either order), each value within 25 % and the
# FMU RMSE gain on the held-out laps >= 50 %. The magnitudes come from the single cases' ranges,
# drawn from their own seeded generator.
PAIRS = [("downforce", "power_loss"), ("cornering_drag", "grade")]


def draw_pair(pair):
    rng = np.random.default_rng([RNG_SEED, 100 + PAIRS.index(pair)])
    hidden = {effect: CASES[effect][0](rng) for effect in pair}
    return hidden, int(rng.integers(0, 2**31))


@pytest.mark.slow
@pytest.mark.parametrize("pair", PAIRS, ids=["+".join(p) for p in PAIRS])
def test_hidden_pair_is_found(pair, base_car, tmp_path):
    hidden, seed = draw_pair(pair)
    circuit = diagnosis_circuit()
    driven_on = circuit
    if "grade" in hidden:
        driven_on = hilly(circuit, hidden["grade"].pop("_amplitude_m"))
    truth = base_car.with_params(effects=hidden)
    session = synthesize(driven_on, truth, laps=3, seed=seed)
    laps = split_laps(read_log(write_synthetic_log(tmp_path / "pair.csv", session)))
    track = track_with_log_elevation(circuit, min(laps, key=lambda lap: lap.lap_time))
    result = diagnose(track, base_car, laps, variant_fmu=tmp_path / "variant.fmu")
    summary = result.to_json()
    print(f"\n{pair}: hidden {hidden} seed {seed} -> cause {summary['cause']} values {summary['value']}, steps "
          + "; ".join(f"{s['effect']} {s['gain']:.3f}/{s['threshold']:.3f} {s['taken']}" for s in summary["steps"])
          + f", FMU RMSE {summary['rmse_before_kmh']:.3f} -> {summary['rmse_after_kmh']:.3f} km/h, noise floor "
          f"{summary['noise_floor_kmh']:.3f}")

    assert isinstance(summary["cause"], list) and sorted(summary["cause"]) == sorted(pair)
    assert [s["effect"] for s in summary["steps"] if s["taken"]] == summary["cause"]
    for effect, key, value in zip(summary["cause"], summary["parameter"], summary["value"]):
        assert key == f"{effect}.{CASES[effect][1]}"
        assert value == pytest.approx(hidden[effect][CASES[effect][1]], rel=0.25)
    fitted = result.extended_vehicle.effects
    assert set(pair) <= set(fitted)
    gain = 1.0 - summary["rmse_after_kmh"] / summary["rmse_before_kmh"]
    assert gain >= 0.5
    assert result.variant_fmu is not None and result.variant_fmu.is_file()


def test_threshold_grows_with_the_parameters():
    from lapsim.calibrate._diagnose import GAIN_PER_PARAMETER, gain_threshold

    values = [gain_threshold(k) for k in range(1, 5)]
    assert values[0] == pytest.approx(GAIN_PER_PARAMETER)
    assert all(b > a for a, b in zip(values, values[1:]))
    assert gain_threshold(2) == pytest.approx(1 - (1 - GAIN_PER_PARAMETER) ** 2)


def test_candidates_follow_the_effect_table(monkeypatch, base_car):
    """A new effect in the table is a candidate (friction-like and exponent parameters by name);
    one with a parameter the diagnosis has no range for is listed as not fitted, with the reason."""
    from lapsim.calibrate import _diagnose

    table = dict(_diagnose.EFFECT_PARAMETERS)
    table["friction_ellipse"] = ("mu_lateral", "mu_braking", "mu_traction", "exponent")
    table["mystery"] = ("flux_capacitance",)
    monkeypatch.setattr(_diagnose, "EFFECT_PARAMETERS", table)
    pool, skipped = _diagnose.candidates(base_car)
    by_name = {c.effect: c for c in pool}
    assert set(by_name) == set(table) - {"mystery"}
    ellipse = by_name["friction_ellipse"]
    assert [p.key.split(".")[1] for p in ellipse.parameters] == ["mu_lateral", "mu_braking", "mu_traction", "exponent"]
    assert ellipse.parameters[0].start == pytest.approx(base_car.friction_coefficient)
    assert ellipse.parameters[3].low >= 1.0
    assert "flux_capacitance" in skipped["mystery"]
    # the wheels' inertia is held, not fitted; wind fits both of its parameters
    assert [p.key for p in by_name["rotating_inertia"].parameters] == ["rotating_inertia.engine_inertia_kg_m2"]
    assert len(by_name["wind"].parameters) == 2 and by_name["wind"].reported == "speed_m_s"


@pytest.mark.slow
def test_diagnose_cli_end_to_end(tmp_path, capsys):
    from lapsim.model import EXAMPLE_TRACK

    log = tmp_path / "winged.csv"
    assert main(["synth", "--track", str(EXAMPLE_TRACK), "--vehicle", str(EXAMPLE_VEHICLE), "--laps", "2",
                 "--seed", "4", "--effect", "downforce.cl_a_m2=1.4", "--out", str(log)]) == 0
    diag = tmp_path / "diag.json"
    report = tmp_path / "diag.html"
    assert main(["diagnose", "--log", str(log), "--vehicle", str(EXAMPLE_VEHICLE), "--track", str(EXAMPLE_TRACK),
                 "--json", str(diag), "--report", str(report), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "step 1: downforce" in out
    summary = json.loads(diag.read_text())
    for key in ("cause", "parameter", "value", "uncertainty", "rmse_before_kmh", "rmse_after_kmh",
                "lap_time_error_before_pct", "lap_time_error_after_pct", "candidates"):
        assert key in summary
    assert summary["cause"] == "downforce"
    assert [c["holdout_rmse_kmh"] for c in summary["candidates"]] == sorted(c["holdout_rmse_kmh"] for c in summary["candidates"])
    fitted = load_vehicle(summary["vehicle_file"])
    assert fitted.effects["downforce"]["cl_a_m2"] == pytest.approx(summary["value"])
    page = report.read_text()
    assert page.count("data:image/png;base64") >= 4
    assert "Residual by phase" in page and "G-G envelope by speed band" in page
    assert summary["steps"][0]["effect"] == "downforce" and summary["steps"][0]["taken"]
    phases = {row["phase"]: row for row in summary["phases"]}
    assert set(phases) <= {"braking", "apex", "traction", "straight"} and "rmse_kmh_after" in phases["apex"]
    before = sum(r["share_of_time"] * r["rmse_kmh_before"] ** 2 for r in summary["phases"])
    after = sum(r["share_of_time"] * r["rmse_kmh_after"] ** 2 for r in summary["phases"])
    assert after < before
    sources = {row["source"] for row in summary["envelope"]}
    assert sources == {"log", "base", "extended"}
    assert tmp_path.joinpath("diag.fmu").is_file()
    # every warning said on stderr (the log's repairs, the circuit) is in the report's notes too
    said = [line.split(": ", 2)[2] for line in err.splitlines() if ": warning " in line]
    assert said, err
    notes = page[page.index("Data notes"):]
    assert all(html.escape(text) in notes for text in said)


def test_diagnose_cli_bad_input(tmp_path, capsys):
    garbage = tmp_path / "garbage.csv"
    garbage.write_text("this is not a log\n1,2,3\n")
    assert main(["diagnose", "--log", str(garbage), "--vehicle", str(EXAMPLE_VEHICLE), "--json",
                 str(tmp_path / "d.json")]) == 2
    assert main(["diagnose", "--log", str(tmp_path / "missing.csv"), "--vehicle", str(EXAMPLE_VEHICLE),
                 "--json", str(tmp_path / "d.json")]) == 2
    assert not (tmp_path / "d.json").exists()
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("lapsim diagnose: error:") for line in lines)


FUJI_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "aim_sfj_fuji"
SUPERFJ = Path(__file__).resolve().parents[1] / "python" / "lapsim" / "data" / "superfj.toml"


@pytest.mark.slow
@pytest.mark.skipif(not FUJI_DIR.is_dir(), reason=f"the real Fuji laps are not here ({FUJI_DIR})")
def test_real_fuji_lap_names_the_friction_ellipse_and_predicts_the_next_lap(tmp_path, capsys, numbers_shown):
    """Issue 18 on the real data: the car corners at 1.5 g and brakes at 1.1 g, which one friction
    circle cannot fit. Diagnosis of the 1:57.476 lap against the public-spec file must name the
    ellipse, and the vehicle it writes must fit its own lap to 4.5 km/h and predict the next lap
    (2:00.433, not seen by the fit) better than the calibrated circle does."""
    own, other = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv", FUJI_DIR / "fuji_sfj_lap_2m00_433.csv"
    diag = tmp_path / "fuji_diag.json"
    assert main(["diagnose", "--log", str(own), "--vehicle", str(SUPERFJ), "--track-from-log",
                 "--no-fmu-check", "--json", str(diag), "--quiet"]) == 0
    summary = json.loads(diag.read_text())
    causes = summary["cause"] if isinstance(summary["cause"], list) else [summary["cause"]]
    assert "friction_ellipse" in causes, summary["steps"]
    written = load_vehicle(summary["vehicle_file"])
    ellipse = written.effects["friction_ellipse"]
    # what the log's envelope says: braking grip well below the lateral one
    assert ellipse["mu_braking"] < written.friction_coefficient

    def rmse(log, vehicle):
        out = tmp_path / f"{log.stem}.{Path(vehicle).stem}.json"
        assert main(["compare", "--log", str(log), "--vehicle", str(vehicle), "--track-from-log",
                     "--report", str(out.with_suffix(".html")), "--json", str(out)]) == 0
        return json.loads(out.read_text())["speed_rmse_kmh"]

    own_after = rmse(own, summary["vehicle_file"])
    base_vehicle = tmp_path / "circle.toml"   # the calibrated base model: the ellipse taken out
    save_vehicle(load_vehicle(SUPERFJ).with_params(**summary["base_calibration"]["values"]), base_vehicle)
    other_before, other_after = rmse(other, base_vehicle), rmse(other, summary["vehicle_file"])
    capsys.readouterr()
    with numbers_shown:
        print(f"\nFuji: cause {causes}, ellipse {ellipse}; own lap RMSE {own_after:.2f} km/h; "
              f"next lap {other_before:.2f} (circle) -> {other_after:.2f} km/h")
    assert own_after <= 4.5
    assert other_after < 0.9 * other_before
