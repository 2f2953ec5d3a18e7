"""The driver lapping the FMU against the quasi-steady solver."""

import numpy as np
import pytest

from lapsim.solvers.fmu import braking_curve, drive_lap, select_gear
from lapsim.solvers.fmu._driver import StuckLapError
from lapsim.errors import LapsimError
from lapsim.solvers.qss import solve_qss
from lapsim.model import Track

COLUMNS = ["t", "s", "v", "a_x", "a_y", "gear", "engine_speed", "throttle", "brake_force"]


@pytest.fixture(scope="module")
def fmu_lap(track, car):
    return drive_lap(track, car)


def test_fmu_lap_agrees_with_qss_within_half_a_percent(track, car, fmu_lap):
    qss = solve_qss(track, car)
    assert fmu_lap.method == "fmu"
    assert abs(fmu_lap.lap_time - qss.lap_time) / qss.lap_time <= 0.005


def test_a_coarse_grid_is_the_same_road_for_the_driver_and_qss(track, car):
    # a 5 m grid cut from the 1 m circuit keeps the curvature at its step middles for the QSS
    # midpoint stages; the driver, which follows the QSS braking curve, still agrees with it
    coarse = track.resampled(5.0)
    assert coarse.curvature_mid is not None
    qss, fmu = solve_qss(coarse, car).lap_time, drive_lap(coarse, car).lap_time
    assert abs(fmu / qss - 1) <= 0.0005
    # and that road is the 1 m circuit's: the lap within 0.1 % of the fine one
    assert abs(qss / solve_qss(track, car).lap_time - 1) <= 0.001


def test_fmu_lap_table_and_limits(track, car, fmu_lap):
    table = fmu_lap.table
    assert list(table.columns[: len(COLUMNS)]) == COLUMNS
    assert table["s"].is_monotonic_increasing and table["t"].is_monotonic_increasing
    curve = np.interp(table["s"] % track.length, np.append(track.s, track.length),
                      np.append(braking_curve(track, car), braking_curve(track, car)[0]))
    assert np.all(table["v"] <= curve + 0.5)  # never faster than the tyres allow
    assert table["throttle"].between(0, 1).all() and (table["brake_force"] <= car.max_brake_force).all()
    grip = car.friction_coefficient * car.gravity
    assert np.all(np.abs(table["a_y"]) <= grip * 1.01)
    assert table["gear"].max() == len(car.gear_ratios) or table["gear"].max() >= 4


def test_straight_line_wot_run_qss_against_fmu(car):
    s = np.arange(0.0, 1200.0, 1.0)
    straight = Track("straight", s, np.zeros_like(s), closed=False)
    qss = solve_qss(straight, car, v_start=0.0)
    fmu = drive_lap(straight, car, v0=0.0)
    assert abs(fmu.lap_time - qss.lap_time) / qss.lap_time <= 0.005
    v_qss_end = qss.table["v"].iloc[-1]
    v_fmu_end = np.interp(straight.length, fmu.table["s"], fmu.table["v"])
    assert abs(v_fmu_end - v_qss_end) / v_qss_end <= 0.01


def test_downforce_enters_both_solvers_alike(track, car):
    winged = car.with_params(effects={"downforce": {"cl_a_m2": 1.5}})
    qss, fmu = solve_qss(track, winged), drive_lap(track, winged)
    assert qss.lap_time < solve_qss(track, car).lap_time
    assert abs(fmu.lap_time - qss.lap_time) / qss.lap_time <= 0.005


def test_friction_ellipse_enters_both_solvers_alike(track, car):
    """Less braking than cornering grip, less traction still (a beginner on slicks): the driver
    brakes and drives to the ellipse as QSS does."""
    mu = car.friction_coefficient
    shaped = car.with_params(effects={"friction_ellipse": {"mu_braking": 0.75 * mu, "mu_traction": 0.6 * mu,
                                                           "exponent": 2.5}})
    qss, fmu = solve_qss(track, shaped), drive_lap(track, shaped)
    assert qss.lap_time > solve_qss(track, car).lap_time * 1.003
    assert abs(fmu.lap_time - qss.lap_time) / qss.lap_time <= 0.005
    # the brakes reach the braking mu's limit and never pass it
    limit = 0.75 * mu * car.mass * car.gravity
    assert limit * 0.97 <= fmu.table["brake_force"].max() <= limit * (1 + 1e-9)


