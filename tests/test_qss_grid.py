"""Grid convergence of the QSS lap time (the scheme is second order in ds).

The bundled circuit and the real Fuji circuit (track from the AiM log), solved at 0.5 m and at
coarser grids: the lap time must not move by more than 0.1 %.  A coarse grid is cut from a fine
one and keeps the curvature in the middle of its steps (``Track.curvature_mid``), which the
midpoint stages need: without it a 5 m grid moved the bundled lap by 0.21 % and Fuji's by 0.11 %.
"""

from pathlib import Path

import pytest

from lapsim.logs import select_lap, track_from_log
from lapsim.logs import read_log
from lapsim.solvers.qss import solve_qss
from lapsim.model import EXAMPLE_TRACK, load_track
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle

ROOT = Path(__file__).resolve().parents[1]
FUJI = ROOT.parent / "shared" / "data" / "aim_sfj_fuji" / "fuji_sfj_lap_1m57_476.csv"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"


def bundled(ds):
    return load_track(EXAMPLE_TRACK).resampled(ds), load_vehicle(EXAMPLE_VEHICLE)


def fuji(ds):
    return track_from_log(select_lap(read_log(FUJI)), ds), load_vehicle(SUPERFJ)


def change(make, coarse):
    fine = solve_qss(*make(0.5)).lap_time
    return abs(solve_qss(*make(coarse)).lap_time - fine) / fine


def test_bundled_circuit_converges_from_half_a_metre_to_two_metres():
    assert change(bundled, 2.0) <= 0.001
    assert change(bundled, 1.0) <= 0.0002       # second order: a quarter of the error per halving


@pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI.parent}")
@pytest.mark.slow
def test_fuji_circuit_converges_from_half_a_metre_to_two_metres():
    assert change(fuji, 2.0) <= 0.001


def test_lap_time_moves_at_most_a_tenth_of_a_percent_from_half_a_metre_to_five_metres():
    assert change(bundled, 5.0) <= 0.001
    if FUJI.exists():
        assert change(fuji, 5.0) <= 0.001
