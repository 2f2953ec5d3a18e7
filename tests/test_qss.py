"""lapsim.solvers.qss._solver against independent references: closed forms, scipy solve_ivp and brentq.

The references below re-derive the physics from the paper (Eqs. 1-11) and the textbook
(Eqs. 4.7-4.8, 4.15, 4.17, 4.21) with their own code; they share nothing with qss but the
Vehicle and Track objects.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lapsim.errors import LapsimError
from lapsim.solvers.qss import BatchResult, LapResult, qss_batch, solve_qss
from lapsim.model import DOWNSHIFT_MARGIN, EXAMPLE_TRACK, Track, load_track
from lapsim.model import EXAMPLE_VEHICLE, Chassis, Vehicle, load_vehicle

RPM = 2.0 * math.pi / 60.0
G = 9.81


def make_car(**changes) -> Vehicle:
    """A FWD touring car like the paper's (values independent of the bundled file)."""
    data = dict(
        name="test car", mass=1150.0, drive="FWD", drag_coefficient=0.40, frontal_area=2.0,
        air_density=1.2, friction_coefficient=1.2, wheel_radius=0.30, rolling_resistance_u0=0.015,
        rolling_resistance_u1=7e-6, driveline_efficiency=0.80, final_drive_ratio=4.2,
        gear_ratios=(3.0, 2.1, 1.62, 1.3, 1.08, 0.92),
        engine_speed_table=tuple(w * RPM for w in (1000, 2000, 3000, 4000, 5000, 6000, 7000, 7500)),
        engine_torque_table=(140.0, 175.0, 200.0, 218.0, 230.0, 222.0, 198.0, 180.0),
        rev_limit=7500 * RPM, shift_speed=7200 * RPM, max_brake_force=30000.0,
        chassis=Chassis(cg_height=0.45, wheelbase=2.7, front_weight_fraction=0.6),
    )
    data.update(changes)
    return Vehicle(**data)


def no_resistance(**changes) -> Vehicle:
    return make_car(drag_coefficient=0.0, rolling_resistance_u0=0.0, rolling_resistance_u1=0.0, **changes)


def circle(radius: float, ds: float = 1.0) -> Track:
    n = round(2 * math.pi * radius / ds)
    s = np.arange(n) * (2 * math.pi * radius / n)
    return Track("circle", s, np.full(n, 1.0 / radius))


def straight(length: float, ds: float = 1.0, grade: float = 0.0) -> Track:
    s = np.arange(round(length / ds) + 1) * ds
    return Track("straight", s, np.zeros_like(s), elevation=grade * s, closed=False)


def arc_between_straights(radius: float, arc: float = 150.0, lead: float = 300.0) -> tuple[Track, np.ndarray]:
    """Open track: straight, constant-radius arc, straight (no smoothing); and the arc's mask."""
    n = round(2 * lead + arc) + 1
    s = np.arange(n, dtype=float)
    inside = (s >= lead) & (s <= lead + arc)
    return Track("arc", s, np.where(inside, 1.0 / radius, 0.0), closed=False), inside


def loop_with_hills() -> Track:
    """Closed loop (two half circles joined by straights) with a smooth hill, 1 m grid."""
    r, l_str = 80.0, 500.0
    lengths = [l_str, math.pi * r, l_str, math.pi * r]
    total = sum(lengths)
    n = round(total)
    s = np.arange(n) * (total / n)
    k = np.zeros(n)
    edges = np.cumsum([0.0] + lengths)
    for a, b, curv in zip(edges[:-1], edges[1:], [0, 1 / r, 0, 1 / r]):
        k[(s >= a) & (s < b)] = curv
    k = np.convolve(np.concatenate([k[-15:], k, k[:15]]), np.ones(31) / 31, mode="same")[15:-15]
    elevation = 12.0 * np.sin(2 * math.pi * s / total) + 3.0 * np.sin(6 * math.pi * s / total)
    return Track("hills", s, k, elevation=elevation, closed=True)


# --------------------------------------------------------------------------- references


