"""Fixtures shared by the test modules: the bundled circuit and car, loaded once a session."""

import pytest

from lapsim.model import EXAMPLE_TRACK, load_track
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle


@pytest.fixture(scope="session")
def track():
    """The bundled arcs-and-straights circuit (python/lapsim/data/example_circuit.csv)."""
    return load_track(EXAMPLE_TRACK)


@pytest.fixture(scope="session")
def car():
    """The bundled FWD touring car (python/lapsim/data/touring_car.toml)."""
    return load_vehicle(EXAMPLE_VEHICLE)
