"""The textbook's worked examples, run through the library's FMUs.

Each ``example_*`` function simulates (or linearises) an FMU built from the Modelica library
and applies the book's own formulas to what comes out; the book's printed figures sit
beside the computed ones in :attr:`ExampleResult.rows`. ``method`` says where a figure comes
from: ``"fmu"`` for an FMU simulation, ``"fmu-linearization"`` for the Jacobian of the FMU's
right-hand side (the models are linear, so that is their exact A matrix).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import pandas as pd
from scipy.linalg import solve_continuous_lyapunov
from scipy.optimize import minimize_scalar

from ..errors import LapsimError
from ..units import KMH
from . import _book as book
from ._fmu import ExampleFmu

POINT_MASS_MODEL = "LapSim.Vehicles.PointMassCar"
BRAKING_MODEL = "LapSim.Longitudinal.Examples.Braking"
LAUNCH_MODEL = "LapSim.Longitudinal.Examples.Launch"
STEADY_TURNING_MODEL = "LapSim.Lateral.Examples.SteadyTurning"
SINE_STEER_MODEL = "LapSim.Lateral.Examples.SineSteer"
QUARTER_CAR_MODEL = "LapSim.Vertical.Examples.HarmonicRoad"
ENGINE_MODEL = "LapSim.Engine.Examples.ThrottleStep"

# Speed at which the brake and the rolling resistance of the library start fading to zero
# (Components.Brake / LoadedRollingResistance v_standstill); the stop is extrapolated from it.
_STANDSTILL_M_S = 0.01


@dataclass
class ExampleResult:
    """One worked example: JSON-ready figures, the rows printed beside the book, plot data."""

    key: str
    title: str
    figures: dict
    rows: list[tuple[str, float, float | None, str]] = field(default_factory=list)
    series: dict[str, pd.DataFrame] = field(default_factory=dict)
    note: str = ""


def _fmu(model: str, fmus: Mapping[str, str] | None) -> ExampleFmu:
    return ExampleFmu(model, (fmus or {}).get(model))


# =========================================================================== Ex. 4.1
def coast_down_time(fmu: ExampleFmu, parameters: Mapping[str, float], v_initial: float, v_final: float) -> float:
    """Time for the point-mass car to coast (neutral, no throttle, no brake) from v_initial to v_final."""
    if not v_initial > v_final > 0:
        raise LapsimError(f"coast-down speeds must satisfy v_initial > v_final > 0 (got {v_initial}, {v_final})")
    start = dict(parameters, v=v_initial, s=0.0, throttle=0.0, brake_force=0.0, gear=0.0)
    # Deceleration is at least the rolling resistance's f g: bounds the duration.
    f_g = parameters["rolling_resistance_u0"] * parameters["gravity"]
    stop = 1.2 * (v_initial - v_final) / f_g + 1.0
    result = fmu.simulate(start, stop_time=stop, output_interval=0.01, outputs=["v"])
    v, t = result["v"], result["time"]
    if v[-1] > v_final:
        raise LapsimError(f"coast-down did not reach {v_final} m/s in {stop:.0f} s")
    return float(np.interp(v_final, v[::-1], t[::-1]))


def example_4_1(drag_coefficient: float = book.EX4_3["C_d"], rolling_resistance: float = book.EX4_3["f"], *,
                mass: float = book.EX4_3["m"], frontal_area: float = book.EX4_3["A"],
                air_density: float = book.EX4_3["rho"], gravity: float = 9.81,
                high_kmh=book.COAST_DOWN_HIGH_KMH, low_kmh=book.COAST_DOWN_LOW_KMH,
                fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 4.1: two simulated coast-downs (Table 4.2) of the point-mass FMU, then the book's formulas

    Cd = m (a1 - a2) / (0.5 rho A (V1^2 - V2^2)),  f = (a1 V2^2 - a2 V1^2) / (g (V2^2 - V1^2)),

    with V the mean and a the mean deceleration (V_i - V_f)/t of each test.
    """
    parameters = {"mass": mass, "drag_coefficient": drag_coefficient, "frontal_area": frontal_area,
                  "air_density": air_density, "rolling_resistance_u0": rolling_resistance,
                  "rolling_resistance_u1": 0.0, "gravity": gravity}
    bad = [k for k, v in parameters.items() if k != "rolling_resistance_u1" and not (math.isfinite(v) and v > 0)]
    if bad:
        raise LapsimError(f"coast-down: {', '.join(bad)} must be positive finite numbers")
    fmu = _fmu(POINT_MASS_MODEL, fmus)
    tests = []
    for vi_kmh, vf_kmh in (high_kmh, low_kmh):
        vi, vf = vi_kmh / KMH, vf_kmh / KMH
        duration = coast_down_time(fmu, parameters, vi, vf)
        tests.append({"initial_speed_m_s": vi, "final_speed_m_s": vf, "duration_s": duration,
                      "mean_speed_m_s": (vi + vf) / 2, "mean_deceleration_m_s2": (vi - vf) / duration})
    (v1, a1), (v2, a2) = [(t["mean_speed_m_s"], t["mean_deceleration_m_s2"]) for t in tests]
    cd = mass * (a1 - a2) / (0.5 * air_density * frontal_area * (v1 ** 2 - v2 ** 2))
    f = (a1 * v2 ** 2 - a2 * v1 ** 2) / (gravity * (v2 ** 2 - v1 ** 2))
    figures = {"drag_coefficient_true": drag_coefficient, "drag_coefficient_estimated": cd,
               "rolling_resistance_true": rolling_resistance, "rolling_resistance_estimated": f,
               "tests": tests, "method": "fmu"}
    rows = [("Ex. 4.1 drag coefficient Cd (given to the FMU)", cd, drag_coefficient, "-"),
            ("Ex. 4.1 rolling resistance f (given to the FMU)", f, rolling_resistance, "-")]
    return ExampleResult("ex4_1", "Ex. 4.1: coast-down identification of Cd and f", figures, rows,
                         note="The book prints no numbers; the reference is what the FMU was given.")