def engine_force(car: Vehicle, v: float, torque_scale: float = 1.0) -> tuple[float, int]:
    """max over gears of eta T(w_e) i_g i_f / R; a gear over its limit gives nothing: the
    shift speed for every gear but the top one (the FMU driver shifts there), the rev limit
    for top gear."""
    best, gear = 0.0, len(car.gear_ratios) - 1
    for g, ig in enumerate(car.gear_ratios):
        we = v * ig * car.final_drive_ratio / car.wheel_radius
        limit = car.rev_limit if g == len(car.gear_ratios) - 1 else min(car.shift_speed, car.rev_limit)
        if we > limit:
            continue
        torque = np.interp(we, car.engine_speed_table, car.engine_torque_table) * torque_scale
        f = car.driveline_efficiency * torque * ig * car.final_drive_ratio / car.wheel_radius
        if f > best:
            best, gear = f, g
    return best, gear


def wot_reference(car: Vehicle, v0: float, length: float, *, grade=0.0, wind=0.0, torque_scale=1.0,
                  engine_inertia=0.0, wheel_inertia=0.0):
    """solve_ivp of dv/dx = a(v)/v for a straight at full throttle (q = v^2 form from standstill)."""
    m, g = car.mass, car.gravity
    theta = math.atan(grade)

    def accel(v):
        fe, gear = engine_force(car, v, torque_scale)
        fz = m * g * math.cos(theta)
        fx = min(fe, car.friction_coefficient * fz)
        vr = v + wind
        drag = 0.5 * car.air_density * car.drag_coefficient * car.frontal_area * vr * abs(vr)
        roll = (car.rolling_resistance_u0 + car.rolling_resistance_u1 * v * v) * fz
        ratio = car.gear_ratios[gear] * car.final_drive_ratio
        m_eff = m + (wheel_inertia + engine_inertia * ratio**2) / car.wheel_radius**2  # textbook Eq. 4.17
        return (fx - drag - roll - m * g * math.sin(theta)) / m_eff

    if v0 > 0:
        sol = solve_ivp(lambda x, y: [accel(y[0]) / y[0]], (0, length), [v0], max_step=0.25,
                        rtol=1e-10, atol=1e-10, dense_output=True)
        return lambda x: sol.sol(x)[0]
    sol = solve_ivp(lambda x, y: [2.0 * accel(math.sqrt(max(y[0], 0.0)))], (0, length), [0.0],
                    max_step=0.25, rtol=1e-10, atol=1e-10, dense_output=True)
    return lambda x: np.sqrt(np.maximum(sol.sol(x)[0], 0.0))


def corner_speed(car: Vehicle, radius: float, cl_a: float = 0.0, c_alpha: float = math.inf) -> float:
    """Largest v with F_y^2 + F_res^2 = F_max^2 on a flat corner (brentq)."""
    m, g, rho = car.mass, car.gravity, car.air_density

    def f(v):
        fz = m * g + 0.5 * rho * cl_a * v * v
        fy = m * v * v / radius
        fres = (0.5 * rho * car.drag_coefficient * car.frontal_area * v * v
                + (car.rolling_resistance_u0 + car.rolling_resistance_u1 * v * v) * fz + fy * fy / c_alpha)
        return fy * fy + fres * fres - (car.friction_coefficient * fz) ** 2

    return brentq(f, 0.1, 200.0, xtol=1e-12)


# --------------------------------------------------------------------------- the paper's closed forms


@pytest.mark.parametrize("radius, mu", [(100.0, 1.2), (40.0, 0.9), (250.0, 1.1)])
def test_circle_lap_time_is_two_pi_r_over_sqrt_g_mu_r(radius, mu):
    car = no_resistance(friction_coefficient=mu)
    result = solve_qss(circle(radius), car)
    expected = 2 * math.pi * radius / math.sqrt(G * mu * radius)       # paper Eq. 8
    assert result.lap_time == pytest.approx(expected, rel=1e-3)
    v = result.table["v"].to_numpy()
    assert np.ptp(v) < 1e-9 * v.mean()


def test_circle_with_drag_is_friction_circle_consistent():
    """Drag and rolling resistance need longitudinal grip: the corner speed drops (brentq)."""
    car = make_car()
    radius = 100.0
    result = solve_qss(circle(radius), car)
    v = corner_speed(car, radius)
    assert v < math.sqrt(G * 1.2 * radius)
    assert result.lap_time == pytest.approx(2 * math.pi * radius / v, rel=1e-6)


