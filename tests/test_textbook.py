"""The textbook models (LapSim.Longitudinal/Lateral/Vertical/Engine) against the book's worked examples.

Printed figures are compared with the book's numbers; where the book gives only plots
(Ex. 4.6, 4.8, 4.9) or no numbers (Ex. 4.1), the reference is computed here, with numpy and
scipy, from the book's own equations and MATLAB listings, not from lapsim's code.
"""

import json
import math
import re
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.validation import validate_fmu
from scipy import signal
from scipy.optimize import brentq, minimize_scalar

from lapsim.build import VARIANTS, build_fmu, default_fmu_path, fmu_source_hash
from lapsim.cli import main
from lapsim.errors import LapsimError
from lapsim.build import LIBRARY_NAME, MODELICA_DIR, source_hash
from lapsim.textbook import (
    ExampleFmu,
    axle_cornering_stiffness,
    example_4_1,
    run_examples,
)

LIBRARY = MODELICA_DIR / LIBRARY_NAME
TEXTBOOK_PACKAGES = ["Longitudinal", "Lateral", "Vertical", "Engine", "Sources"]
TEXTBOOK_MODELS = [m for m in VARIANTS if m.split(".")[1] in TEXTBOOK_PACKAGES]


@pytest.fixture(scope="module")
def results():
    return {r.key: r for r in run_examples()}


# ============================================================================ the library
def test_every_textbook_example_is_in_the_build_list_and_committed_current():
    assert len(TEXTBOOK_MODELS) == 6
    for model in TEXTBOOK_MODELS:
        fmu = default_fmu_path(model)
        assert fmu.is_file(), f"{fmu} is missing: run lapsim build-fmu --all"
        assert fmu_source_hash(fmu) == source_hash(LIBRARY), f"stale {fmu}: run lapsim build-fmu --all"
        assert validate_fmu(str(fmu)) == []
        md = fmpy.read_model_description(str(fmu))
        assert md.defaultExperiment is not None and float(md.defaultExperiment.stopTime) > 0
        assert all(v.unit for v in md.modelVariables if v.causality in ("parameter", "output")), model


def _class_files(package: str) -> list[Path]:
    return [p for p in (LIBRARY / package).rglob("*.mo")]


@pytest.mark.parametrize("package", TEXTBOOK_PACKAGES)
def test_packages_are_documented_ordered_and_examples_have_experiments(package):
    for path in _class_files(package):
        text = path.read_text()
        assert "Documentation(info=" in text, f"{path} has no Documentation(info=...)"
        if path.name != "package.mo":
            order = (path.parent / "package.order").read_text().split()
            assert path.stem in order, f"{path.stem} missing from {path.parent / 'package.order'}"
            if path.parent.name == "Examples":
                assert "experiment(" in text, f"{path} has no experiment annotation"
    assert package in (LIBRARY / "package.order").read_text().split()


# ============================================================================ Ex. 4.5
@pytest.mark.parametrize("key, printed", [
    ("ackermann_angle_deg", 0.716),
    ("understeer_gradient_deg_per_g", 0.3141),
    ("characteristic_speed_m_s", 66.9),
    ("lateral_acceleration_gain_per_rad", 212.7),
    ("yaw_velocity_gain_per_s", 8.6586),
])
def test_ex4_5_matches_the_printed_figures(results, key, printed):
    figures = results["ex4_5"].figures
    assert figures["method"] == "fmu"
    assert figures[key] == pytest.approx(printed, rel=0.01)


def test_ex4_5_cornering_stiffness_comes_from_the_table():
    # 4000 N per front tyre -> 1100 N/deg; 3000 N per rear tyre -> 903 N/deg (axle: twice).
    assert axle_cornering_stiffness(8000) == pytest.approx(2 * 1100 * 180 / math.pi)
    assert axle_cornering_stiffness(6000) == pytest.approx(2 * 903 * 180 / math.pi)
    # between table points it interpolates linearly: 2750 N is half-way between 787 and 903
    assert axle_cornering_stiffness(5500) == pytest.approx(2 * 845 * 180 / math.pi)
    with pytest.raises(LapsimError, match="outside the book's table"):
        axle_cornering_stiffness(12000)