# =========================================================================== Ex. 4.3
def _stop(result) -> tuple[float, float]:
    """Stopping time and distance: the speed's crossing of the standstill band, plus the
    remaining few millimetres per second at the deceleration there (the library fades the
    brake out below it so that a stopped car stays stopped)."""
    v, t, s, a = result["speed"], result["time"], result["distance"], result["acceleration"]
    below = np.flatnonzero(v <= _STANDSTILL_M_S)
    if below.size == 0:
        raise LapsimError("the car did not stop within the simulated time")
    i = below[0]
    t_band = float(np.interp(_STANDSTILL_M_S, [v[i], v[i - 1]], [t[i], t[i - 1]]))
    s_band = float(np.interp(t_band, t[i - 1:i + 1], s[i - 1:i + 1]))
    decel = -float(a[i - 1])
    return t_band + _STANDSTILL_M_S / decel, s_band + _STANDSTILL_M_S ** 2 / (2 * decel)


def _book_stop_estimate(brake_force: float) -> tuple[float, float]:
    """Eqs. 4.15-4.16 with the resistances at the mean speed u_i/2, as the book does."""
    p = book.EX4_3
    force = brake_force + p["f"] * p["m"] * p["g"] + 0.5 * p["rho"] * p["C_d"] * p["A"] * (p["u_i"] / 2) ** 2
    return p["m"] * p["u_i"] / force, p["m"] * p["u_i"] ** 2 / (2 * force)


