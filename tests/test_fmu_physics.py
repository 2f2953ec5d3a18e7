"""The FMU against independent integrations of the paper's equations (Eqs. 2, 3, 9-11)."""

import fmpy
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from lapsim.build import default_fmu_path
from lapsim.solvers.fmu import CarFmu

FMU = str(default_fmu_path())

# Parameters moved away from the Modelica defaults, so the test proves they reach the model.
SPEEDS = np.linspace(110.0, 860.0, 16)
TORQUES = 150.0 + 110.0 * np.sin(np.linspace(0.2, 2.9, 16))
RATIOS = [3.2, 2.2, 1.7, 1.35, 1.12, 0.95]
PARAMS = {
    "mass": 1020.0, "drag_coefficient": 0.36, "frontal_area": 1.9, "air_density": 1.18,
    "driveline_efficiency": 0.86, "rolling_resistance_u0": 0.012, "rolling_resistance_u1": 5e-6,
    "wheel_radius": 0.31, "final_drive_ratio": 4.0, "rev_limit": 800.0, "gravity": 9.80665,
}
PARAMS.update({f"gear_ratio[{i + 1}]": r for i, r in enumerate(RATIOS)})
PARAMS.update({f"engine_speed_table[{i + 1}]": w for i, w in enumerate(SPEEDS)})
PARAMS.update({f"engine_torque_table[{i + 1}]": t for i, t in enumerate(TORQUES)})
V_STANDSTILL = 0.01  # m/s, fade-out speed of the rolling resistance and brake models
LIMITER_BAND = 5.0  # rad/s, rev limiter ramp of the engine model
SHIFT_SPEED = 700.0  # rad/s


def reference_acceleration(v, throttle, brake, gear, p=PARAMS):
    """Paper Eq. 2 with Eq. 3 thrust, Eq. 9 drag and Eqs. 10-11 rolling resistance."""
    ratio = 0.0 if gear < 0.5 else RATIOS[int(round(gear)) - 1]
    overall = ratio * p["final_drive_ratio"]
    w = v * overall / p["wheel_radius"]
    full = np.interp(w, SPEEDS, TORQUES)
    limiter = np.clip((p["rev_limit"] - w) / LIMITER_BAND, 0.0, 1.0)
    torque = throttle * full * limiter
    eta = p["driveline_efficiency"] if torque * w >= 0 else 1.0 / p["driveline_efficiency"]
    thrust = torque * overall * eta / p["wheel_radius"]
    drag = 0.5 * p["air_density"] * p["drag_coefficient"] * p["frontal_area"] * v * abs(v)
    fade = np.clip(v / V_STANDSTILL, -1.0, 1.0)
    rolling = (p["rolling_resistance_u0"] + p["rolling_resistance_u1"] * v * v) * p["mass"] * p["gravity"] * fade
    return (thrust - drag - rolling - max(brake, 0.0) * fade) / p["mass"]


def _segment(t0, t1, state, throttle, brake, gear, events=()):
    return solve_ivp(lambda t, x: [x[1], reference_acceleration(x[1], throttle, brake, gear)],
                     (t0, t1), state, method="DOP853", rtol=1e-11, atol=1e-12, max_step=0.05,
                     dense_output=True, events=list(events))


def wot_schedule(t_lift, t_brake, t_end, brake_force):
    """Upshift times found on the reference itself (engine speed reaching SHIFT_SPEED)."""
    schedule, state, t, gear = [], np.array([0.0, 0.0]), 0.0, 1
    while t < t_lift and gear <= 6:
        overall = RATIOS[gear - 1] * PARAMS["final_drive_ratio"] / PARAMS["wheel_radius"]
        reach = lambda _t, x, k=overall: x[1] * k - SHIFT_SPEED
        reach.terminal = True
        sol = _segment(t, t_lift, state, 1.0, 0.0, gear, events=[reach] if gear < 6 else [])
        schedule.append((t, 1.0, 0.0, gear))
        t, state = sol.t[-1], sol.y[:, -1]
        gear += 1
    last_gear = schedule[-1][3]
    schedule += [(t_lift, 0.0, 0.0, last_gear), (t_brake, 0.0, brake_force, last_gear)]
    return schedule


def reference_run(schedule, t_end, grid, v0=0.0):
    starts = [seg[0] for seg in schedule] + [t_end]
    state = np.array([0.0, v0])
    s, v = np.empty_like(grid), np.empty_like(grid)
    for (t0, throttle, brake, gear), t1 in zip(schedule, starts[1:]):
        sol = _segment(t0, t1, state, throttle, brake, gear)
        inside = (grid >= t0) & (grid <= t1)
        s[inside], v[inside] = sol.sol(grid[inside])
        state = sol.y[:, -1]
    return s, v


def fmpy_input(schedule, t_end):
    rows = []
    starts = [seg[0] for seg in schedule] + [t_end]
    for (t0, throttle, brake, gear), t1 in zip(schedule, starts[1:]):
        rows += [(t0, throttle, brake, gear), (t1, throttle, brake, gear)]
    return np.array(rows, dtype=[("time", float), ("throttle", float), ("brake_force", float), ("gear", float)])


T_END = 60.0
SCHEDULE = wot_schedule(t_lift=40.0, t_brake=48.0, t_end=T_END, brake_force=2000.0)
GRID = np.round(np.arange(0.0, T_END + 1e-9, 0.1), 10)


def test_schedule_is_a_real_wot_run_with_shifts():
    gears = [seg[3] for seg in SCHEDULE]
    assert max(gears) >= 5 and gears == sorted(gears)