# ============================================================================ Ex. 4.1
def test_ex4_1_coast_down_recovers_the_book_car_values(results):
    f = results["ex4_1"].figures
    assert f["method"] == "fmu"
    assert f["drag_coefficient_estimated"] == pytest.approx(f["drag_coefficient_true"], rel=0.02)
    assert f["rolling_resistance_estimated"] == pytest.approx(f["rolling_resistance_true"], rel=0.02)


def test_ex4_1_coast_down_recovers_other_given_values():
    # A light car with a low drag: the estimates follow what the FMU was given.
    result = example_4_1(0.31, 0.011, mass=1150.0, frontal_area=1.9, air_density=1.18)
    f = result.figures
    assert f["drag_coefficient_estimated"] == pytest.approx(0.31, rel=0.02)
    assert f["rolling_resistance_estimated"] == pytest.approx(0.011, rel=0.02)
    assert f["drag_coefficient_estimated"] != pytest.approx(0.4, rel=0.05)
    with pytest.raises(LapsimError, match="drag_coefficient must be positive"):
        example_4_1(-0.3, 0.011)


# ============================================================================ Ex. 4.3
def _exact_stop(force, m=2000.0, g=9.8, f=0.02, rho=1.202, cd=0.4, area=2.0, u=12.0):
    """Eq. 4.12 integrated in closed form: m du/dt = -(F + k u^2), F = F_b + f m g, k = rho Cd A/2."""
    F, k = force + f * m * g, 0.5 * rho * cd * area
    time = m / math.sqrt(F * k) * math.atan(u * math.sqrt(k / F))
    distance = m / (2 * k) * math.log(1 + k * u ** 2 / F)
    return time, distance


@pytest.mark.parametrize("key, force", [("ex4_3", 2000.0), ("problem4_2", 1000.0)])
def test_ex4_3_braking_matches_the_closed_form(results, key, force):
    stop = results["ex4_3"].figures[key]
    time, distance = _exact_stop(force)
    assert stop["stopping_time_s"] == pytest.approx(time, rel=2e-3)
    assert stop["stopping_distance_m"] == pytest.approx(distance, rel=2e-3)
    # Problem 1's axle geometry: braking moves load to the front axle (Eq. 4.7)
    assert stop["front_axle_load_braking_n"] > 2000 * 9.8 * 1.5 / 2.5


def test_ex4_3_agrees_with_the_books_stopping_time(results):
    assert results["ex4_3"].figures["ex4_3"]["stopping_time_s"] == pytest.approx(9.89, rel=0.01)


def _book_axle_loads(m, g, a, b, h, ax, drag, theta, h_aero=0.0):
    """Eqs. 4.7-4.8 solved for F_zf and F_zr."""
    W, L = m * g, a + b
    front = (W * b * math.cos(theta) - drag * h_aero - m * ax * h - W * h * math.sin(theta)) / L
    rear = (W * a * math.cos(theta) + drag * h_aero + m * ax * h + W * h * math.sin(theta)) / L
    return front, rear


def test_axle_loads_follow_eqs_4_7_and_4_8_uphill_into_a_head_wind():
    fmu = ExampleFmu("LapSim.Longitudinal.Examples.Braking")
    theta, wind = 0.06, 4.0
    r = fmu.simulate({"Theta": theta, "u_w": wind}, stop_time=6.0, output_interval=0.5,
                     outputs=["speed", "acceleration", "front_axle_load", "rear_axle_load"])
    for u, ax, front, rear in zip(r["speed"], r["acceleration"], r["front_axle_load"], r["rear_axle_load"]):
        drag = 0.5 * 1.202 * 0.4 * 2.0 * (u + wind) ** 2
        # Eq. 4.12 for the same state, then the loads from the book's moment balance
        assert ax == pytest.approx(-(2000 + 2000 * 9.8 * (math.sin(theta) + 0.02 * math.cos(theta)) + drag) / 2000,
                                   rel=1e-6)
        want_front, want_rear = _book_axle_loads(2000, 9.8, 1.0, 1.5, 0.6, ax, drag, theta)
        assert front == pytest.approx(want_front, rel=1e-9) and rear == pytest.approx(want_rear, rel=1e-9)