def test_downforce_raises_apex_speed_per_closed_form():
    radius, cl_a = 60.0, 1.5
    car = no_resistance(effects={"downforce": {"cl_a_m2": cl_a}})
    m, mu = car.mass, car.friction_coefficient
    v2 = mu * m * G / (m / radius - mu * 0.5 * car.air_density * cl_a)
    result = solve_qss(circle(radius), car)
    assert result.table["v"].mean() == pytest.approx(math.sqrt(v2), rel=1e-3)
    plain = solve_qss(circle(radius), no_resistance())
    assert result.table["v"].mean() > plain.table["v"].mean() * 1.02


@pytest.mark.parametrize("radius, cl_a, drag", [(100.0, 0.0, True), (60.0, 2.0, False), (60.0, 1.2, True)])
def test_corner_entry_is_the_drag_compensated_limit(radius, cl_a, drag):
    """A corner is entered at, and never exceeds, the friction-circle speed with F_res (brentq).

    (On a closed circle the forward pass would settle there anyway; a corner between
    straights shows whether the braking pass aims at the right apex speed.)
    """
    effects = {"downforce": {"cl_a_m2": cl_a}} if cl_a else {}
    car = make_car(effects=effects) if drag else make_car(drag_coefficient=0.0, effects=effects)
    track, inside = arc_between_straights(radius)
    v = solve_qss(track, car).table["v"].to_numpy()[inside]
    expected = corner_speed(car, radius, cl_a=cl_a)
    assert v.max() == pytest.approx(expected, rel=1e-9)
    assert v.min() == pytest.approx(expected, rel=1e-9)
    assert expected < math.sqrt(car.friction_coefficient * G * car.mass
                                / (car.mass / radius - car.friction_coefficient * 0.6 * cl_a)) * (1 - 2e-5)


def test_cornering_drag_lowers_corner_speed_per_friction_circle():
    radius, c_alpha = 50.0, 40000.0
    car = no_resistance(effects={"cornering_drag": {"cornering_stiffness_n_per_rad": c_alpha}})
    track, inside = arc_between_straights(radius)
    v = solve_qss(track, car).table["v"].to_numpy()[inside]
    expected = corner_speed(car, radius, c_alpha=c_alpha)
    assert v.max() == pytest.approx(expected, rel=1e-9)
    assert solve_qss(circle(radius), car).table["v"].mean() == pytest.approx(expected, rel=1e-6)
    assert expected < 0.99 * math.sqrt(G * 1.2 * radius)


@pytest.mark.parametrize("v0, mu", [(30.0, 1.0), (45.0, 1.3)])
def test_straight_line_braking_distance(v0, mu):
    """Resistances off: stopping distance v0^2 / (2 mu g) (textbook Eq. 4.15 with F = mu m g)."""
    car = no_resistance(friction_coefficient=mu)
    length = 300.0
    track = straight(length, ds=0.5)
    table = solve_qss(track, car, v_start=v0, v_end=0.0).table
    s, q = table["s"].to_numpy(), table["v"].to_numpy() ** 2
    assert q[-1] == pytest.approx(0.0, abs=1e-9)
    k = np.flatnonzero(q >= v0 * v0)[-1]          # last point at or above v0 before the stop
    s_star = s[k] + (q[k] - v0 * v0) / (q[k] - q[k + 1]) * (s[k + 1] - s[k])
    assert length - s_star == pytest.approx(v0 * v0 / (2 * mu * G), rel=5e-3)


def test_braking_limited_by_max_brake_force():
    mu, v0 = 1.2, 35.0
    car = no_resistance(friction_coefficient=mu, max_brake_force=0.5 * mu * 1150.0 * G)
    table = solve_qss(straight(400.0), car, v_start=v0, v_end=0.0).table
    s, q = table["s"].to_numpy(), table["v"].to_numpy() ** 2
    k = np.flatnonzero(q >= v0 * v0)[-1]
    s_star = s[k] + (q[k] - v0 * v0) / (q[k] - q[k + 1]) * (s[k + 1] - s[k])
    assert 400.0 - s_star == pytest.approx(1150.0 * v0 * v0 / (2 * car.max_brake_force), rel=5e-3)
    assert table["brake_force"].max() == pytest.approx(car.max_brake_force, rel=1e-6)


# --------------------------------------------------------------------------- WOT against solve_ivp


