"""QSS against the FMU driver on seeded random cars and circuits (one powertrain rule).

The random cars (tests/random_cars.py) include shift speeds at and just under the rev limit,
where a driver that waits for ``shift_rpm`` sits on the limiter for the rest of the lap.
scripts/check_random_cars runs many more seeds.
"""

import numpy as np
import pytest

from random_cars import random_car, random_circuit

from lapsim.build import EXTENDED_MODEL, default_fmu_path
from lapsim.solvers.fmu import drive_lap
from lapsim.solvers.fmu import CarFmu
from lapsim.solvers.qss import solve_qss


@pytest.fixture(scope="module")
def fmus():
    return CarFmu(), CarFmu(default_fmu_path(EXTENDED_MODEL))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 3, 4, 8])   # at / just under / at / just under / well under
def test_fmu_lap_within_half_a_percent_of_qss_on_a_random_car(seed, fmus):
    car, circuit = random_car(seed), random_circuit(seed)
    qss = solve_qss(circuit, car)
    fmu = drive_lap(circuit, car, fmus[1] if car.effects else fmus[0])
    assert abs(fmu.lap_time - qss.lap_time) / qss.lap_time <= 0.005
    # the hairpins are slow enough for first gear: the driver has to shift up out of them
    assert fmu.table["gear"].min() <= 2 and fmu.table["gear"].max() >= 4


def test_random_cars_cover_the_brief():
    cars = [random_car(seed) for seed in range(30)]
    assert {len(c.gear_ratios) for c in cars} == {4, 5, 6}
    assert {c.drive for c in cars} == {"FWD", "RWD", "AWD"}
    first_top = [c.rev_limit * c.wheel_radius / c.overall_ratios[0] * 3.6 for c in cars]
    assert 50 <= min(first_top) and max(first_top) <= 70
    assert 400 <= min(c.mass for c in cars) and max(c.mass for c in cars) <= 1800
    assert sum(c.shift_speed == c.rev_limit for c in cars) >= 5
    assert sum(0 < c.rev_limit - c.shift_speed < 5.0 for c in cars) >= 5   # inside the limiter band
    radii = [1 / np.max(np.abs(random_circuit(seed).curvature)) for seed in range(10)]
    assert 12 <= min(radii) and max(radii) <= 20.5
