"""The friction ellipse (issue 18): the grip rule, its numba copy, and QSS laps against
independent references (closed forms, brentq on the ellipse, solve_ivp of the braking ODE).

The references write the ellipse ``(F_x / (mu_x F_z))^n + (F_y / (mu F_z))^n = 1`` out again
with their own code; they share only the Vehicle and Track objects with lapsim.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lapsim.errors import VehicleError
from lapsim.model import Track, grip_coefficients, longitudinal_grip, vehicle_from_dict, vehicle_to_dict
from lapsim.solvers.qss import qss_batch, solve_qss
from test_qss import arc_between_straights, circle, loop_with_hills, make_car, no_resistance, straight

G = 9.81


def ellipse(mu_braking, mu_traction, exponent=2.0):
    return {"friction_ellipse": {"mu_braking": mu_braking, "mu_traction": mu_traction, "exponent": exponent}}


# --------------------------------------------------------------------------- the rule itself


def test_grip_rule_is_the_circle_with_one_mu_and_the_ellipse_otherwise():
    fz, mu = 9000.0, 1.4
    fy = np.linspace(0.0, mu * fz, 9)
    np.testing.assert_allclose(longitudinal_grip(fz, fy, mu), np.sqrt((mu * fz) ** 2 - fy ** 2), rtol=1e-12,
                               atol=1e-9)
    # pure braking: mu_x F_z; all the grip used sideways: nothing left, and never negative beyond
    assert longitudinal_grip(fz, 0.0, mu, 1.1) == pytest.approx(1.1 * fz)
    assert longitudinal_grip(fz, mu * fz, mu, 1.1) == 0.0
    assert longitudinal_grip(fz, 2 * mu * fz, mu, 1.1) == 0.0
    # the ellipse at half the lateral grip, exponent 2 and 4, written out
    assert longitudinal_grip(fz, 0.5 * mu * fz, mu, 1.1) == pytest.approx(1.1 * fz * math.sqrt(0.75))
    assert longitudinal_grip(fz, 0.5 * mu * fz, mu, 1.1, 4.0) == pytest.approx(1.1 * fz * (1 - 0.5 ** 4) ** 0.25)


def test_kernel_grip_is_the_model_rule():
    """The numba copy in the kernel gives the same force as lapsim.model.longitudinal_grip."""
    from lapsim.solvers.qss import _kernel as k

    rng = np.random.default_rng(7)
    flags = np.zeros(k.N_FLAGS, dtype=np.bool_)
    flags[k.F_ELLIPSE] = True
    for _ in range(200):
        p = np.zeros(k.N_PARAMS)
        p[k.MU], p[k.MU_B], p[k.MU_T] = rng.uniform(0.8, 1.8, 3)
        p[k.ELL_N] = rng.choice([2.0, rng.uniform(1.0, 6.0)])
        fz = rng.uniform(2e3, 2e4)
        fy = rng.uniform(0.0, 1.1) * p[k.MU] * fz
        for braking, mux in ((True, p[k.MU_B]), (False, p[k.MU_T])):
            assert k.grip(p, flags, fz, fy, braking) == pytest.approx(
                longitudinal_grip(fz, fy, p[k.MU], mux, p[k.ELL_N]), rel=1e-12, abs=1e-9)


def test_vehicle_file_carries_the_ellipse_and_refuses_a_bad_exponent():
    car = make_car(effects=ellipse(1.05, 0.9, 2.5))
    again = vehicle_from_dict(vehicle_to_dict(car))
    assert grip_coefficients(again) == (1.2, 1.05, 0.9, 2.5)
    assert grip_coefficients(make_car()) == (1.2, 1.2, 1.2, 2.0)
    data = vehicle_to_dict(car)
    data["effects"]["friction_ellipse"]["exponent"] = 0.5
    with pytest.raises(VehicleError, match="friction_ellipse.exponent"):
        vehicle_from_dict(data)


# --------------------------------------------------------------------------- QSS laps


def test_neutral_ellipse_is_the_circle_on_a_full_lap():
    track = loop_with_hills()
    car = make_car(effects={"downforce": {"cl_a_m2": 0.8}, "grade": {"elevation_scale": 1.0}})
    with_neutral = car.with_params(effects={**car.effects, **ellipse(1.2, 1.2, 2.0)})
    assert solve_qss(track, with_neutral).lap_time == pytest.approx(solve_qss(track, car).lap_time, rel=1e-10)


@pytest.mark.parametrize("v0, mu_braking", [(30.0, 0.9), (45.0, 1.1)])
def test_straight_line_braking_distance_uses_the_braking_mu(v0, mu_braking):
    car = no_resistance(friction_coefficient=1.5, effects=ellipse(mu_braking, 1.5))
    length = 300.0
    table = solve_qss(straight(length, ds=0.5), car, v_start=v0, v_end=0.0).table
    s, q = table["s"].to_numpy(), table["v"].to_numpy() ** 2
    k = np.flatnonzero(q >= v0 * v0)[-1]
    s_star = s[k] + (q[k] - v0 * v0) / (q[k] - q[k + 1]) * (s[k + 1] - s[k])
    assert length - s_star == pytest.approx(v0 * v0 / (2 * mu_braking * G), rel=5e-3)


def test_standing_start_on_a_straight_is_traction_limited_by_the_traction_mu():
    """With a strong engine and a low traction mu the first metres are at mu_t g: v^2 = 2 mu_t g s."""
    strong = make_car(engine_torque_table=tuple(5 * t for t in make_car().engine_torque_table))
    car = strong.with_params(drag_coefficient=0.0, rolling_resistance_u0=0.0, rolling_resistance_u1=0.0,
                             effects=ellipse(1.2, 0.6))
    table = solve_qss(straight(60.0, ds=0.25), car).table
    s, v = table["s"].to_numpy(), table["v"].to_numpy()
    early = (s > 2.0) & (s < 20.0)
    np.testing.assert_allclose(v[early] ** 2, 2 * 0.6 * G * s[early], rtol=1e-6)


def ellipse_corner_speed(car, radius, mu_t, exponent, cl_a=0.0):
    """Largest v with (F_res / (mu_t F_z))^n + (F_y / (mu F_z))^n = 1 on a flat corner (brentq)."""
    m, g, rho = car.mass, car.gravity, car.air_density

    def f(v):
        fz = m * g + 0.5 * rho * cl_a * v * v
        fy = m * v * v / radius
        fres = (0.5 * rho * car.drag_coefficient * car.frontal_area * v * v
                + (car.rolling_resistance_u0 + car.rolling_resistance_u1 * v * v) * fz)
        return (fres / (mu_t * fz)) ** exponent + (fy / (car.friction_coefficient * fz)) ** exponent - 1.0

    return brentq(f, 0.1, 150.0, xtol=1e-12)


@pytest.mark.parametrize("mu_t, exponent, cl_a", [(0.5, 2.0, 0.0), (0.4, 3.0, 0.0), (0.6, 1.6, 1.5)])
def test_corner_speed_is_where_the_drag_uses_up_the_ellipse(mu_t, exponent, cl_a):
    effects = {**ellipse(1.0, mu_t, exponent), **({"downforce": {"cl_a_m2": cl_a}} if cl_a else {})}
    car = make_car(effects=effects)
    track, inside = arc_between_straights(60.0)
    v = solve_qss(track, car).table["v"].to_numpy()[inside]
    expected = ellipse_corner_speed(car, 60.0, mu_t, exponent, cl_a)
    assert v.max() == pytest.approx(expected, rel=1e-9)
    assert v.min() == pytest.approx(expected, rel=1e-9)
    # on a closed circle too; and a lower traction mu always means a slower corner
    assert solve_qss(circle(60.0), car).table["v"].mean() == pytest.approx(expected, rel=1e-6)
    assert expected < ellipse_corner_speed(car, 60.0, 2 * mu_t, exponent, cl_a)


def test_braking_into_a_tightening_corner_follows_the_braking_ode():
    """Curvature that rises along the braking zone (a clothoid into a hairpin): the QSS speed
    against solve_ivp of d(v^2)/ds = -2 (F_x,max(v, s) + F_res) / m from the apex backwards."""
    car = make_car(effects=ellipse(0.9, 1.0, 2.5))
    lead, spiral, arc = 300.0, 120.0, 60.0
    ds = 0.5
    s = np.arange(round((lead + spiral + arc) / ds) + 1) * ds
    kappa_end = 1.0 / 25.0
    kappa = np.clip((s - lead) / spiral, 0.0, 1.0) * kappa_end
    track = Track("clothoid", s, kappa, closed=False)
    v = solve_qss(track, car, v_start=60.0).table["v"].to_numpy()
    m, g, rho = car.mass, car.gravity, car.air_density
    cd = 0.5 * rho * car.drag_coefficient * car.frontal_area

    def dq_ds(x, y):
        q = max(y[0], 0.0)
        k = np.interp(x, s, kappa)
        fz = m * g
        fres = cd * q + (car.rolling_resistance_u0 + car.rolling_resistance_u1 * q) * fz
        fy = m * q * k
        fx = 0.9 * fz * max(1.0 - (fy / (1.2 * fz)) ** 2.5, 0.0) ** (1.0 / 2.5)
        return [2.0 * (min(fx, car.max_brake_force) + fres) / m]   # integrated towards smaller s

    apex = lead + spiral
    q_apex = ellipse_corner_speed(car, 25.0, 1.0, 2.5) ** 2
    assert v[s >= apex].max() == pytest.approx(math.sqrt(q_apex), rel=1e-6)
    # backwards in s: y(x') with x' = apex - s
    sol = solve_ivp(lambda xp, y: dq_ds(apex - xp, y), (0.0, 200.0), [q_apex], rtol=1e-10, atol=1e-8,
                    max_step=0.25, dense_output=True)
    zone = (s > apex - 150.0) & (s < apex - 1.0)
    reference = np.sqrt(sol.sol(apex - s[zone])[0])
    braking = v[zone] < reference * (1 + 1e-3)      # where the car is on the braking curve
    assert braking.sum() > 100
    np.testing.assert_allclose(v[zone][braking], reference[braking], rtol=5e-4)


def test_batch_over_ellipse_parameters_equals_single_laps():
    track = loop_with_hills()
    car = make_car(effects={**ellipse(1.0, 0.8, 2.0), "downforce": {"cl_a_m2": 0.6}})
    rng = np.random.default_rng(11)
    n = 12
    params = {"friction_ellipse.mu_braking": rng.uniform(0.8, 1.3, n),
              "friction_ellipse.mu_traction": rng.uniform(0.5, 1.2, n),
              "friction_ellipse.exponent": rng.uniform(1.5, 4.0, n),
              "friction_coefficient": rng.uniform(1.0, 1.5, n)}
    batch = qss_batch(track, car, params).lap_time
    singles = [solve_qss(track, car.with_params(friction_coefficient=params["friction_coefficient"][i], effects={
        **car.effects, **ellipse(params["friction_ellipse.mu_braking"][i], params["friction_ellipse.mu_traction"][i],
                                 params["friction_ellipse.exponent"][i])})).lap_time for i in range(n)]
    np.testing.assert_allclose(batch, singles, rtol=1e-10)
    # less braking grip, a slower lap
    low = qss_batch(track, car, {"friction_ellipse.mu_braking": [0.8, 1.2]}).lap_time
    assert low[0] > low[1]


def test_a_driver_using_less_grip_uses_less_in_every_direction():
    """synth's lap-to-lap grip use scales the ellipse's braking and traction mu with the lateral one."""
    from lapsim.model import EXAMPLE_VEHICLE, load_vehicle, with_grip_scaled

    car = load_vehicle(EXAMPLE_VEHICLE)
    ellipse = car.with_params(effects={"friction_ellipse": {"mu_braking": 0.9, "mu_traction": 1.1, "exponent": 1.7}})
    scaled = grip_coefficients(with_grip_scaled(ellipse, 0.95))
    assert scaled == pytest.approx((0.95 * car.friction_coefficient, 0.95 * 0.9, 0.95 * 1.1, 1.7))
    plain = with_grip_scaled(car, 0.95)
    assert plain.effects == {} and plain.friction_coefficient == pytest.approx(0.95 * car.friction_coefficient)