@pytest.mark.parametrize("v0", [0.0, 5.0, 20.0])
def test_wot_straight_matches_solve_ivp(v0):
    car = make_car()
    length = 1500.0
    table = solve_qss(straight(length), car, v_start=v0).table
    ref = wot_reference(car, v0, length)
    s = table["s"].to_numpy()
    keep = s >= 2.0
    err = table["v"].to_numpy()[keep] / ref(s[keep]) - 1.0
    assert np.max(np.abs(err)) < 5e-3
    assert table["throttle"].to_numpy()[:-1].min() == pytest.approx(1.0)


def test_grade_uphill_straight_is_slower_than_flat_and_matches_solve_ivp():
    car = make_car(effects={"grade": {"elevation_scale": 1.0}})
    times = {g: solve_qss(straight(1000.0, grade=g), car, v_start=10.0).lap_time for g in (-0.04, 0.0, 0.04)}
    assert times[0.04] > times[0.0] * 1.02 > times[-0.04] * 1.02
    table = solve_qss(straight(1000.0, grade=0.04), car, v_start=10.0).table
    ref = wot_reference(car, 10.0, 1000.0, grade=0.04)
    s = table["s"].to_numpy()
    assert np.max(np.abs(table["v"].to_numpy() / ref(s) - 1.0)) < 5e-3
    # elevation_scale = 0 switches the hill off
    flat = make_car(effects={"grade": {"elevation_scale": 0.0}})
    assert solve_qss(straight(1000.0, grade=0.04), flat, v_start=10.0).lap_time == pytest.approx(times[0.0], rel=1e-12)


def test_rotating_inertia_slows_acceleration_by_the_mass_factor():
    ie, iw = 0.25, 4.0
    car = make_car(effects={"rotating_inertia": {"engine_inertia_kg_m2": ie, "wheel_inertia_kg_m2": iw}})
    table = solve_qss(straight(1200.0), car, v_start=3.0).table
    ref = wot_reference(car, 3.0, 1200.0, engine_inertia=ie, wheel_inertia=iw)
    s = table["s"].to_numpy()
    assert np.max(np.abs(table["v"].to_numpy() / ref(s) - 1.0)) < 5e-3
    plain = solve_qss(straight(1200.0), make_car(), v_start=3.0)
    assert solve_qss(straight(1200.0), car, v_start=3.0).lap_time > plain.lap_time * 1.005
    # in first gear the mass factor is large: the speed gap at 20 m is clear
    assert table["v"].to_numpy()[20] < plain.table["v"].to_numpy()[20] * 0.97


@pytest.mark.parametrize("wind, direction", [(8.0, 0.0), (8.0, 180.0)])
def test_wind_on_a_straight_matches_solve_ivp(wind, direction):
    car = make_car(effects={"wind": {"speed_m_s": wind, "direction_deg": direction}})
    table = solve_qss(straight(1500.0), car, v_start=10.0).table
    u = wind * math.cos(0.0 - math.radians(direction))      # heading 0 along the straight
    ref = wot_reference(car, 10.0, 1500.0, wind=u)
    s = table["s"].to_numpy()
    assert np.max(np.abs(table["v"].to_numpy() / ref(s) - 1.0)) < 5e-3


def test_power_loss_matches_solve_ivp():
    car = make_car(effects={"power_loss": {"torque_scale": 0.85}})
    table = solve_qss(straight(1500.0), car, v_start=10.0).table
    ref = wot_reference(car, 10.0, 1500.0, torque_scale=0.85)
    s = table["s"].to_numpy()
    assert np.max(np.abs(table["v"].to_numpy() / ref(s) - 1.0)) < 5e-3


@pytest.mark.parametrize("drive, fraction", [("FWD", 0.6), ("RWD", 0.55), ("AWD", 0.6)])
def test_traction_limit_with_load_transfer_closed_form(drive, fraction):
    """Tyre-limited launch: a = mu g x_f / (1 + mu h/L) (FWD), mu g (1-x_f) / (1 - mu h/L) (RWD)."""
    h, wheelbase, mu = 0.5, 2.6, 1.1
    car = no_resistance(
        drive=drive, friction_coefficient=mu, engine_torque_table=tuple(6 * t for t in make_car().engine_torque_table),
        chassis=Chassis(cg_height=0.45, wheelbase=wheelbase, front_weight_fraction=fraction),
        effects={"traction_limit": {"cg_height_m": h}})
    expected = {"FWD": mu * G * fraction / (1 + mu * h / wheelbase),
                "RWD": mu * G * (1 - fraction) / (1 - mu * h / wheelbase),
                "AWD": mu * G}[drive]
    table = solve_qss(straight(200.0), car).table
    v20 = table["v"].to_numpy()[20]
    assert v20 == pytest.approx(math.sqrt(2 * expected * 20.0), rel=5e-3)