def test_fmu_matches_scipy_through_wot_shifts_lift_and_braking():
    result = fmpy.simulate_fmu(FMU, stop_time=T_END, start_values=PARAMS, input=fmpy_input(SCHEDULE, T_END),
                               relative_tolerance=1e-8, output_interval=0.1, output=["v", "s", "engine_speed"])
    s_ref, v_ref = reference_run(SCHEDULE, T_END, result["time"])
    assert result["v"].max() > 40.0 and result["v"][-1] > 1.0  # the scenario really moves and stops braking
    assert np.max(np.abs(result["v"] - v_ref)) <= 1e-4
    assert np.max(np.abs(result["s"] - s_ref)) <= 1e-3
    assert result["engine_speed"].max() < PARAMS["rev_limit"] - LIMITER_BAND


def test_closed_loop_session_matches_scipy():
    """The controller-facing Session, switching inputs at the schedule's own times."""
    car = CarFmu(FMU)
    starts = [seg[0] for seg in SCHEDULE]
    s_ref, v_ref = reference_run(SCHEDULE, T_END, GRID)
    stops = np.union1d(GRID, starts)
    v_fmu = {}
    with car.session(PARAMS, relative_tolerance=1e-8) as session:
        for k, t in enumerate(stops):
            session.set_inputs(*SCHEDULE[np.searchsorted(starts, t, side="right") - 1][1:])
            v_fmu[t] = session.outputs()["v"]
            if k + 1 < len(stops):
                session.advance(stops[k + 1])
    assert np.max(np.abs(np.array([v_fmu[t] for t in GRID]) - v_ref)) <= 1e-4


def coast_down_closed_form(t, v0, p=PARAMS):
    """m dv/dt = -(1/2 rho Cd A + u1 m g) v^2 - u0 m g, solved exactly."""
    a = (0.5 * p["air_density"] * p["drag_coefficient"] * p["frontal_area"]
         + p["rolling_resistance_u1"] * p["mass"] * p["gravity"]) / p["mass"]
    b = p["rolling_resistance_u0"] * p["gravity"]
    theta0 = np.arctan(v0 * np.sqrt(a / b))
    phase = theta0 - np.sqrt(a * b) * t
    v = np.sqrt(b / a) * np.tan(phase)
    s = np.log(np.cos(phase) / np.cos(theta0)) / a
    return v, s, theta0 / np.sqrt(a * b)


def test_coast_down_in_neutral_matches_the_closed_form():
    v0 = 40.0
    _, _, t_stop = coast_down_closed_form(0.0, v0)
    t_end = float(np.floor(t_stop - 2.0))  # stay clear of the standstill fade-out
    inputs = np.array([(0.0, 0.0, 0.0, 0.0), (t_end, 0.0, 0.0, 0.0)],
                      dtype=[("time", float), ("throttle", float), ("brake_force", float), ("gear", float)])
    result = fmpy.simulate_fmu(FMU, stop_time=t_end, start_values=dict(PARAMS, v=v0), input=inputs,
                               relative_tolerance=1e-8, output_interval=0.5,
                               output=["v", "s", "engine_speed", "drag_force", "rolling_force"])
    v_exact, s_exact, _ = coast_down_closed_form(result["time"], v0)
    assert result["v"][-1] < 5.0
    assert np.max(np.abs(result["v"] - v_exact)) <= 1e-4
    assert np.max(np.abs(result["s"] - s_exact)) <= 1e-3
    assert np.all(result["engine_speed"] == 0.0)  # neutral: engine disconnected


@pytest.mark.parametrize("name, value", [("mass", float("nan")), ("no_such_parameter", 1.0)])
def test_bad_parameters_are_refused(name, value):
    from lapsim.errors import FmuError

    with pytest.raises(FmuError):
        CarFmu(FMU).session({name: value})


def test_extended_car_with_effects_off_is_the_base_car():
    extended = str(default_fmu_path("LapSim.Vehicles.ExtendedCar"))
    common = dict(stop_time=T_END, start_values=PARAMS, input=fmpy_input(SCHEDULE, T_END),
                  relative_tolerance=1e-8, output_interval=0.1, output=["v", "s"])
    variant = fmpy.simulate_fmu(extended, **common)
    _, v_ref = reference_run(SCHEDULE, T_END, variant["time"])
    assert np.max(np.abs(variant["v"] - v_ref)) <= 1e-4  # the same bound as the base car


def test_extended_car_effects_act_as_their_equations_say():
    """Downforce loads the tyres (more rolling resistance), grade and cornering drag resist."""
    extended = CarFmu(default_fmu_path("LapSim.Vehicles.ExtendedCar"))
    base = dict(PARAMS, rolling_resistance_u1=0.0)
    cases = {
        "downforce": (dict(base, lift_coefficient_area=2.0), {}, lambda v: 0.5 * 1.18 * 2.0 * v * v * 0.012),
        "grade": (base, {"road_grade": 0.05}, lambda v: 1020 * 9.80665 * (np.sin(0.05) - 0.012 * (1 - np.cos(0.05)))),
        "cornering": (dict(base, cornering_compliance=1e-5), {"curvature": 0.01},
                      lambda v: 1e-5 * (1020 * v * v * 0.01) ** 2),
    }
    for name, (params, inputs, extra_force) in cases.items():
        with extended.session(base, v0=30.0) as plain, extended.session(params, v0=30.0) as effect:
            for session, extra in ((plain, {}), (effect, inputs)):
                session.set_inputs(0.0, 0.0, 0.0, **extra)
            a_plain, a_effect = plain.outputs()["a_x"], effect.outputs()["a_x"]
        assert a_plain - a_effect == pytest.approx(extra_force(30.0) / 1020, rel=1e-9), name
