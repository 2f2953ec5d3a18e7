"""lapsim.powertrain: the one full-load force, limiter and gear rule, against hand numbers."""

import math
import warnings

import numpy as np
import pytest

from lapsim.model import _powertrain as pt
from lapsim.build import default_fmu_path
from lapsim.model import Vehicle

RPM = math.pi / 30.0


def car(**changes) -> Vehicle:
    data = dict(
        name="pt car", mass=1000.0, drive="RWD", drag_coefficient=0.4, frontal_area=2.0, air_density=1.2,
        friction_coefficient=1.2, wheel_radius=0.3, rolling_resistance_u0=0.015, rolling_resistance_u1=7e-6,
        driveline_efficiency=0.9, final_drive_ratio=4.0, gear_ratios=(3.0, 2.0, 1.5, 1.0),
        engine_speed_table=(1000 * RPM, 4000 * RPM, 7000 * RPM), engine_torque_table=(100.0, 200.0, 150.0),
        rev_limit=7000 * RPM, shift_speed=6500 * RPM, max_brake_force=15000.0)
    data.update(changes)
    return Vehicle(**data)


def test_limiter_band_is_the_fmus_parameter():
    from fmpy import read_model_description

    md = read_model_description(str(default_fmu_path()), validate=False)
    start = {v.name: v.start for v in md.modelVariables}[pt.LIMITER_BAND_PARAMETER]
    assert pt.limiter_band() == float(start) > 0


def test_full_load_force_by_hand():
    c = car()
    band = 5.0
    # 10 m/s in 1st: w = 10 * 12 / 0.3 = 400 rad/s = 3819.7 rpm -> T = 100 + 100 * 2819.7 / 3000
    w = 10.0 * 12.0 / 0.3
    torque = 100.0 + 100.0 * (w / RPM - 1000.0) / 3000.0
    force, allowed = pt.gear_forces(c, 10.0, band)
    assert force[0] == pytest.approx(0.9 * torque * 12.0 / 0.3, rel=1e-12)
    assert allowed.all()
    # the best gear at 10 m/s is first (most torque multiplication)
    assert pt.best_gear(c, 10.0, band) == 1
    # just past first gear's upshift speed (6500 rpm) first is no longer allowed
    v_up = 6500 * RPM * 0.3 / 12.0
    assert pt.allowed_gears(c, v_up * 0.999, band)[0] and not pt.allowed_gears(c, v_up * 1.001, band)[0]
    # top gear inside the limiter band: the ramp of the FMU's Engine
    v = (7000 * RPM - 2.0) * 0.3 / 4.0
    f_top = pt.gear_forces(c, v, band)[0][-1]
    torque = 150.0 + 50.0 * (2.0 / RPM) / 3000.0     # 2 rad/s below the table end
    assert f_top == pytest.approx(0.9 * torque * (2.0 / band) * 4.0 / 0.3, rel=1e-9)
    assert pt.full_load_force(c, 7000 * RPM * 0.3 / 4.0 * 1.001, band) == 0.0


def test_torque_scale_effect_scales_the_force():
    c = car()
    scaled = c.with_params(effects={"power_loss": {"torque_scale": 0.8}})
    assert pt.full_load_force(scaled, 20.0, 5.0) == pytest.approx(0.8 * pt.full_load_force(c, 20.0, 5.0))


def test_upshift_at_the_limiter_band_when_shift_speed_is_the_rev_limit():
    c = car(shift_speed=7000 * RPM)
    band = 5.0
    ratio1 = 12.0 / 0.3
    assert pt.upshift_speed(c.shift_speed, c.rev_limit, band) == pytest.approx(7000 * RPM - band)
    v_band = (7000 * RPM - band) / ratio1
    assert pt.select_gear(c, 0.999 * v_band, 1, band=band) == 1
    assert pt.select_gear(c, 1.0001 * v_band, 1, band=band) == 2     # into the band: shift up
    # hysteresis: after the shift, no way back down at full throttle, but down when braking
    assert pt.select_gear(c, 0.5 * v_band, 2, may_downshift=False, band=band) == 2
    assert pt.select_gear(c, 0.5 * v_band, 2, may_downshift=True, band=band) == 1


def test_a_downshift_needs_the_margin_below_the_lower_gears_upshift_speed():
    """A car held off throttle just under 1st gear's upshift speed stays in 2nd (no hunting at
    a hairpin taken at that speed); DOWNSHIFT_MARGIN lower, it goes down. Exact rule and table."""
    c = car(shift_speed=6500 * RPM)
    band = 5.0
    rule = pt.GearRule(c, band)
    v_up = 6500 * RPM * 0.3 / 12.0                         # 1st gear's upshift road speed
    assert pt.best_gear(c, 0.99 * v_up, band) == 1         # 1st is the best gear there ...
    for select in (lambda v, g, d: pt.select_gear(c, v, g, may_downshift=d, band=band), rule.select):
        inside = (1.0 - 0.5 * pt.DOWNSHIFT_MARGIN) * v_up
        below = (1.0 - 1.5 * pt.DOWNSHIFT_MARGIN) * v_up
        assert select(inside, 2, True) == 2                 # ... but inside the margin: stay in 2nd
        assert select(below, 2, True) == 1                  # below it: down
        assert select(below, 2, False) == 2                 # on full throttle never down


def test_gear_rule_table_agrees_with_the_exact_rule():
    c = car(shift_speed=7000 * RPM)
    rule = pt.GearRule(c, 5.0)
    speeds = np.linspace(0.5, 7000 * RPM * 0.3 / 4.0, 777)
    exact_force, exact_gear = pt.full_load_envelope(c, speeds, 5.0)
    table_gear = np.array([rule.best(v) for v in speeds])
    table_force = np.array([rule.force(v, g) for v, g in zip(speeds, table_gear)])
    assert np.mean(table_gear == exact_gear) > 0.99
    same = table_gear == exact_gear
    below_band = speeds < (7000 * RPM - 5.0) * 0.3 / 4.0 - 0.02
    assert np.allclose(table_force[same & below_band], exact_force[same & below_band], rtol=1e-3, atol=1.0)
    # inside the band the ramp is steep (about 4.3 kN per m/s): one 0.01 m/s cell of it
    assert np.max(np.abs(table_force - exact_force)[same & ~below_band]) <= 50.0
    for v in speeds[::7]:
        for gear in range(1, 5):
            assert pt.select_gear(c, v, gear, band=5.0) == rule.select(v, gear) or \
                abs(v - rule.upshift_road_speed[min(gear, 3) - 1]) < 0.02


def test_shift_speed_above_the_rev_limit_is_clamped_with_a_warning():
    with pytest.warns(UserWarning, match="clamped to the rev limit"):
        c = car(shift_speed=7600 * RPM)
    assert c.shift_speed == c.rev_limit
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        car(shift_speed=7000 * RPM)      # at the limit: no warning
