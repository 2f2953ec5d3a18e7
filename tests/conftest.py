"""Fixtures shared by the test modules: the bundled circuit and car, loaded once a session, and
the design cache kept in a temporary folder."""

import contextlib
import os

import pytest

from lapsim.model import EXAMPLE_TRACK, load_track
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle


@pytest.fixture(scope="session", autouse=True)
def design_cache(tmp_path_factory):
    """Keep the OLHS design cache (``$LAPSIM_CACHE_DIR``, else ``~/.cache/lapsim``) inside the
    session's temporary folder, for every test and every subprocess a test starts (they inherit
    os.environ).  Set in os.environ directly: monkeypatch is function-scoped."""
    old = os.environ.get("LAPSIM_CACHE_DIR")
    os.environ["LAPSIM_CACHE_DIR"] = str(tmp_path_factory.mktemp("olhs_cache"))
    yield
    if old is None:
        os.environ.pop("LAPSIM_CACHE_DIR", None)
    else:
        os.environ["LAPSIM_CACHE_DIR"] = old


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
