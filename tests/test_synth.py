"""lapsim synth: measured-like logs that the readers take back, with seeded imperfections."""

import numpy as np
import pytest

from lapsim.cli import main
from lapsim.logs import read_log, split_laps
from lapsim.analysis import NOISELESS, SensorModel, synthesize, write_synthetic_log
from lapsim.errors import LapsimError
from lapsim.model import EXAMPLE_TRACK
from lapsim.model import EXAMPLE_VEHICLE


@pytest.fixture(scope="module")
def session(track, car):
    return synthesize(track, car, laps=2, seed=7)


def test_synthetic_log_round_trips_with_its_laps(tmp_path, session, track):
    path = write_synthetic_log(tmp_path / "log.csv", session)
    log = read_log(path)
    laps = split_laps(log)
    assert len(laps) == 2
    for lap, expected in zip(laps, session.lap_times):
        assert lap.lap_time == pytest.approx(expected, abs=0.002)
        assert lap.length == pytest.approx(track.length, rel=0.005)
    assert np.median(np.diff(log.channels["time"])) == pytest.approx(0.05)
    for channel in ["speed", "latitude", "longitude", "altitude", "lat_acc", "lon_acc", "engine_speed", "throttle", "brake"]:
        assert channel in log.channels


def test_same_seed_same_log_other_seed_other_noise(track, car, session):
    again = synthesize(track, car, laps=2, seed=7)
    other = synthesize(track, car, laps=2, seed=8)
    assert again.channels.equals(session.channels)
    assert not other.channels["speed"].equals(session.channels["speed"])


def test_noiseless_log_is_the_driver_lap(track, car):
    clean = synthesize(track, car, laps=1, seed=0, sensors=NOISELESS)
    from lapsim.solvers.fmu import drive_lap

    lap = drive_lap(track, car)
    assert clean.lap_times[0] == pytest.approx(lap.lap_time, abs=1e-9)
    t = clean.channels["time"].to_numpy() - 2.0
    inside = (t >= 0) & (t <= lap.table["t"].iloc[-1])
    expected = np.interp(t[inside], lap.table["t"], lap.table["v"])
    assert np.max(np.abs(clean.channels["speed"].to_numpy()[inside] - expected)) < 1e-9


def test_hidden_effect_changes_the_data(track, car):
    winged = car.with_params(effects={"downforce": {"cl_a_m2": 2.0}})
    plain = synthesize(track, car, laps=1, seed=3, sensors=NOISELESS)
    fast = synthesize(track, winged, laps=1, seed=3, sensors=NOISELESS)
    assert fast.lap_times[0] < plain.lap_times[0] - 0.5


@pytest.mark.parametrize("bad", [dict(speed_kmh=-1.0), dict(grip_use=(0.9, 1.2)), dict(accel_g=float("nan"))])
def test_impossible_sensor_models_are_refused(bad):
    with pytest.raises(LapsimError):
        SensorModel(**bad)


def test_cli_synth_and_bad_input(tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["synth", "--track", str(EXAMPLE_TRACK), "--vehicle", str(EXAMPLE_VEHICLE), "--laps", "1",
                 "--effect", "power_loss.torque_scale=0.9", "--out", str(out)]) == 0
    assert out.exists()
    assert main(["synth", "--track", str(EXAMPLE_TRACK), "--vehicle", str(EXAMPLE_VEHICLE), "--laps", "0",
                 "--out", str(tmp_path / "x.csv")]) == 2
    assert main(["synth", "--track", str(EXAMPLE_TRACK), "--vehicle", str(EXAMPLE_VEHICLE),
                 "--effect", "nonsense", "--out", str(tmp_path / "y.csv")]) == 2
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "y.csv").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("lapsim synth: error:") for line in err)