def test_problem_4_1_start_up_slope_and_traction_limit(results):
    f = results["problem4_1"].figures
    m, g, f_r, a, b, h, thrust = 1000.0, 10.0, 0.02, 1.0, 1.5, 0.6, 600 / 0.3
    assert f["start_up_acceleration_m_s2"] == pytest.approx((thrust - f_r * m * g) / m, rel=1e-3)   # 1.8
    theta = math.asin(0.05)
    ax = (thrust - m * g * (math.sin(theta) + f_r * math.cos(theta))) / m
    front, rear = _book_axle_loads(m, g, a, b, h, ax, 0.0, theta)
    assert f["slope_front_axle_load_n"] == pytest.approx(front, rel=1e-4)
    assert f["slope_rear_axle_load_n"] == pytest.approx(rear, rel=1e-4)
    # the problem's own simplification (cos = 1) moves them by about 0.1 %
    assert f["slope_front_axle_load_n"] == pytest.approx((m * g * b - m * 1.3 * h - m * g * h * 0.05) / (a + b), rel=3e-3)

    # On mu = 0.3 the front axle slips: thrust = mu F_zf, with F_zf lowered by the car's own
    # acceleration; solve that implicit pair numerically, here, instead of lapsim's closed form.
    mu = f["slippery_friction_coefficient"]

    def excess(force):
        ax = (force - f_r * m * g) / m
        return force - mu * _book_axle_loads(m, g, a, b, h, ax, 0.0, 0.0)[0]

    limited = brentq(excess, 0.0, thrust)
    assert limited < thrust
    assert f["slippery_tractive_force_n"] == pytest.approx(limited, rel=1e-4)
    assert f["slippery_tractive_force_n"] == pytest.approx(mu * f["slippery_front_axle_load_n"], rel=1e-9)


@pytest.mark.parametrize("sign, axle", [(1, 0), (-1, 1)])
def test_traction_limit_of_either_driven_axle_solves_its_load_transfer(sign, axle):
    """FWD (front axle, index 0) and RWD (rear, 1) on mu = 0.3, uphill: the thrust equals mu times
    the driven axle's load at the acceleration that thrust gives (solved here with brentq)."""
    fmu = ExampleFmu("LapSim.Longitudinal.Examples.Launch")
    m, g, f_r, a, b, h, mu, theta = 1000.0, 10.0, 0.02, 1.0, 1.5, 0.6, 0.3, 0.04
    r = fmu.simulate({"driven_axle_sign": sign, "mu": mu, "Theta": theta}, stop_time=0.1, output_interval=0.1,
                     outputs=["tractive_force", "front_axle_load", "rear_axle_load"])

    def excess(force):
        ax = (force - m * g * (math.sin(theta) + f_r * math.cos(theta))) / m
        return force - mu * _book_axle_loads(m, g, a, b, h, ax, 0.0, theta)[axle]

    assert r["tractive_force"][-1] == pytest.approx(brentq(excess, 0.0, 2000.0), rel=1e-4)
    loads = (r["front_axle_load"][-1], r["rear_axle_load"][-1])
    assert r["tractive_force"][-1] == pytest.approx(mu * loads[axle], rel=1e-9)


