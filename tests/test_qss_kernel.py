"""The compiled kernel's shortcuts against their own conditions, evaluated independently.

The kernel skips work where a bound says the answer is known (the corner limit on straights
and fast bends is q_cap).  A wrong bound would make the car faster than its grip allows on
some fast bend and nothing else would show it, so each bound is checked here against the
condition it stands for, written out again in numpy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from lapsim.model import Track
from lapsim.solvers.qss import _kernel as K
from lapsim.solvers.qss import _solver
from lapsim.solvers.qss import qss_batch
from qss_cases import ALL_EFFECTS
from random_cars import random_car, random_circuit


def random_rows(rng, size):
    """Per-sample parameter rows over a wide range: mass, grip, drag, downforce and lift,
    cornering drag, rolling resistance, wind, the speed cap."""
    P = np.zeros((size, K.N_PARAMS))
    P[:, K.M] = rng.uniform(400.0, 1800.0, size)
    P[:, K.MG] = P[:, K.M] * 9.81
    P[:, K.MU] = rng.uniform(0.8, 1.8, size)
    P[:, K.CD] = rng.uniform(0.1, 0.8, size)
    P[:, K.CZ] = rng.uniform(-0.4, 2.5, size)
    P[:, K.INV_CA] = 1.0 / rng.uniform(2e4, 2e5, size)
    P[:, K.U0] = rng.uniform(0.0, 0.03, size)
    P[:, K.U1] = rng.uniform(0.0, 2e-5, size)
    P[:, K.WC] = rng.uniform(-12.0, 12.0, size)
    P[:, K.WS] = rng.uniform(-12.0, 12.0, size)
    P[:, K.QCAP] = rng.uniform(30.0, 95.0, size) ** 2
    return P


def flags_of(*on):
    flags = np.zeros(K.N_FLAGS, dtype=np.bool_)
    for f in on:
        flags[f] = True
    flags[K.F_NEWTON] = True
    return flags


def neutral_when_off(P, flags):
    """The set-up gives an effect that is off its neutral values (the kernel relies on it)."""
    if not flags[K.F_DOWN]:
        P[:, K.CZ] = 0.0
    if not flags[K.F_CDRAG]:
        P[:, K.INV_CA] = 0.0
    if not flags[K.F_WIND]:
        P[:, K.WC] = P[:, K.WS] = 0.0
    return P


def usage_at(p, flags, mk, z0, fg, wind, q):
    """F_y^2 + F_res^2 - F_max^2 at q, from the physics (not from the kernel's functions)."""
    v = math.sqrt(q)
    fy = mk * q
    fz = z0 + (p[K.CZ] * q if flags[K.F_DOWN] else 0.0)
    vr = v + (wind if flags[K.F_WIND] else 0.0)
    fres = (p[K.CD] * vr * abs(vr) + (p[K.U0] + p[K.U1] * q) * fz + fg
            + (p[K.INV_CA] * fy * fy if flags[K.F_CDRAG] else 0.0))
    return fy * fy + fres * fres - (p[K.MU] * fz) ** 2


EFFECT_SETS = [
    (K.F_DOWN,), (K.F_CDRAG,), (K.F_WIND,), (K.F_DOWN, K.F_CDRAG, K.F_WIND),
    (K.F_GRADE, K.F_DOWN, K.F_CDRAG, K.F_WIND),
]


@pytest.mark.parametrize("on", EFFECT_SETS)
def test_straight_bound_only_where_q_cap_is_within_the_grip(on):
    """Below the bound's m |kappa|, q_cap is within the friction circle at every point the
    lap can have (its grade, its wind and its load drawn within the lap's ranges); and the
    bound is not empty where most of a lap's points could use it."""
    rng = np.random.default_rng(sum(on) + 7)
    flags = flags_of(*on)
    used = 0
    for p in neutral_when_off(random_rows(rng, 300), flags):
        if flags[K.F_GRADE]:
            t = rng.uniform(-0.12, 0.12, 50)
            z0 = p[K.MG] / np.sqrt(1 + t * t)
            fg = p[K.MG] * t / np.sqrt(1 + t * t)
        else:
            z0, fg = np.full(50, p[K.MG]), np.zeros(50)
        heading = rng.uniform(0, 2 * np.pi, 50)
        wind = p[K.WC] * np.cos(heading) + p[K.WS] * np.sin(heading)
        bound = K.straight_mk(p, flags, z0.min(), z0.max(), fg.min(), fg.max(), math.hypot(p[K.WC], p[K.WS]))
        if bound < 0:
            continue
        used += 1
        for i in range(50):
            for mk in (bound, bound * rng.uniform(0, 1)):
                assert usage_at(p, flags, mk, z0[i], fg[i], wind[i], p[K.QCAP]) <= 1e-9 * (p[K.MU] * z0[i]) ** 2
    assert used > 100


@pytest.mark.parametrize("on", EFFECT_SETS)
def test_corner_limit_is_the_root_of_the_grip_condition(on):
    """The corner-limit Newton (with its last-step rule) lands on brentq's root to 1e-10,
    or on q_cap when q_cap is within the grip, or on the floor when the car cannot stand."""
    rng = np.random.default_rng(sum(on) + 11)
    flags = flags_of(*on)
    for p in neutral_when_off(random_rows(rng, 200), flags):
        for _ in range(10):
            mk = p[K.M] / rng.uniform(8.0, 600.0)
            fg = p[K.MG] * rng.uniform(-0.1, 0.1) if flags[K.F_GRADE] else 0.0
            z0 = math.sqrt(p[K.MG] ** 2 - fg * fg)
            wind = rng.uniform(-1, 1) * math.hypot(p[K.WC], p[K.WS])
            got = K.corner_limit(p, flags, mk, z0, fg, wind)
            f = lambda q: usage_at(p, flags, mk, z0, fg, wind, q)   # noqa: E731
            if f(p[K.QCAP]) <= 0:
                assert got == pytest.approx(p[K.QCAP], rel=1e-12)
                continue
            if f(1e-8) >= 0:
                assert got == K.Q_FLOOR
                continue
            root = brentq(f, 1e-8, p[K.QCAP], xtol=1e-14, rtol=1e-15)
            assert got == pytest.approx(root, rel=1e-10)


# seeds of tests/random_cars.py whose laps moved by 1e-4 to 1.7e-3 for a change of mu in its
# twelfth digit, before the acceleration step knew the middle of a step could be over the
# tyres' limit (a car held at its limit then chattered below it once rounding put it under);
# of 60 seeds, 8 did so then and none does now (seed 56 moves by 3e-5, then as now: a
# shift_time coast at the car's top speed, where one step more or less in a gear is an event)
ROUNDOFF_SEEDS = (14, 17, 22, 33, 35, 39, 40, 42)


@pytest.mark.parametrize("seed", ROUNDOFF_SEEDS)
def test_lap_time_does_not_amplify_rounding(seed):
    """A relative change of 1e-12 in mu moves the lap time by less than 1e-9 (random cars,
    circuits with 12-20 m hairpins, random effects, 1-5 m grids): what least squares on these
    laps needs, and what a chatter at the corner limit breaks."""
    rng = np.random.default_rng(1000 + seed)
    ds = [1.0, 5.0, 2.0][seed % 3]
    base = random_circuit(seed, ds)
    track = Track(base.name, base.s, base.curvature, x=base.x, y=base.y, closed=True,
                  elevation=rng.uniform(0, 6) * np.sin(2 * np.pi * base.s / base.length))
    effects = {k: v for k, v in ALL_EFFECTS.items() if rng.uniform() < 0.5}
    car = random_car(seed).with_params(effects=effects)
    n = 20
    mu = rng.uniform(0.8, 1.7, n)
    params = {"drag_coefficient": np.tile(rng.uniform(0.25, 0.5, n), 2),
              "friction_coefficient": np.concatenate([mu, mu * (1 + 1e-12)])}
    t = qss_batch(track, car, params).lap_time
    assert np.max(np.abs(t[n:] / t[:n] - 1)) < 1e-9


def test_a_car_with_no_effect_runs_its_own_compiled_copy_with_the_same_laps():
    """With no effect on, the kernels take flags=None and are compiled once more with every
    effect's branch a constant False (``_forces.effect_on``); an explicit all-False flags array
    runs the generic copy.  The two give the same laps (a None branch that switched an effect
    on, or left one out that the generic copy takes, would show here)."""
    car = random_car(4)
    track = random_circuit(4, 2.0)
    n = 9
    params = {"friction_coefficient": np.linspace(0.9, 1.6, n), "drag_coefficient": np.linspace(0.25, 0.45, n),
              "driveline_efficiency": np.linspace(0.7, 0.95, n)}
    tr, _, values, on = _solver._prepare(track, car, params, None, None)
    su = _solver._Setup(tr, car, values, on)
    P, flags, arrays = _solver._kernel_inputs(su)
    assert flags is None
    laps = {}
    for name, fl in (("none", None), ("zeros", np.zeros(K.N_FLAGS, dtype=np.bool_))):
        times, speed = np.empty(n), np.empty((n, su.n))
        K.batch_serial(P, fl, *arrays, 0.0, -1.0, times, speed, True)
        laps[name] = times, speed
    np.testing.assert_allclose(laps["none"][0], laps["zeros"][0], rtol=1e-13)
    np.testing.assert_allclose(laps["none"][1], laps["zeros"][1], rtol=1e-12)
    assert np.ptp(laps["none"][0]) > 1.0          # the samples differ: each row was used
