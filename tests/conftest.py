"""Fixtures shared by the test modules: the bundled circuit and car, loaded once a session."""

import contextlib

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


@pytest.fixture
def numbers_shown(request, capsys):
    """Context for a test's printout of what it measured: on the terminal under -v; otherwise
    captured like any output (shown only when the test fails), so that -q stays quiet."""
    shown = request.config.get_verbosity() > 0

    class _Shown:  # reusable: a test may print twice (capsys.disabled() is a one-shot context)
        def __enter__(self):
            self._context = capsys.disabled() if shown else contextlib.nullcontext()
            return self._context.__enter__()

        def __exit__(self, *exc):
            return self._context.__exit__(*exc)

    return _Shown()