def test_gear_selection_shifts_up_at_the_shift_speed_and_down_when_slow(car):
    overall = car.gear_ratios[0] * car.final_drive_ratio / car.wheel_radius
    at_shift = car.shift_speed / overall
    assert select_gear(car, 0.99 * at_shift, 1) == 1
    assert select_gear(car, 1.01 * at_shift, 1) == 2
    assert select_gear(car, 5.0, 5) == 1
    assert select_gear(car, 5.0, 5, may_downshift=False) == 5  # at full throttle the driver holds the gear


def test_a_car_that_cannot_move_is_refused_before_it_is_driven(track, car):
    # (the driver's own "the car has stopped" check is what stood here; the vehicle check now
    # refuses such a car first, with the reason, so the driver never sees it)
    with pytest.raises(LapsimError, match=r"engine_torque_table is zero everywhere: the engine cannot move the car"):
        drive_lap(track, car.with_params(engine_torque_table=tuple(0.0 for _ in car.engine_torque_table)), v0=5.0)


def test_a_lap_far_behind_the_quasi_steady_lap_is_stopped_not_returned(track, car):
    # a driver held to a quarter of the QSS time budget is "far slower" within seconds
    with pytest.raises(StuckLapError, match=r"stuck at s = \d+ m.*in gear \d at \d+ rpm.*far slower than the "
                                            r"quasi-steady lap"):
        drive_lap(track, car, max_time_factor=0.25)


def test_shift_speed_at_the_rev_limit_drives_the_qss_lap(track, car):
    """The new user's car: shift_rpm = rev_limit_rpm. The driver shifts at the limiter band
    instead of sitting on the limiter in first gear (230 s against 118 s before)."""
    at_limit = car.with_params(shift_speed=car.rev_limit)
    qss = solve_qss(track, at_limit)
    fmu = drive_lap(track, at_limit)
    assert abs(fmu.lap_time - qss.lap_time) / qss.lap_time <= 0.005
    engine, gear = fmu.table["engine_speed"].to_numpy(), fmu.table["gear"].to_numpy()
    assert np.all(engine[(gear > 0) & (gear < len(car.gear_ratios))] <= car.rev_limit)


def test_both_laps_give_tables_by_time_and_by_distance(track, car, fmu_lap):
    qss = solve_qss(track, car)
    for result in (qss, fmu_lap):
        by_s, by_t = result.by_distance(2.0), result.by_time(0.1)
        assert np.allclose(np.diff(by_s["s"]), 2.0) and np.allclose(np.diff(by_t["t"]), 0.1)
        assert by_t["t"].iloc[-1] == pytest.approx(result.table["t"].iloc[-1], abs=0.1)
        assert set(by_s["gear"]) <= set(result.table["gear"])
        # the same lap either way: the time at a distance agrees between the two tables
        assert np.interp(2000.0, by_t["s"], by_t["t"]) == pytest.approx(np.interp(2000.0, by_s["s"], by_s["t"]), abs=0.02)


def test_an_fmu_check_that_disagrees_with_qss_is_an_error(track, car):
    from lapsim.solvers.fmu import FmuDisagreementError, checked_fmu_lap

    lap = checked_fmu_lap(track, car)                       # agrees: the lap comes back
    assert abs(lap.lap_time - solve_qss(track, car).lap_time) / lap.lap_time <= 0.01
    with pytest.raises(FmuDisagreementError, match=r"disagrees with the quasi-steady lap .* by [+-]\d"):
        checked_fmu_lap(track, car, tolerance=1e-7)