def example_4_3(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 4.3 (2000 N) and Problem 2 (1000 N): braking from 12 m/s through the Braking FMU."""
    fmu = _fmu(BRAKING_MODEL, fmus)
    figures, rows, series = {"method": "fmu"}, [], {}
    for label, force in (("ex4_3", book.EX4_3_BRAKE_FORCE), ("problem4_2", book.PROBLEM4_2_BRAKE_FORCE)):
        estimate_t, estimate_s = _book_stop_estimate(force)
        result = fmu.simulate({"F_b": force}, stop_time=1.5 * estimate_t, output_interval=0.01,
                              outputs=["speed", "distance", "acceleration", "front_axle_load", "rear_axle_load"])
        t_stop, s_stop = _stop(result)
        figures[label] = {"brake_force_n": force, "stopping_time_s": t_stop, "stopping_distance_m": s_stop,
                          "eq4_16_stopping_time_s": estimate_t, "eq4_15_stopping_distance_m": estimate_s,
                          "front_axle_load_braking_n": float(result["front_axle_load"][1])}
        printed = book.EX4_3_STOPPING_TIME if label == "ex4_3" else None
        name = "Ex. 4.3" if label == "ex4_3" else "Problem 4.2"
        rows.append((f"{name} stopping time, F_b = {force:.0f} N", t_stop, printed, "s"))
        rows.append((f"{name} stopping time by Eq. 4.16 (mean-speed drag)", estimate_t, printed, "s"))
        rows.append((f"{name} stopping distance (Eq. 4.15: {estimate_s:.2f} m)", s_stop, None, "m"))
        series[f"F_b = {force:.0f} N"] = pd.DataFrame({name: result[name] for name in result.dtype.names})
    return ExampleResult("ex4_3", "Ex. 4.3 and Problem 2: braking from 12 m/s", figures, rows, series)


# =========================================================================== Problem 4.1
def _start_up(fmu: ExampleFmu, start_values: Mapping[str, float]) -> dict:
    """The launch FMU's state just after the start: at 0.1 s the car moves at about 0.2 m/s,
    past the standstill band where the library fades the rolling resistance out, and the
    drag is still below 0.1 N."""
    names = ["speed", "acceleration", "tractive_force", "max_tractive_force", "front_axle_load", "rear_axle_load"]
    result = fmu.simulate(start_values, stop_time=0.1, output_interval=0.1, outputs=names)
    return {name: float(result[name][-1]) for name in names}


def problem_4_1(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Problem 1 of Chapter 4 through the Launch FMU: start-up acceleration on the flat, axle
    loads on a 5 % slope, and the front axle's friction limit (TractionLimit) on a slippery road."""
    fmu = _fmu(LAUNCH_MODEL, fmus)
    p = book.PROBLEM4_1
    weight, length, thrust = p["m"] * p["g"], p["a"] + p["b"], p["T_drive"] / p["r_w"]
    flat = _start_up(fmu, {})
    slope = _start_up(fmu, {"Theta": math.asin(book.PROBLEM4_1_SLOPE)})
    slippery = _start_up(fmu, {"mu": book.PROBLEM4_1_SLIPPERY_MU})
    # Hand solutions, the problem's way (sin = 0.05, cos = 1).
    hand_a = (thrust - p["f"] * weight) / p["m"]
    hand_a_slope = (thrust - p["f"] * weight - weight * book.PROBLEM4_1_SLOPE) / p["m"]
    hand_front = (weight * p["b"] - p["m"] * hand_a_slope * p["h"] - weight * p["h"] * book.PROBLEM4_1_SLOPE) / length
    figures = {"start_up_acceleration_m_s2": flat["acceleration"],
               "slope_front_axle_load_n": slope["front_axle_load"], "slope_rear_axle_load_n": slope["rear_axle_load"],
               "slope_start_up_acceleration_m_s2": slope["acceleration"],
               "slippery_friction_coefficient": book.PROBLEM4_1_SLIPPERY_MU,
               "slippery_tractive_force_n": slippery["tractive_force"],
               "slippery_front_axle_load_n": slippery["front_axle_load"],
               "demanded_tractive_force_n": thrust, "method": "fmu"}
    rows = [("Problem 4.1(a) start-up acceleration (ref: hand solution)", flat["acceleration"], hand_a, "m/s2"),
            ("Problem 4.1(b) front axle load, 5 % slope (ref: cos = 1)", slope["front_axle_load"], hand_front, "N"),
            ("Problem 4.1(b) rear axle load, 5 % slope (ref: cos = 1)", slope["rear_axle_load"], weight - hand_front, "N"),
            (f"Problem 4.1 thrust at mu = {book.PROBLEM4_1_SLIPPERY_MU} (ref: mu x front load)",
             slippery["tractive_force"], book.PROBLEM4_1_SLIPPERY_MU * slippery["front_axle_load"], "N")]
    return ExampleResult("problem4_1", "Problem 4.1: FWD start-up, axle loads on a slope, traction limit",
                         figures, rows, note="The book prints no answers; the references are the hand solutions.")


# =========================================================================== Ex. 4.5
def axle_cornering_stiffness(axle_load: float) -> float:
    """Axle cornering stiffness (N/rad): twice the book's tyre table, interpolated at half the axle load."""
    per_tyre = np.interp(axle_load / 2, book.TYRE_LOAD_N, book.TYRE_CORNERING_STIFFNESS_N_PER_DEG)
    if not book.TYRE_LOAD_N[0] <= axle_load / 2 <= book.TYRE_LOAD_N[-1]:
        raise LapsimError(f"tyre load {axle_load / 2:.0f} N is outside the book's table "
                          f"({book.TYRE_LOAD_N[0]:.0f}-{book.TYRE_LOAD_N[-1]:.0f} N)")
    return float(2 * per_tyre / book.DEG_RAD)


def _steady_gains(fmu: ExampleFmu, parameters: dict, speed: float, steer: float) -> tuple[float, float]:
    """Yaw-rate and lateral-acceleration gains of the steady turn after a small steer step."""
    # The slowest mode of the bicycle model decays like exp(-(C_f + C_r) t/(m u)) at worst; run
    # for 40 such time constants (at least 5 s) and check the turn is steady.
    tau = _mass(parameters) * speed / (parameters["front_cornering_stiffness"]
                                                  + parameters["rear_cornering_stiffness"])
    stop = max(5.0, 40 * tau)
    result = fmu.simulate(dict(parameters, speed=speed, steering_angle=steer), stop_time=stop,
                          output_interval=stop / 500, relative_tolerance=1e-10,
                          outputs=["yaw_rate", "lateral_acceleration"])
    r, ay = result["yaw_rate"], result["lateral_acceleration"]
    if abs(r[-1] - r[-50]) > 1e-6 * abs(r[-1]):
        raise LapsimError(f"the turn at {speed} m/s did not settle in {stop:.0f} s")
    return float(r[-1] / steer), float(ay[-1] / steer)


def _mass(parameters: Mapping[str, float]) -> float:
    """Vehicle mass from the axle loads, m = (F_zf + F_zr)/g (Eqs. 4.37-4.38)."""
    return (parameters["front_axle_load"] + parameters["rear_axle_load"]) / parameters["gravity"]


def example_4_5(fmus: Mapping[str, str] | None = None, steer: float = 1e-3) -> ExampleResult:
    """Ex. 4.5 from the bicycle FMU's steady turns.

    A small steer step at the book's 24.56 m/s and at 1 m/s gives two yaw-rate gains G_r.
    The bicycle model's steady turn is u/G_r = L + K_us u^2 (Eqs. 4.32, 4.36), so the two
    speeds give the wheelbase as the FMU sees it and K_us; then the Ackermann angle L/R at
    R = 200 m, K'_us = K_us g in deg/g, u_char = sqrt(L/K_us) (Eq. 4.33), and the gains
    G_a = a_y/delta, G_r = r/delta at 24.56 m/s (Eqs. 4.35-4.36) straight from the FMU.
    """
    fmu = _fmu(STEADY_TURNING_MODEL, fmus)
    parameters = {"front_axle_load": book.EX4_5_FRONT_AXLE_LOAD, "rear_axle_load": book.EX4_5_REAR_AXLE_LOAD,
                  "wheelbase": book.EX4_5_WHEELBASE, "gravity": book.EX4_5_GRAVITY,
                  "front_cornering_stiffness": axle_cornering_stiffness(book.EX4_5_FRONT_AXLE_LOAD),
                  "rear_cornering_stiffness": axle_cornering_stiffness(book.EX4_5_REAR_AXLE_LOAD)}
    u_slow, u = 1.0, book.EX4_5_SPEED
    gr_slow, _ = _steady_gains(fmu, parameters, u_slow, steer)
    gr, ga = _steady_gains(fmu, parameters, u, steer)
    q_slow, q = u_slow / gr_slow, u / gr
    k_us = (q - q_slow) / (u ** 2 - u_slow ** 2)             # rad/(m/s^2)
    wheelbase = q_slow - k_us * u_slow ** 2
    figures = {
        "ackermann_angle_deg": math.degrees(wheelbase / book.EX4_5_TURN_RADIUS),
        "understeer_gradient_deg_per_g": math.degrees(k_us * book.EX4_5_GRAVITY),
        "characteristic_speed_m_s": math.sqrt(wheelbase / k_us) if k_us > 0 else float("nan"),
        "lateral_acceleration_gain_per_rad": ga,
        "yaw_velocity_gain_per_s": gr,
        "understeer_gradient_rad_per_m_s2": k_us,
        "front_cornering_stiffness_n_per_rad": parameters["front_cornering_stiffness"],
        "rear_cornering_stiffness_n_per_rad": parameters["rear_cornering_stiffness"],
        "method": "fmu",
    }
    labels = {"ackermann_angle_deg": ("Ex. 4.5(a) Ackermann angle at R = 200 m", "deg"),
              "understeer_gradient_deg_per_g": ("Ex. 4.5(b) understeer gradient K'_us", "deg/g"),
              "characteristic_speed_m_s": ("Ex. 4.5(c) characteristic speed", "m/s"),
              "lateral_acceleration_gain_per_rad": ("Ex. 4.5(d) lateral-acceleration gain at 24.56 m/s", "(m/s2)/rad"),
              "yaw_velocity_gain_per_s": ("Ex. 4.5(e) yaw-velocity gain at 24.56 m/s", "1/s")}
    rows = [(label, figures[key], book.EX4_5_PRINTED[key], unit) for key, (label, unit) in labels.items()]
    return ExampleResult("ex4_5", "Ex. 4.5: steady turning and the understeer gradient", figures, rows)


# =========================================================================== Ex. 4.6
def example_4_6(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 4.6: the two- and three-DOF models under the book's 0.5 deg, 1/3 Hz sine steer (Figs. 4.13-4.14)."""
    fmu = _fmu(SINE_STEER_MODEL, fmus)
    names = ["steering", "lateral_velocity_2dof", "yaw_rate_2dof", "lateral_acceleration_2dof",
             "lateral_velocity_3dof", "yaw_rate_3dof", "lateral_acceleration_3dof", "roll_angle"]
    result = fmu.simulate(stop_time=6.0, output_interval=0.01, outputs=names)
    table = pd.DataFrame({name: result[name] for name in result.dtype.names})
    peak = lambda name: float(np.max(np.abs(table[name])))  # noqa: E731
    figures = {"peak_yaw_rate_2dof_deg_s": math.degrees(peak("yaw_rate_2dof")),
               "peak_yaw_rate_3dof_deg_s": math.degrees(peak("yaw_rate_3dof")),
               "peak_lateral_acceleration_2dof_m_s2": peak("lateral_acceleration_2dof"),
               "peak_lateral_acceleration_3dof_m_s2": peak("lateral_acceleration_3dof"),
               "peak_roll_angle_deg": math.degrees(peak("roll_angle")), "method": "fmu"}
    rows = [("Ex. 4.6 peak yaw rate, 2-DOF", figures["peak_yaw_rate_2dof_deg_s"], None, "deg/s"),
            ("Ex. 4.6 peak yaw rate, 3-DOF", figures["peak_yaw_rate_3dof_deg_s"], None, "deg/s"),
            ("Ex. 4.6 peak roll angle, 3-DOF", figures["peak_roll_angle_deg"], None, "deg")]
    return ExampleResult("ex4_6", "Ex. 4.6: two- and three-DOF handling under a sine steer", figures, rows,
                         {"sine steer": table}, note="The book shows plots only (Figs. 4.13-4.14).")


# =========================================================================== Ex. 4.8 / 4.9
def quarter_car_matrices(fmu: ExampleFmu, parameters: Mapping[str, float] | None = None):
    """A (4x4) and the road-velocity input G (4) of the quarter car, from the FMU's Jacobian.

    With the road frequency at 0 and the amplitude at 1, the road velocity is the oscillator's
    cosine state itself, so its column of the Jacobian is G. States in the book's order
    x = [z_us - z0, z_us', z_s - z_us, z_s'].
    """
    jacobian = fmu.linearize(dict(parameters or {}, road_frequency=0.0, road_velocity_amplitude=1.0))
    order = ["tyre_deflection", "car.unsprung_velocity", "suspension_stroke", "car.sprung_velocity"]
    index = [fmu.state_names.index(n) for n in order]
    road = fmu.state_names.index("road.c")
    return jacobian[np.ix_(index, index)], jacobian[index, road]


def _frequency_response(a: np.ndarray, g: np.ndarray, row: int, omega: float) -> complex:
    return complex(np.linalg.solve(1j * omega * np.eye(len(g)) - a, g)[row])


def _peaks_hz(a: np.ndarray, g: np.ndarray, row: int) -> list[tuple[float, float]]:
    """Local maxima of |H(j w)| on a fine log grid, refined with Brent's method: (Hz, gain)."""
    omega = np.logspace(-1, 3, 4000)
    gain = np.array([abs(_frequency_response(a, g, row, w)) for w in omega])
    peaks = []
    for i in np.flatnonzero((gain[1:-1] > gain[:-2]) & (gain[1:-1] > gain[2:])) + 1:
        best = minimize_scalar(lambda w: -abs(_frequency_response(a, g, row, w)),
                               bracket=(omega[i - 1], omega[i], omega[i + 1]), tol=1e-10)
        peaks.append((float(best.x / (2 * math.pi)), float(-best.fun)))
    return peaks


def _simulated_gain(fmu: ExampleFmu, frequency_hz: float, amplitude: float = 0.01) -> float:
    """Steady amplitude ratio of tyre deflection to road velocity from a harmonic-road simulation."""
    periods = max(20.0, 10.0 * frequency_hz)   # the slower mode (zeta ~ 0.3 at 1 Hz) has died out by then
    stop = periods / frequency_hz
    result = fmu.simulate({"road_frequency": frequency_hz, "road_velocity_amplitude": amplitude},
                          stop_time=stop, output_interval=1 / (frequency_hz * 200), outputs=["tyre_deflection"])
    last = result["time"] >= stop - 2 / frequency_hz           # the last two periods
    x1 = result["tyre_deflection"][last]
    return float((x1.max() - x1.min()) / 2 / amplitude)


def example_4_8(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 4.8: modes and tyre-deflection response of the book's quarter car."""
    fmu = _fmu(QUARTER_CAR_MODEL, fmus)
    a, g = quarter_car_matrices(fmu)
    eigenvalues = np.linalg.eigvals(a)
    modes = sorted({round(abs(l), 9): l for l in eigenvalues if l.imag > 0}.values(), key=abs)
    natural_hz = [float(abs(l) / (2 * math.pi)) for l in modes]
    damping = [float(-l.real / abs(l)) for l in modes]
    peaks = _peaks_hz(a, g, 0)
    simulated = [_simulated_gain(fmu, f) for f, _ in peaks]
    omega = np.logspace(-1, 2.5, 400)
    bode = pd.DataFrame({"frequency_hz": omega / (2 * math.pi)})
    for row, name in ((0, "tyre_deflection"), (2, "suspension_stroke")):
        bode[name] = [abs(_frequency_response(a, g, row, w)) for w in omega]
    bode["sprung_acceleration"] = [abs(complex(a[3] @ np.linalg.solve(1j * w * np.eye(4) - a, g))) for w in omega]
    figures = {"natural_frequencies_hz": natural_hz, "damping_ratios": damping,
               "tire_deflection_peaks_hz": [f for f, _ in peaks],
               "tire_deflection_peak_gains_s": [gain for _, gain in peaks],
               "tire_deflection_peak_gains_simulated_s": simulated,
               "method": "fmu-linearization", "peak_gain_check": "fmu"}
    rows = [(f"Ex. 4.8 natural frequency, mode {i + 1}", f, book.EX4_8_PRINTED_PEAKS_HZ[i], "Hz")
            for i, f in enumerate(natural_hz)]
    rows += [(f"Ex. 4.8 tyre-deflection peak {i + 1}", f, book.EX4_8_PRINTED_PEAKS_HZ[i], "Hz")
             for i, (f, _) in enumerate(peaks)]
    rows += [(f"Ex. 4.8 peak {i + 1} gain, simulated (linearised {gain:.4g})", s, None, "s")
             for i, ((_, gain), s) in enumerate(zip(peaks, simulated))]
    return ExampleResult("ex4_8", "Ex. 4.8: quarter-car modes and frequency response", figures, rows,
                         {"frequency response": bode},
                         note="The book prints 'peaks at 1 Hz and 10 Hz' (w2 and w1), not the coupled modes.")


def example_4_9(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 4.9: J = 2 pi A u0 (x4'_rms^2 + r1 x1_rms^2 + r2 x3_rms^2) over w2 = 0.1..2 Hz.

    The covariance of x for a unit white road velocity solves A X + X A^T = -G G^T (Eq. 4.67);
    x4' = A[3] x + G[3] w, so its variance is A[3] X A[3]^T + G[3]^2 as in the book's listing.
    """
    fmu = _fmu(QUARTER_CAR_MODEL, fmus)
    intensity = 2 * math.pi * book.EX4_9_ROAD_AMPLITUDE * book.EX4_9_SPEED
    costs = []
    for w2_hz in book.EX4_9_W2_HZ:
        a, g = quarter_car_matrices(fmu, {"body_frequency": 2 * math.pi * w2_hz,
                                          "tyre_damping_ratio": book.EX4_9_ZETA1})
        x = solve_continuous_lyapunov(a, -np.outer(g, g))
        acceleration_var = float(a[3] @ x @ a[3] + g[3] ** 2)
        costs.append(float(intensity) * float(acceleration_var + book.EX4_9_WEIGHT_TYRE * x[0, 0]
                                  + book.EX4_9_WEIGHT_STROKE * x[2, 2]))
    best = int(np.argmin(costs))
    figures = {"optimal_w2_hz": book.EX4_9_W2_HZ[best], "cost_min": costs[best],
               "w2_hz": list(book.EX4_9_W2_HZ), "cost": costs, "method": "fmu-linearization"}
    rows = [("Ex. 4.9 optimal w2 on the 0.1 Hz grid", figures["optimal_w2_hz"], None, "Hz"),
            ("Ex. 4.9 minimum cost J", figures["cost_min"], None, "-")]
    return ExampleResult("ex4_9", "Ex. 4.9: suspension stiffness trade-off", figures, rows,
                         {"cost": pd.DataFrame({"w2_hz": book.EX4_9_W2_HZ, "J": costs})},
                         note="The book shows the curve only (J between about 20 and 100 over 0.1-2 Hz).")


# =========================================================================== Ex. 3.2
def engine_matrices_book_units() -> tuple[np.ndarray, np.ndarray]:
    """A and B_u of Eq. 3.12 with Table 3.1's values, in the book's units (lb/h, psi, rpm, deg)."""
    p = book.TABLE_3_1
    a = np.array([[0.0, 0.0, 0.0],
                  [0.0, -1.0 / p["tau_P"], -p["K_P"] * p["K_N"]],
                  [0.0, p["K_R"] * p["G_P"], -1.0 / p["tau_R"]]])
    b = np.array([[p["K_theta"], 0.0, 0.0],
                  [p["K_P"] * p["K_theta"], 0.0, 0.0],
                  [0.0, p["K_R"] * p["G_delta"], p["K_R"] * p["G_f"]]])
    return a, b


def example_3_2(fmus: Mapping[str, str] | None = None) -> ExampleResult:
    """Ex. 3.2 / Problem 3.2(b): the linearised engine's response to a 1 deg throttle step.

    The FMU runs in SI; its steady state, converted to psi and rpm, is compared with
    -A^-1 B_u of the (P, N) part of Eq. 3.12 in Table 3.1's own units.
    """
    fmu = _fmu(ENGINE_MODEL, fmus)
    result = fmu.simulate(stop_time=6.0, output_interval=0.005,
                          outputs=["manifold_pressure", "engine_speed", "air_mass_flow"])
    table = pd.DataFrame({"time": result["time"],
                          "manifold_pressure_psi": result["manifold_pressure"] / book.PSI_PA,
                          "engine_speed_rpm": result["engine_speed"] / book.RPM_RAD_S})
    a, b = engine_matrices_book_units()
    steady = -np.linalg.solve(a[1:, 1:], b[1:, 0])            # per deg of throttle
    eigenvalues = np.linalg.eigvals(a[1:, 1:])
    figures = {"steady_manifold_pressure_psi_per_deg": float(table["manifold_pressure_psi"].iloc[-1]),
               "steady_engine_speed_rpm_per_deg": float(table["engine_speed_rpm"].iloc[-1]),
               "eq3_12_manifold_pressure_psi_per_deg": float(steady[0]),
               "eq3_12_engine_speed_rpm_per_deg": float(steady[1]),
               "eq3_12_eigenvalues_per_s": [[float(l.real), float(l.imag)] for l in eigenvalues],
               "method": "fmu"}
    rows = [("Ex. 3.2 manifold pressure, 1 deg throttle step (ref: Eq. 3.12)", figures["steady_manifold_pressure_psi_per_deg"],
             figures["eq3_12_manifold_pressure_psi_per_deg"], "psi"),
            ("Ex. 3.2 engine speed, 1 deg throttle step (ref: Eq. 3.12)", figures["steady_engine_speed_rpm_per_deg"],
             figures["eq3_12_engine_speed_rpm_per_deg"], "rpm")]
    return ExampleResult("ex3_2", "Ex. 3.2: linearised six-cylinder engine, 1 deg throttle step", figures, rows,
                         {"throttle step": table},
                         note="Reference column: -A^-1 B_u of Eq. 3.12 in Table 3.1's units (lb/h, psi, rpm).")


EXAMPLES = (example_4_1, problem_4_1, example_4_3, example_4_5, example_4_6, example_4_8, example_4_9, example_3_2)


def run_examples(fmus: Mapping[str, str] | None = None) -> list[ExampleResult]:
    """Every worked example, in the book's order of Chapter 4 then Chapter 3."""
    return [example(fmus=fmus) for example in EXAMPLES]