# ============================================================================ Ex. 4.6
def _ex4_6_reference(t, u):
    """Ex4_6a.m and Ex4_6b.m, transcribed, simulated with scipy.signal.lsim."""
    a, L, m, Iz, Caf, Car = 1.14, 2.54, 1500.0, 2420.0, 88000.0, 94000.0
    b = L - a
    Kus = m * b / (L * Caf) - m * a / (L * Car)
    v = math.sqrt(L / Kus)
    A2 = np.array([[-(Caf + Car) / (m * v), (b * Car - a * Caf) / (m * v) - v],
                   [(b * Car - a * Caf) / (Iz * v), -(a ** 2 * Caf + b ** 2 * Car) / (Iz * v)]])
    B2 = np.array([[Caf / m], [a * Caf / Iz]])
    C2 = np.array([[1, 0], [0, 1], list(A2[0] + v * np.array([0, 1]))])
    D2 = np.array([[0], [0], [B2[0, 0]]])
    _, y2, _ = signal.lsim((A2, B2, C2, D2), u, t)

    mR, mNR = 1363.64, 136.36
    m = mR + mNR
    IzzNR, IxxR, IxzR, IzzR = 220.0, 400.0, 75.0, 2200.0
    c, e, h, b, a = 0.14, 1.4, 0.35, 1.4, 1.14
    g, v, th = 9.81, 33.7256, 5.0 * math.pi / 180
    Cgf, dgfdf, ddrdf = 4000.0, 0.8, -0.095
    kR, cR = 700 * 180 / math.pi, 21.0 * 180 / math.pi
    Ix = IxxR + mR * h ** 2 - 2 * th * IxzR + th ** 2 * IzzR
    Ixz = mR * h * c - IxzR + th * IzzR
    Iz = IzzR + IzzNR + mR * c ** 2 + mNR * e ** 2
    Yb, Yr, Yf, Yd = -(Caf + Car), (b * Car - a * Caf) / v, Car * ddrdf + Cgf * dgfdf, Caf
    Nb, Nr, Nf, Nd = b * Car - a * Caf, -(a ** 2 * Caf + b ** 2 * Car) / v, a * Cgf * dgfdf - b * Car * ddrdf, a * Caf
    Lp, Lf = -cR, mR * g * h - kR
    E = np.array([[m * v, 0, mR * h, 0], [0, Iz, Ixz, 0], [mR * h * v, Ixz, Ix, 0], [0, 0, 0, 1]])
    F = np.array([[-Yb, m * v - Yr, 0, -Yf], [-Nb, -Nr, 0, -Nf], [0, mR * h * v, -Lp, -Lf], [0, 0, -1, 0]])
    G = np.array([[Yd], [Nd], [0], [0]])
    A3, B3 = -np.linalg.solve(E, F), np.linalg.solve(E, G)
    C3 = np.array([[v, 0, 0, 0], list(v * (A3[0] + [0, 1, 0, 0]) + mR * h / m * A3[2]), [0, 1, 0, 0], [0, 0, 0, 1]])
    D3 = np.array([[0], [v * B3[0, 0] + mR * h / m * B3[2, 0]], [0], [0]])
    _, y3, _ = signal.lsim((A3, B3, C3, D3), u, t)
    return y2, y3


def test_ex4_6_two_and_three_dof_match_the_books_listings(results):
    table = results["ex4_6"].series["sine steer"]
    t = table["time"].to_numpy()
    u = 0.5 * math.pi / 180 * np.sin(2 * math.pi * t / 3)
    y2, y3 = _ex4_6_reference(t, u)
    pairs = [("lateral_velocity_2dof", y2[:, 0]), ("yaw_rate_2dof", y2[:, 1]), ("lateral_acceleration_2dof", y2[:, 2]),
             ("lateral_velocity_3dof", y3[:, 0]), ("lateral_acceleration_3dof", y3[:, 1]),
             ("yaw_rate_3dof", y3[:, 2]), ("roll_angle", y3[:, 3])]
    assert np.max(np.abs(table["steering"] - u)) < 1e-6 * np.max(np.abs(u))
    for name, reference in pairs:
        error = np.max(np.abs(table[name].to_numpy() - reference)) / np.max(np.abs(reference))
        assert error < 0.01, f"{name}: {error:.2%} of its peak"