def test_shift_time_coasts_after_each_upshift():
    ts = 0.3
    car = make_car(effects={"shift_time": {"shift_time_s": ts}})
    table = solve_qss(straight(1500.0), car, v_start=5.0).table
    base = solve_qss(straight(1500.0), make_car(), v_start=5.0)
    gear = table["gear"].to_numpy()
    ups = np.flatnonzero(np.diff(gear) > 0) + 1
    assert len(ups) >= 3
    assert solve_qss(straight(1500.0), car, v_start=5.0).lap_time > base.lap_time + 0.5 * ts
    v, ax = table["v"].to_numpy(), table["a_x"].to_numpy()
    for i in ups[:3]:
        coast = int(v[i] * ts) - 1                    # whole metres inside the shift
        assert np.all(ax[i:i + coast] < 0.0)          # engine off: drag and rolling decelerate the car
        assert ax[i + coast + 3] > 0.0                # and then it pulls again
    zero = make_car(effects={"shift_time": {"shift_time_s": 0.0}})
    assert solve_qss(straight(1500.0), zero, v_start=5.0).lap_time == pytest.approx(base.lap_time, rel=1e-12)


def test_shift_time_downshifts_with_the_powertrain_rules_margin():
    """A corner held just under 1st gear's upshift speed is taken in 2nd (no shift down and
    up again: with shift_time each pair would cost a shift); DOWNSHIFT_MARGIN slower, in 1st."""
    car = make_car(effects={"shift_time": {"shift_time_s": 0.3}})
    v_up = 7200 * RPM * 0.30 / (3.0 * 4.2)                # 1st gear's upshift road speed
    for fraction, gear_at_apex in [(1.0 - 0.5 * DOWNSHIFT_MARGIN, 2), (1.0 - 2.0 * DOWNSHIFT_MARGIN, 1)]:
        radius = (fraction * v_up) ** 2 / (1.2 * car.gravity)
        track, inside = arc_between_straights(radius)
        table = solve_qss(track, car, v_start=30.0).table
        v_apex = table["v"].to_numpy()[inside]
        # the corner speed sits where intended: under the upshift speed, on the chosen side of the margin
        assert np.all(v_apex < v_up)
        assert np.all((v_apex < (1.0 - DOWNSHIFT_MARGIN) * v_up) == (gear_at_apex == 1))
        # (the engaged gear is recorded one step late: the arc from its second metre)
        assert set(table["gear"].to_numpy()[inside][1:]) == {gear_at_apex}


# --------------------------------------------------------------------------- laps, batches, consistency


@pytest.fixture(scope="module")
def example():
    return load_track(EXAMPLE_TRACK), load_vehicle(EXAMPLE_VEHICLE)


