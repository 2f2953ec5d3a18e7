"""Measured-like logs from the model: ``lapsim synth``.

The driver laps the FMU (the ExtendedCar when the vehicle has effects, so a hidden effect
is really in the data), several flying laps back to back. The session is then sampled the
way a logger would: GPS position, altitude and speed at the export rate (20 Hz),
accelerations measured at 25 Hz and resampled to the export rows, engine speed, throttle
and brake pressure. Sensor noise, GPS dropouts and the driver's lap-to-lap variability are
all drawn from one seeded generator, so the same seed gives the same file.

Sensor models (:class:`SensorModel`; the default is a well-filtered logger like the AiM at
Fuji, and :data:`SENSOR_PRESETS` names typical others):

* GPS position noise per axis: Gauss-Markov (``position_m``, correlation time
  ``gps_correlation_s``: a fix wanders slowly) plus white noise (``gps_white_m``: an
  unfiltered receiver or a phone);
* GPS fix rate ``gps_rate_hz`` (5, 10, 20, 25 Hz ...; None = every export row): the other
  channels stay at the export rate and the logger repeats the last fix until the next one;
* speed sensor: white noise ``speed_kmh``, offset ``speed_offset_kmh`` and scale
  ``speed_scale`` (a wheel-speed sensor with the wrong tyre circumference);
* GPS dropouts: a Poisson number per lap, each written as zeros.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from lapsim.errors import LapsimError
from lapsim.logs import write_aim_csv, write_motec_csv
from lapsim.model import latlon_from_tangent_plane, with_grip_scaled
from lapsim.solvers.fmu import drive_lap
from lapsim.units import G0, KMH, RPM

BRAKE_PRESSURE_AT_MAX_FORCE = 80e5  # Pa; the synthetic brake system's gain
RUN_IN_S = 2.0  # s of data before the first beacon
GPS_CORRELATION_S = 2.0  # GPS position errors wander slowly; white noise would inflate the path length


def _correlated_noise(rng, sigma: float, n: int, rate_hz: float,
                      correlation_s: float = GPS_CORRELATION_S) -> np.ndarray:
    """First-order Gauss-Markov noise of standard deviation ``sigma``."""
    phi = math.exp(-1.0 / (rate_hz * correlation_s))
    kicks = rng.normal(0.0, sigma * math.sqrt(1.0 - phi * phi), n)
    noise = np.empty(n)
    noise[0] = rng.normal(0.0, sigma)
    for k in range(1, n):
        noise[k] = phi * noise[k - 1] + kicks[k]
    return noise


@dataclass(frozen=True)
class SensorModel:
    """Noise and imperfections of the synthetic logger and driver (standard deviations)."""

    speed_kmh: float = 0.3
    position_m: float = 0.4                   # Gauss-Markov (wandering) GPS error per axis
    gps_white_m: float = 0.0                  # white GPS error per axis
    gps_correlation_s: float = GPS_CORRELATION_S
    gps_rate_hz: float | None = None          # None: a fix on every export row
    speed_offset_kmh: float = 0.0
    speed_scale: float = 1.0
    altitude_m: float = 0.3
    accel_g: float = 0.03
    engine_rpm: float = 15.0
    throttle_pct: float = 0.5
    gps_dropouts_per_lap: float = 0.7  # mean of a Poisson count
    gps_dropout_s: tuple[float, float] = (0.1, 0.45)
    grip_use: tuple[float, float] = (0.995, 1.0)  # fraction of the grip the driver uses, per lap

    def __post_init__(self):
        for name in ("speed_kmh", "position_m", "gps_white_m", "altitude_m", "accel_g", "engine_rpm",
                     "throttle_pct", "gps_dropouts_per_lap"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise LapsimError(f"sensor model: {name} must be a finite number >= 0 (got {value!r})")
        for name in ("gps_correlation_s", "speed_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise LapsimError(f"sensor model: {name} must be a finite number > 0 (got {value!r})")
        if not math.isfinite(self.speed_offset_kmh):
            raise LapsimError(f"sensor model: speed_offset_kmh must be finite (got {self.speed_offset_kmh!r})")
        if self.gps_rate_hz is not None and not (math.isfinite(self.gps_rate_hz) and self.gps_rate_hz > 0):
            raise LapsimError(f"sensor model: gps_rate_hz must be > 0 Hz or None (got {self.gps_rate_hz!r})")
        low, high = self.grip_use
        if not 0.5 <= low <= high <= 1.0:
            raise LapsimError(f"sensor model: grip_use must satisfy 0.5 <= low <= high <= 1 (got {self.grip_use})")
        if not 0 < self.gps_dropout_s[0] <= self.gps_dropout_s[1]:
            raise LapsimError(f"sensor model: gps_dropout_s must be 0 < low <= high (got {self.gps_dropout_s})")


NOISELESS = SensorModel(speed_kmh=0, position_m=0, altitude_m=0, accel_g=0, engine_rpm=0, throttle_pct=0,
                        gps_dropouts_per_lap=0, gps_dropout_s=(0.1, 0.1), grip_use=(1.0, 1.0))

#: typical loggers by name (``lapsim synth --sensors NAME``)
SENSOR_PRESETS: dict[str, SensorModel] = {
    "default": SensorModel(),
    "noiseless": NOISELESS,
    # a budget 10 Hz GPS unit: unfiltered fixes, some wander, dropouts
    "cheap-10hz": SensorModel(position_m=0.5, gps_white_m=1.0, gps_rate_hz=10.0, speed_kmh=0.5,
                              gps_dropouts_per_lap=1.5),
    # a 25 Hz GNSS unit with little filtering
    "gnss-25hz": SensorModel(position_m=0.2, gps_white_m=0.3, gps_rate_hz=25.0),
    # a phone app: 5 Hz, metres of wander
    "phone-5hz": SensorModel(position_m=1.5, gps_white_m=1.0, gps_correlation_s=5.0, gps_rate_hz=5.0,
                             speed_kmh=1.0, accel_g=0.05, gps_dropouts_per_lap=2.0),
    # a wheel-speed sensor set up for the wrong tyre
    "wheel-speed-3pct": SensorModel(speed_scale=1.03),
}


@dataclass
class SyntheticSession:
    channels: pd.DataFrame  # canonical SI channels at the export rate
    metadata: dict
    lap_times: list[float]
    grip_use: list[float] = field(default_factory=list)


def _gps_positions(rng, sensors: SensorModel, track, t, x, y, pieces, lap_times, offset, sample_rate_hz):
    """The logged GPS positions (east, north) at the rows t: the true x, y plus the sensor's noise,
    held between fixes when the receiver is slower than the logger."""
    s_closed = np.append(track.s, track.length)
    if sensors.gps_rate_hz is None:
        x_noisy = x + _correlated_noise(rng, sensors.position_m, t.size, sample_rate_hz, sensors.gps_correlation_s)
        y_noisy = y + _correlated_noise(rng, sensors.position_m, t.size, sample_rate_hz, sensors.gps_correlation_s)
        if sensors.gps_white_m > 0:
            x_noisy = x_noisy + rng.normal(0.0, sensors.gps_white_m, t.size)
            y_noisy = y_noisy + rng.normal(0.0, sensors.gps_white_m, t.size)
    else:
        # fixes at the receiver's rate; the logger writes the last fix on every row until the next
        t_fix = np.arange(0.0, offset, 1.0 / sensors.gps_rate_hz)
        fix_s = np.empty_like(t_fix)
        fix_lap = np.searchsorted(np.cumsum(lap_times), t_fix, side="right")
        for k, piece in enumerate(pieces):
            rows = fix_lap == k
            fix_s[rows] = np.interp(t_fix[rows], piece["t"], piece["s_lap"])
        noise = [_correlated_noise(rng, sensors.position_m, t_fix.size, sensors.gps_rate_hz, sensors.gps_correlation_s)
                 + rng.normal(0.0, sensors.gps_white_m, t_fix.size) for _ in range(2)]
        fix_x = np.interp(fix_s, s_closed, np.append(track.x, track.x[0])) + noise[0]
        fix_y = np.interp(fix_s, s_closed, np.append(track.y, track.y[0])) + noise[1]
        last = np.clip(np.searchsorted(t_fix, t + 1e-9, side="right") - 1, 0, t_fix.size - 1)
        x_noisy, y_noisy = fix_x[last], fix_y[last]
    return x_noisy, y_noisy


def synthesize(track, vehicle, *, laps: int = 3, seed: int = 0, sensors: SensorModel = SensorModel(),
               origin: tuple[float, float] = (35.37, 138.93), base_altitude_m: float = 600.0,
               sample_rate_hz: float = 20.0, accel_rate_hz: float = 25.0, fmu=None) -> SyntheticSession:
    """Drive ``laps`` flying laps of ``track`` with ``vehicle`` and sample them like a logger."""
    if not (isinstance(laps, int) and laps >= 1):
        raise LapsimError(f"laps must be a whole number >= 1 (got {laps!r})")
    if not track.closed:
        raise LapsimError("synth needs a closed circuit")
    if track.x is None or track.y is None:
        raise LapsimError("synth needs a track with x, y coordinates for the GPS channels")
    if not (sample_rate_hz > 0 and accel_rate_hz > 0):
        raise LapsimError("sample rates must be > 0 Hz")
    rng = np.random.default_rng(seed)

    pieces, lap_times, grip_use, v0, offset = [], [], [], None, 0.0
    for _ in range(laps):
        use = float(rng.uniform(*sensors.grip_use))
        driver_view = with_grip_scaled(vehicle, use)
        # The car's real grip is not in the FMU (a point mass has no tyre model): a driver who
        # uses less grip plans with less, and that is what the log shows.
        result = drive_lap(track, driver_view, fmu, v0=v0)
        table = result.table.copy()
        table["t"] += offset
        table["s_lap"] = table["s"]
        pieces.append(table)
        lap_times.append(result.lap_time)
        grip_use.append(use)
        offset += result.lap_time
        v0 = float(np.interp(track.length, table["s"], table["v"]))
    fine = pd.concat(pieces, ignore_index=True)
    fine = fine[np.diff(fine["t"], prepend=-1.0) > 0]  # the lap joins can repeat a time

    t = np.arange(0.0, offset, 1.0 / sample_rate_hz)
    # Distance along the lap restarts each lap; interpolate within the lap it belongs to.
    lap_index = np.searchsorted(np.cumsum(lap_times), t, side="right")
    s_lap = np.empty_like(t)
    for k, piece in enumerate(pieces):
        rows = lap_index == k
        s_lap[rows] = np.interp(t[rows], piece["t"], piece["s_lap"])

    def at(column, times=t):
        return np.interp(times, fine["t"], fine[column])

    s_closed = np.append(track.s, track.length)
    x = np.interp(s_lap, s_closed, np.append(track.x, track.x[0]))
    y = np.interp(s_lap, s_closed, np.append(track.y, track.y[0]))
    heading = np.arctan2(np.gradient(x), np.gradient(y)) % (2 * np.pi)  # compass: clockwise from north
    x_noisy, y_noisy = _gps_positions(rng, sensors, track, t, x, y, pieces, lap_times, offset, sample_rate_hz)
    latitude, longitude = latlon_from_tangent_plane(x_noisy, y_noisy, *origin)
    elevation = (np.interp(s_lap, s_closed, np.append(track.elevation, track.elevation[0]))
                 if track.elevation is not None else np.zeros_like(t))
    altitude = base_altitude_m + elevation + rng.normal(0.0, sensors.altitude_m, t.size)

    accel_times = np.arange(0.0, offset, 1.0 / accel_rate_hz)
    lon_acc = at("a_x", accel_times) + rng.normal(0.0, sensors.accel_g * G0, accel_times.size)
    lat_acc = at("a_y", accel_times) + rng.normal(0.0, sensors.accel_g * G0, accel_times.size)

    speed = at("v") + rng.normal(0.0, sensors.speed_kmh / KMH, t.size)
    if sensors.speed_scale != 1.0 or sensors.speed_offset_kmh != 0.0:
        speed = speed * sensors.speed_scale + sensors.speed_offset_kmh / KMH
    channels = pd.DataFrame({
        "time": t,
        "speed": np.maximum(speed, 0.0),
        "latitude": latitude,
        "longitude": longitude,
        "altitude": altitude,
        "heading": heading,
        "lat_acc": np.interp(t, accel_times, lat_acc),
        "lon_acc": np.interp(t, accel_times, lon_acc),
        "engine_speed": np.maximum(at("engine_speed") + rng.normal(0.0, sensors.engine_rpm * RPM, t.size), 0.0),
        "throttle": np.clip(at("throttle") + rng.normal(0.0, sensors.throttle_pct / 100, t.size), 0.0, 1.0),
        "brake": at("brake_force") * BRAKE_PRESSURE_AT_MAX_FORCE / vehicle.max_brake_force,
    })

    # GPS dropouts: the logger writes zeros while the receiver has no fix.
    n_dropouts = rng.poisson(sensors.gps_dropouts_per_lap * laps)
    for _ in range(n_dropouts):
        start = rng.uniform(0.0, offset)
        length = rng.uniform(*sensors.gps_dropout_s)
        rows = (t >= start) & (t < start + length)
        channels.loc[rows, ["latitude", "longitude"]] = 0.0

    # A logger session does not start on the line: put the last RUN_IN_S of the final lap,
    # which ends where the first one starts, in front of the first beacon.
    # Likewise the first RUN_IN_S of the first lap after the last beacon.
    lead = channels[t >= offset - RUN_IN_S].copy()
    lead["time"] -= offset
    tail = channels[t < RUN_IN_S].copy()
    tail["time"] += offset
    channels = pd.concat([lead, channels, tail], ignore_index=True)
    channels["time"] += RUN_IN_S
    markers = RUN_IN_S + np.cumsum(lap_times)
    metadata = {
        "session": "lapsim synth",
        "vehicle": vehicle.name,
        "racer": "lapsim driver",
        "championship": "synthetic",
        "comment": f"seed {seed}, {laps} laps, effects {dict(vehicle.effects) or 'none'}",
        "sample_rate_hz": sample_rate_hz,
        "beacon_markers_s": [RUN_IN_S] + [float(m) for m in markers],
    }
    return SyntheticSession(channels, metadata, lap_times, grip_use)


def write_synthetic_log(path: str | os.PathLike, session: SyntheticSession, fmt: str = "aim"):
    if fmt == "aim":
        return write_aim_csv(path, session.channels, session.metadata)
    if fmt == "motec":
        return write_motec_csv(path, session.channels, session.metadata)
    raise LapsimError(f"unknown log format {fmt!r}: use aim or motec")