# ============================================================================ Ex. 4.8 / 4.9
def _book_quarter_car(w2=2 * math.pi, z1=0.0, w1=20 * math.pi, z2=0.3, rho=10.0):
    """A and G of Eq. 4.64 as in Ex4_8.m / Ex4_9.m."""
    A = np.array([[0, 1, 0, 0],
                  [-w1 ** 2, -2 * (z2 * w2 * rho + z1 * w1), rho * w2 ** 2, 2 * z2 * w2 * rho],
                  [0, -1, 0, 1],
                  [0, 2 * z2 * w2, -w2 ** 2, -2 * z2 * w2]])
    G = np.array([-1, 2 * z1 * w1, 0, 0], dtype=float)
    return A, G


def test_ex4_8_modes_match_the_books_matrices(results):
    f = results["ex4_8"].figures
    A, _ = _book_quarter_car()
    poles = np.roots(np.poly(A))                      # characteristic polynomial, not eig()
    expected = sorted({round(abs(p) / (2 * math.pi), 9) for p in poles})
    assert len(expected) == 2 and len(f["natural_frequencies_hz"]) == 2
    for got, want in zip(f["natural_frequencies_hz"], expected):
        assert got == pytest.approx(want, rel=0.01)
    # the modes are the book's suspension (~1 Hz) and wheel-hop (~10 Hz) ones
    assert f["natural_frequencies_hz"][0] == pytest.approx(1.0, rel=0.05)
    assert f["natural_frequencies_hz"][1] == pytest.approx(10.0, rel=0.05)


def test_ex4_8_tyre_deflection_peaks_match_the_transfer_function(results):
    f = results["ex4_8"].figures
    A, G = _book_quarter_car()
    num, den = signal.ss2tf(A, G.reshape(-1, 1), np.array([[1.0, 0, 0, 0]]), np.zeros((1, 1)))

    def gain(w):
        return abs(np.polyval(num[0], 1j * w) / np.polyval(den, 1j * w))

    peaks = []
    for lo, hi in ((2, 20), (30, 120)):                 # rad/s, around w2 and w1
        best = minimize_scalar(lambda w: -gain(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-8})
        peaks.append((best.x / (2 * math.pi), -best.fun))
    assert f["method"] == "fmu-linearization"
    assert len(f["tire_deflection_peaks_hz"]) == 2
    for (want_hz, want_gain), got_hz, got_gain, simulated in zip(
            peaks, f["tire_deflection_peaks_hz"], f["tire_deflection_peak_gains_s"],
            f["tire_deflection_peak_gains_simulated_s"]):
        assert got_hz == pytest.approx(want_hz, rel=0.01)
        assert got_gain == pytest.approx(want_gain, rel=0.01)
        assert simulated == pytest.approx(want_gain, rel=0.02)   # harmonic road through the FMU


def _kronecker_covariance(A, G):
    """Steady covariance of x' = A x + G w, unit white w: (I (x) A + A (x) I) vec X = -vec(G G^T)."""
    n = len(G)
    X = np.linalg.solve(np.kron(np.eye(n), A) + np.kron(A, np.eye(n)), -np.outer(G, G).ravel())
    return X.reshape(n, n)


def test_ex4_9_cost_curve_matches_an_independent_lyapunov_solution(results):
    f = results["ex4_9"].figures
    w2_hz = [0.1 * i for i in range(1, 21)]
    expected = []
    for w in w2_hz:
        A, G = _book_quarter_car(w2=2 * math.pi * w, z1=0.02)
        X = _kronecker_covariance(A, G)
        x4dot_var = A[3] @ X @ A[3] + G[3] ** 2
        expected.append(2 * math.pi * 1.65e-5 * 80 * (x4dot_var + 5.0e4 * X[0, 0] + 5.0e3 * X[2, 2]))
    assert f["w2_hz"] == pytest.approx(w2_hz)
    assert f["cost"] == pytest.approx(expected, rel=0.01)
    assert f["optimal_w2_hz"] == pytest.approx(w2_hz[int(np.argmin(expected))])
    assert f["cost_min"] == pytest.approx(min(expected), rel=0.01)
    # the book's plot: J from about 20 to 100 over the range, minimum inside it
    assert 15 < f["cost_min"] < 25 and 0.1 < f["optimal_w2_hz"] < 2.0