def test_example_lap_is_periodic_and_plausible(example):
    track, car = example
    result = solve_qss(track, car)
    assert isinstance(result, LapResult) and result.method == "qss"
    assert 80.0 < result.lap_time < 150.0
    v = result.table["v"].to_numpy()
    assert abs(v[0] - v[-1]) <= np.max(np.abs(np.diff(v))) + 1e-9
    # the same lap started elsewhere on the loop: the same speeds (the start speed is consistent)
    for shift in (track.s.size // 3, 1777):
        rotated = Track("rotated", track.s, np.roll(track.curvature, -shift))
        other = solve_qss(rotated, car)
        assert other.lap_time == pytest.approx(result.lap_time, rel=1e-9)
        assert np.max(np.abs(other.table["v"].to_numpy() - np.roll(v, -shift))) < 1e-9


def test_table_columns_and_consistency(example):
    track, car = example
    result = solve_qss(track, car)
    table = result.table
    assert list(table.columns) == ["t", "s", "v", "a_x", "a_y", "gear", "engine_speed", "throttle", "brake_force"]
    v = table["v"].to_numpy()
    t = table["t"].to_numpy()
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert t[-1] + 2 * track.ds / (v[-1] + v[0]) == pytest.approx(result.lap_time, rel=1e-12)
    assert np.allclose(table["a_y"], v**2 * track.curvature)
    assert np.allclose(table["s"], track.s)
    assert table["gear"].between(1, len(car.gear_ratios)).all()
    assert (table["engine_speed"] <= car.rev_limit * (1 + 1e-9)).all()
    assert table["throttle"].between(0, 1).all() and (table["brake_force"] >= 0).all()
    assert (table["throttle"] == 1).mean() > 0.3 and (table["brake_force"] > 0).mean() > 0.05
    # lateral acceleration never beats the grip
    assert np.max(np.abs(table["a_y"])) <= car.friction_coefficient * car.gravity * (1 + 1e-9)
    assert qss_batch(track, car).lap_time[0] == result.lap_time


def test_batch_equals_loop_of_single_runs(example):
    track, car = example
    rng = np.random.default_rng(7)
    n = 40                                   # above the plain-float threshold: the vectorised kernel
    params = {
        "friction_coefficient": rng.uniform(1.0, 1.3, n),
        "drag_coefficient": rng.uniform(0.3, 0.5, n),
        "driveline_efficiency": rng.uniform(0.7, 0.95, n),
        "mass": rng.uniform(1050, 1250, n),
        "wheel_radius": rng.uniform(0.29, 0.31, n),
        "final_drive_ratio": rng.uniform(3.9, 4.5, n),
        "max_brake_force": rng.uniform(9000, 16000, n),
        "rolling_resistance_u1": rng.uniform(0, 2e-5, n),
        "rolling_resistance_u0": 0.015,     # a scalar is broadcast
    }
    batch = qss_batch(track, car, params, return_speed=True)
    assert isinstance(batch, BatchResult) and batch.lap_time.shape == (n,)
    assert batch.speed.shape == (n, track.s.size)
    for i in range(n):
        one = {k: (v[i] if np.ndim(v) else v) for k, v in params.items()}
        single = qss_batch(track, car, one, return_speed=True)
        assert single.lap_time[0] == pytest.approx(batch.lap_time[i], rel=1e-12)
        assert np.allclose(single.speed[0], batch.speed[i], rtol=1e-12, atol=0)
    assert qss_batch(track, car, params).speed is None
    # two processes give the same answer as one
    assert np.array_equal(qss_batch(track, car, params, workers=2).lap_time, batch.lap_time)


def test_batch_equals_loop_with_every_effect_on():
    track = loop_with_hills()
    car = make_car(effects={
        "downforce": {"cl_a_m2": 0.8},
        "cornering_drag": {"cornering_stiffness_n_per_rad": 90000.0},
        "grade": {"elevation_scale": 1.0},
        "rotating_inertia": {"engine_inertia_kg_m2": 0.2, "wheel_inertia_kg_m2": 3.0},
        "wind": {"speed_m_s": 4.0, "direction_deg": 30.0},
        "traction_limit": {"cg_height_m": 0.5},
        "shift_time": {"shift_time_s": 0.1},
        "power_loss": {"torque_scale": 0.95},
    })
    rng = np.random.default_rng(3)
    n = 30
    params = {
        "friction_coefficient": rng.uniform(1.0, 1.3, n),
        "downforce.cl_a_m2": rng.uniform(0.0, 1.5, n),
        "wind.speed_m_s": rng.uniform(0.0, 6.0, n),
        "wind.direction_deg": rng.uniform(0.0, 360.0, n),
        "grade.elevation_scale": rng.uniform(0.5, 1.5, n),
        "shift_time.shift_time_s": rng.uniform(0.0, 0.3, n),
        "traction_limit.cg_height_m": rng.uniform(0.4, 0.6, n),
        "mass": rng.uniform(1100, 1200, n),
    }
    batch = qss_batch(track, car, params)
    singles = [qss_batch(track, car, {k: v[i] for k, v in params.items()}).lap_time[0] for i in range(n)]
    np.testing.assert_allclose(batch.lap_time, singles, rtol=1e-10)
    # each effect matters on this loop, in the expected direction (the traction limit does not:
    # this car never needs first gear here; it has its own test)
    full = solve_qss(track, car).lap_time
    for key, faster_without in [("downforce", False), ("cornering_drag", True), ("rotating_inertia", True),
                                ("shift_time", True), ("power_loss", True), ("wind", True),
                                ("grade", True)]:
        effects = {k: v for k, v in car.effects.items() if k != key}
        without = solve_qss(track, car.with_params(effects=effects)).lap_time
        assert (without < full) == faster_without, key


@pytest.mark.slow
def test_a_few_rev_limits_in_one_batch(example):
    track, car = example
    revs = np.repeat(np.array([6600, 6900, 7200, 7500]) * RPM, 8)     # one force table each
    batch = qss_batch(track, car, {"rev_limit": revs, "shift_speed": revs, "final_drive_ratio": 4.0})
    singles = [qss_batch(track, car, {"rev_limit": r, "shift_speed": r, "final_drive_ratio": 4.0}).lap_time[0]
               for r in revs]
    np.testing.assert_allclose(batch.lap_time, singles, rtol=1e-12)
    assert len(set(np.round(batch.lap_time, 9))) == 4


@pytest.mark.slow
def test_many_rev_limits_in_one_batch(example):
    track, car = example
    n = 30                               # more distinct rev limits than force tables: per-gear path
    revs = np.linspace(6800, 7500, n) * RPM
    batch = qss_batch(track, car, {"rev_limit": revs, "shift_speed": revs})
    singles = [qss_batch(track, car, {"rev_limit": r, "shift_speed": r}).lap_time[0] for r in revs]
    # same physics; the rev cut of each gear is exact here but smoothed over one table cell in
    # a single run, which moves a midpoint step across it now and then: 1e-4 is that effect
    np.testing.assert_allclose(batch.lap_time, singles, rtol=1e-4)
    assert batch.lap_time[0] >= batch.lap_time[-1]


def test_effect_enabled_by_params_only(example):
    track, car = example
    base = qss_batch(track, car).lap_time[0]
    down = qss_batch(track, car, {"downforce.cl_a_m2": np.array([0.0, 1.0])}).lap_time
    assert down[0] == pytest.approx(base, rel=1e-12)
    assert down[1] < base


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("params, key", [
    ({"friction_coefficient": np.array([1.2, np.nan])}, "friction_coefficient"),
    ({"friction_coefficient": -1.0}, "friction_coefficient"),
    ({"driveline_efficiency": 0.0}, "driveline_efficiency"),
    ({"driveline_efficiency": np.array([0.8, 1.2])}, "driveline_efficiency"),
    ({"mass": np.ones(3) * 1000, "drag_coefficient": np.ones(4) * 0.4}, "drag_coefficient"),
    ({"not_a_field": 1.0}, "not_a_field"),
    ({"downforce.cl_a": 1.0}, "downforce.cl_a"),
    ({"mass": np.ones((2, 2))}, "mass"),
    ({"power_loss.torque_scale": 0.0}, "power_loss.torque_scale"),
    ({"drag_coefficient": "fast"}, "drag_coefficient"),
])
def test_bad_params_raise_one_line_lapsim_error(params, key):
    with pytest.raises(LapsimError) as info:
        qss_batch(circle(50.0), make_car(), params)
    message = str(info.value)
    assert key in message and "\n" not in message


def test_bad_boundary_speeds_and_missing_chassis():
    with pytest.raises(LapsimError, match="open tracks"):
        solve_qss(circle(50.0), make_car(), v_start=10.0)
    with pytest.raises(LapsimError, match="v_start"):
        solve_qss(straight(100.0), make_car(), v_start=-1.0)
    with pytest.raises(LapsimError, match="chassis"):
        qss_batch(circle(50.0), make_car(chassis=None), {"traction_limit.cg_height_m": 0.5})


@pytest.mark.parametrize("shift_rpm", [7200.0, 7500.0, 7490.0, 6000.0])
def test_engaged_gear_never_runs_past_shift_speed_nor_rev_limit(shift_rpm):
    """The table's gear and engine speed are the gear the kernel drove: below top gear the
    engine never passes shift_rpm, and never the rev limit in any gear."""
    car = make_car(shift_speed=shift_rpm * RPM)
    track = load_track(EXAMPLE_TRACK).resampled(1.0)
    table = solve_qss(track, car).table
    gear = table["gear"].to_numpy().astype(int)
    overall = np.asarray(car.overall_ratios) / car.wheel_radius
    engine = table["v"].to_numpy() * overall[gear - 1]
    below_top = gear < len(car.gear_ratios)
    assert below_top.any() and (~below_top).any()
    assert np.all(engine[below_top] <= car.shift_speed * (1 + 1e-9))
    assert np.all(engine <= car.rev_limit * (1 + 1e-9))
    assert np.allclose(table["engine_speed"].to_numpy(), np.maximum(engine, car.engine_speed_table[0]))