# ============================================================================ Ex. 3.2
def test_ex3_2_steady_state_matches_table_3_1_in_the_books_units(results):
    f = results["ex3_2"].figures
    # Eq. 3.12 rows 2-3 at steady state, Table 3.1 as printed (lb/h, psi, rpm, ft.lbf, deg)
    K_theta, tau_P, K_P, G_P, tau_R, K_R, K_N = 20.0, 0.21, 0.776, 13.37, 3.98, 67.2, 0.08
    A = np.array([[-1 / tau_P, -K_P * K_N], [K_R * G_P, -1 / tau_R]])
    steady = np.linalg.solve(A, -np.array([K_P * K_theta, 0.0]))
    assert f["steady_manifold_pressure_psi_per_deg"] == pytest.approx(steady[0], rel=1e-3)
    assert f["steady_engine_speed_rpm_per_deg"] == pytest.approx(steady[1], rel=1e-3)
    # the whole step response, against scipy's of the same (P, N) system in the book's units
    table = results["ex3_2"].series["throttle step"]
    t = table["time"].to_numpy()
    _, y, _ = signal.lsim((A, np.array([[K_P * K_theta], [0.0]]), np.eye(2), np.zeros((2, 1))), np.ones_like(t), t)
    for column, reference in (("manifold_pressure_psi", y[:, 0]), ("engine_speed_rpm", y[:, 1])):
        error = np.max(np.abs(table[column].to_numpy() - reference)) / np.max(np.abs(reference))
        assert error < 1e-3, f"{column}: {error:.2%} of its peak"


# ============================================================================ command line
@pytest.mark.slow
def test_cli_prints_the_comparison_and_writes_json_and_report(tmp_path, capsys):
    out, report = tmp_path / "textbook.json", tmp_path / "textbook.html"
    assert main(["textbook", "--json", str(out), "--report", str(report)]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"Ex\. 4\.5\(b\) understeer gradient.*0\.3141\s+0\.3141", printed)
    data = json.loads(out.read_text())
    for key, fields in {
        "ex4_1": ["drag_coefficient_true", "drag_coefficient_estimated", "rolling_resistance_true",
                  "rolling_resistance_estimated", "method"],
        "ex4_5": ["ackermann_angle_deg", "understeer_gradient_deg_per_g", "characteristic_speed_m_s",
                  "lateral_acceleration_gain_per_rad", "yaw_velocity_gain_per_s", "method"],
        "ex4_8": ["natural_frequencies_hz", "tire_deflection_peaks_hz", "method"],
        "ex4_9": ["optimal_w2_hz", "cost_min"],
    }.items():
        assert set(fields) <= set(data[key]), key
    assert data["ex4_1"]["method"] == data["ex4_5"]["method"] == "fmu"
    assert {"problem4_1", "ex4_3", "ex4_6", "ex3_2"} <= set(data)
    html = report.read_text()
    assert html.count("<img") >= 4 and "Ex. 4.3" in html and "Ex. 3.2" in html


def test_cli_bad_outputs_are_one_line_and_exit_2(tmp_path, capsys):
    same = tmp_path / "same.json"
    assert main(["textbook", "--json", str(same), "--report", str(same)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must be different files" in err[0]
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    report = tmp_path / "ok.html"
    assert main(["textbook", "--json", str(blocker / "x.json"), "--report", str(report)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lapsim textbook: error: cannot write")
    assert "--json" in err[0]
    assert not report.exists()  # refused before anything ran or was written


# ============================================================================ reproducible build
@pytest.mark.slow
def test_rebuilding_a_textbook_fmu_reproduces_the_committed_one(tmp_path):
    model = "LapSim.Vertical.Examples.HarmonicRoad"
    rebuilt = build_fmu(model, output=tmp_path / "q.fmu")

    def description(path):
        with zipfile.ZipFile(path) as archive:
            return re.sub(r'generationDateAndTime="[^"]*"', "", archive.read("modelDescription.xml").decode())

    assert description(rebuilt) == description(default_fmu_path(model))
