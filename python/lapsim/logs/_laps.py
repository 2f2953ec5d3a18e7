"""Laps out of a logged session: splitting, distance, distance grid, track.

This is the second half of :mod:`lapsim.logs._read` (which re-exports everything public here);
import it from there.  It does not import :mod:`lapsim.logs._read` at module level, so either
module may be imported first.

Lap splitting
-------------
* **Beacon markers** (``log.metadata["beacon_markers_s"]``, from the AiM / MoTeC header) are
  used when present: every pair of consecutive markers that both lie inside the logged time
  range is one lap.  Markers are session times of the beacon crossings, so the lap between
  markers ``k-1`` and ``k`` (0-based) is lap ``k + 1`` of the session, the same number the
  logger's own software shows (segment 1 is the out-lap from session start to the first
  marker).  Lap start/end are the marker times themselves; the channels are interpolated
  linearly at those instants (no snapping to samples), so the lap time is exactly the marker
  difference.
* **Start/finish line** otherwise: a gate through a point (default: the first valid GPS point
  of the log), perpendicular to the direction of travel there, ``gate_width_m`` wide.  A
  crossing is the (linearly interpolated) instant the car passes the gate in the direction of
  travel; crossings closer than ``min_lap_time_s`` to the previous one are ignored.

Distance
--------
``Lap.data["distance"]`` integrates speed over time (trapezoid): ``Lap.distance_source`` is
``"speed"``.  The GPS only checks it, after smoothing: ``split_laps`` fits one smoothed line
through the fixes of every lap of the log (see "Circuit") and compares its length with each
lap's integrated speed (``Lap.gps_path_length``, ``Lap.gps_noise_m``).  Within
``DISTANCE_AGREE`` (0.5 %) nothing changes.  A larger mismatch that is one factor on every lap
and all along the lap (spread and bend under ``SCALE_CONSISTENCY``) with a usable GPS is a
wheel-speed scale error: speed and distance are scaled by it (``Lap.distance_scale``,
``distance_source = "speed scaled to GPS"``) and a LapsimWarning names the factor; any other
mismatch is warned about and the distance stays from speed.  A raw GPS path is never used
when there is speed (noise always makes it longer: 0.3 m of white noise adds 3 % at 20 Hz).
Without speed, the raw GPS path is the distance (warned).

Circuit
-------
``track_from_log`` builds the circuit from every lap of the session that has GPS (``laps=``
chooses others).  The fixes (a logger that repeats the last fix between GPS updates counts each
fix once) are placed by their fraction of the lap's integrated-speed distance, so all laps fall
on one axis, and one closed line is smoothed through them by :func:`lapsim.model.fit_closed_line`,
whose smoothing generalised cross-validation chooses (``gps_smoothing_m`` overrides it with an
RMS distance); the residual gives the position noise, and fixes far off the line are dropped
as receiver jumps.  A single lap has its end-to-start GPS drift spread over the lap.  The
circuit's length is the smoothed line's arc length.  Its curvature is the line's, fused
(:func:`lapsim.model.fuse_curvature`) with lat_acc / v^2 and yaw rate / v where logged: each
channel must agree with the GPS curvature at long wavelengths (a wrong sign or unit is not
used, a 5-25 % scale is calibrated, both warned), its samples are weighted by their noise and
smoothed by GCV, and the blend takes long wavelengths -- the heading over the lap -- from the
GPS alone, so the lap closes and does not drift.

Plausibility gate (LapsimWarning on stderr from the CLI, or TrackError): position noise over
``GPS_NOISE_WARN_M`` (warning) or ``GPS_NOISE_ERROR_M`` (error: no circuit); receiver jumps;
an inertial channel that disagrees with the GPS curvature; a radius that implies more than
``IMPLAUSIBLE_LATERAL_G`` at the logged speed; a circuit length more than 2 % from the lap
distance; and no GPS at all (the circuit is lat_acc / v^2 alone, which does not close).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from lapsim.errors import LogError
from lapsim.logs._gps_circuit import (  # re-exported: the contract puts them in lapsim.logs._laps
    DISTANCE_MISMATCH_WARN,
    source_name,
    LogSession,
    attach_session,
    track_from_gps,
    warn_lap,
    check_lap_against_track,
)
from lapsim.logs._interp import ANGLE_CHANNELS, interp_column
from lapsim.model import Track, local_tangent_plane

if TYPE_CHECKING:  # pragma: no cover
    from lapsim.logs._read import Log

__all__ = [
    "Lap",
    "split_laps",
    "select_lap",
    "lap_to_distance_grid",
    "track_from_log",
    "DISTANCE_MISMATCH_WARN",
    "check_lap_against_track",
]


# ----------------------------------------------------------------------------- helpers
def _east_north(lat_deg, lon_deg, lat0_deg: float, lon0_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """East/north metres from (lat0, lon0) by :func:`lapsim.model.local_tangent_plane`; NaN where
    there is no fix (NaN or out-of-range latitude / longitude in)."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    x = np.full(lat.shape, np.nan)
    y = np.full(lat.shape, np.nan)
    fix = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90.0)
    if fix.any():
        x[fix], y[fix] = local_tangent_plane(lat[fix], lon[fix], lat0_deg, lon0_deg)
    return x, y


# ----------------------------------------------------------------------------- Lap
@dataclass
class Lap:
    """One lap: ``data`` has ``time`` [s] from lap start, ``distance`` [m] and every canonical channel."""

    number: int
    t_start: float
    t_end: float
    lap_time: float
    data: pd.DataFrame
    source: str = ""
    warnings: list[str] = field(default_factory=list)
    distance_scale: float = 1.0              # factor applied to the integrated speed (and speed)
    integrated_distance: float | None = None  # m, trapezoid of speed, before scaling
    gps_path_length: float | None = None     # m, length of the smoothed GPS line; None without GPS
    distance_source: str = "speed"           # "speed", "speed scaled to GPS" or "gps"
    gps_noise_m: float | None = None         # m per axis, estimated GPS position noise
    session: Any = field(default=None, repr=False, compare=False)  # the laps split with this one

    @property
    def length(self) -> float:
        """Lap distance [m] (last value of ``data.distance``)."""
        return float(self.data["distance"].iloc[-1])

    def __repr__(self) -> str:  # keep the DataFrame out of the repr
        return (f"Lap(number={self.number}, t_start={self.t_start:.3f}, t_end={self.t_end:.3f}, "
                f"lap_time={self.lap_time:.3f}, length={self.length:.1f} m, samples={len(self.data)})")


# ----------------------------------------------------------------------------- splitting
def _valid_markers(log: "Log") -> list[float]:
    raw = log.metadata.get("beacon_markers_s") or []
    out: list[float] = []
    for m in raw:
        try:
            v = float(m)
        except (TypeError, ValueError):
            continue
        if math.isfinite(v) and (not out or v > out[-1]):
            out.append(v)
    return out


def _direction_at(x: np.ndarray, y: np.ndarray, k: int, min_dist: float = 5.0) -> tuple[float, float] | None:
    """Unit vector of travel at sample k: from the first later sample at least min_dist away."""
    n = len(x)
    for j in range(k + 1, n):
        dx, dy = x[j] - x[k], y[j] - y[k]
        if not (math.isfinite(dx) and math.isfinite(dy)):
            continue
        d = math.hypot(dx, dy)
        if d >= min_dist:
            return dx / d, dy / d
    for j in range(k - 1, -1, -1):  # end of the log: look backwards
        dx, dy = x[k] - x[j], y[k] - y[j]
        if not (math.isfinite(dx) and math.isfinite(dy)):
            continue
        d = math.hypot(dx, dy)
        if d >= min_dist:
            return dx / d, dy / d
    return None


def _gps_crossings(log: "Log", start_finish, gate_width_m: float, min_lap_time_s: float) -> list[float]:
    ch = log.channels
    name = source_name(log.source)
    if "latitude" not in ch or "longitude" not in ch:
        log.require("latitude", "longitude")
    t = ch["time"].to_numpy(float)
    lat = ch["latitude"].to_numpy(float)
    lon = ch["longitude"].to_numpy(float)
    good = np.isfinite(lat) & np.isfinite(lon)
    if not good.any():
        raise LogError(f"{name}: no valid GPS position to find a start/finish line")
    k0 = int(np.argmax(good))
    if start_finish is None:
        lat0, lon0 = float(lat[k0]), float(lon[k0])
        x, y = _east_north(lat, lon, lat0, lon0)
        k_ref = k0
    else:
        try:
            lat0, lon0 = float(start_finish[0]), float(start_finish[1])
        except (TypeError, ValueError, IndexError):
            raise LogError(f"{name}: start_finish must be (latitude_deg, longitude_deg)") from None
        x, y = _east_north(lat, lon, lat0, lon0)
        dist = np.where(good, np.hypot(x, y), np.inf)
        k_ref = int(np.argmin(dist))
        if dist[k_ref] > gate_width_m:
            raise LogError(f"{name}: start/finish point {lat0:.6f}, {lon0:.6f} is {dist[k_ref]:.0f} m "
                           f"from the nearest GPS point of the log")
    u = _direction_at(x, y, k_ref)
    if u is None:
        raise LogError(f"{name}: the car does not move; no start/finish line crossing")
    ux, uy = u
    along = x * ux + y * uy
    across = -x * uy + y * ux
    half = gate_width_m / 2.0
    crossings: list[float] = []
    for i in range(len(t) - 1):
        a0, a1 = along[i], along[i + 1]
        if not (np.isfinite(a0) and np.isfinite(a1)) or not (a0 <= 0.0 < a1):
            continue
        f = -a0 / (a1 - a0)
        c = across[i] + f * (across[i + 1] - across[i])
        if abs(c) > half:
            continue
        tc = t[i] + f * (t[i + 1] - t[i])
        if crossings and tc - crossings[-1] < min_lap_time_s:
            continue
        crossings.append(float(tc))
    return crossings


def split_laps(log: "Log", *, start_finish=None, gate_width_m: float = 40.0,
               min_lap_time_s: float = 20.0, use_beacons: bool = True) -> list["Lap"]:
    """Every complete lap of the log, in order (see the module docstring for the rules).

    ``start_finish`` = (latitude_deg, longitude_deg) of the line for the GPS method (default: the
    first GPS point of the log); ``use_beacons=False`` ignores beacon markers.
    """
    name = source_name(log.source)
    log.require("time")
    t = log.channels["time"].to_numpy(float)
    if len(t) < 2:
        raise LogError(f"{name}: {len(t)} sample(s), no lap")
    t0, t1 = float(t[0]), float(t[-1])
    tol = 1e-6
    notes: list[str] = []
    if use_beacons:
        markers = _valid_markers(log)
        bounds = []
        for k in range(1, len(markers)):
            a, b = markers[k - 1], markers[k]
            if a >= t0 - tol and b <= t1 + tol:
                bounds.append((k + 1, a, b))
        if bounds:
            laps = [_make_lap(log, num, a, b) for num, a, b in bounds]
            attach_session(laps)
            return laps
        if markers:
            notes.append(f"beacon markers {', '.join(f'{m:.3f}' for m in markers)} s do not bracket "
                         f"a lap inside the data ({t0:.3f}..{t1:.3f} s); used the GPS start/finish line")
    if "latitude" not in log.channels or "longitude" not in log.channels:
        why = "no beacon markers bracket a lap and " if use_beacons else ""
        present = ", ".join(log.channels.columns)
        raise LogError(f"{name}: {why}no GPS position to find a start/finish line (file has: {present})")
    if not (min_lap_time_s >= 0 and gate_width_m > 0):
        raise LogError(f"{name}: gate_width_m must be > 0 and min_lap_time_s >= 0")
    crossings = _gps_crossings(log, start_finish, gate_width_m, min_lap_time_s)
    laps = [_make_lap(log, i + 1, a, b) for i, (a, b) in enumerate(zip(crossings[:-1], crossings[1:]))]
    for lap in laps:
        lap.warnings[:0] = notes
    attach_session(laps)
    return laps


def select_lap(log: "Log", which: Any = "fastest", **split_options) -> "Lap":
    """The fastest lap, or the lap with that number; LogError if there is no such lap."""
    name = source_name(log.source)
    laps = split_laps(log, **split_options)
    if not laps:
        raise LogError(f"{name}: no complete lap in the log")
    if isinstance(which, str) and which.strip().lower() == "fastest":
        return min(laps, key=lambda lap: lap.lap_time)
    if isinstance(which, str) and which.strip().isdigit():
        which = int(which.strip())
    if isinstance(which, bool) or not isinstance(which, (int, np.integer)):
        raise LogError(f"{name}: lap must be 'fastest' or a lap number, not {which!r}")
    for lap in laps:
        if lap.number == int(which):
            return lap
    numbers = ", ".join(str(lap.number) for lap in laps)
    raise LogError(f"{name}: no lap {int(which)} (laps in the log: {numbers})")


# ----------------------------------------------------------------------------- one lap
def _gps_path(data: pd.DataFrame) -> tuple[np.ndarray | None, str]:
    """Cumulative GPS path length over the lap rows, or None with the reason it is not usable."""
    if "latitude" not in data or "longitude" not in data:
        return None, "no GPS position"
    lat = data["latitude"].to_numpy(float)
    lon = data["longitude"].to_numpy(float)
    if not (np.isfinite(lat).all() and np.isfinite(lon).all()):
        return None, f"{int((~(np.isfinite(lat) & np.isfinite(lon))).sum())} samples without GPS fix"
    x, y = _east_north(lat, lon, float(lat[0]), float(lon[0]))
    seg = np.hypot(np.diff(x), np.diff(y))
    if "speed" in data:
        dt = np.diff(data["time"].to_numpy(float))
        v = data["speed"].to_numpy(float)
        vmax = np.fmax(v[:-1], v[1:])
        allowed = 1.5 * np.where(np.isfinite(vmax), vmax, np.inf) * dt + 5.0
        jumps = int((seg > allowed).sum())
        if jumps:
            return None, f"{jumps} GPS jump(s) faster than the logged speed"
    return np.concatenate([[0.0], np.cumsum(seg)]), ""


def _make_lap(log: "Log", number: int, ta: float, tb: float) -> Lap:
    ch = log.channels
    t = ch["time"].to_numpy(float)
    inner = (t > ta) & (t < tb)
    t_rows = np.concatenate([[ta], t[inner], [tb]])
    cols: dict[str, np.ndarray] = {}
    for c in ch.columns:
        if c == "time":
            continue
        y = ch[c].to_numpy(float)
        ends = interp_column([ta, tb], t, y, angle=c in ANGLE_CHANNELS)
        cols[c] = np.concatenate([[ends[0]], y[inner], [ends[1]]])
    rel = t_rows - ta
    rel[-1] = tb - ta
    data = pd.DataFrame({"time": rel, **cols})
    warnings: list[str] = []
    path, why = _gps_path(data)
    integrated = None
    scale = 1.0
    source = "speed"
    if "speed" in data:
        v = data["speed"].to_numpy(float)
        if not np.isfinite(v).all():
            ok = np.isfinite(v)
            if path is not None:
                warnings.append(f"lap {number}: speed has {int((~ok).sum())} missing samples; "
                                f"distance taken from the GPS path")
                v = None
            elif ok.sum() >= 2:
                warnings.append(f"lap {number}: speed has {int((~ok).sum())} missing samples, "
                                f"bridged linearly for the distance")
                v = np.interp(rel, rel[ok], v[ok])
            else:
                raise LogError(f"{source_name(log.source)}: lap {number} has no valid speed samples and no GPS path")
        if v is not None:
            # integrated speed is the lap distance; the GPS only checks it, after smoothing, in
            # split_laps (a raw GPS path is always longer than the lap by its noise)
            steps = 0.5 * (v[1:] + v[:-1]) * np.diff(rel)
            dist = np.concatenate([[0.0], np.cumsum(steps)])
            integrated = float(dist[-1])
            source = "speed"
        else:
            dist = path
            source = "gps"
    elif path is not None:
        dist = path
        source = "gps"
        warnings.append(f"lap {number}: no speed channel; distance is the GPS path length")
    else:
        log.require("speed")  # names the reason when the speed column was rejected (unit...)
        raise LogError(f"{source_name(log.source)}: lap {number}: no speed channel and no usable GPS ({why}) "
                       f"for the distance")
    data.insert(1, "distance", dist)
    return Lap(number=int(number), t_start=float(ta), t_end=float(tb), lap_time=float(tb - ta), data=data,
               source=log.source, warnings=warnings, distance_scale=scale, integrated_distance=integrated,
               distance_source=source)


# ----------------------------------------------------------------------------- distance grid
#: circuits from a log are built on at most this step (the default grid, so that its figures
#: stay as they were), and a coarser grid is cut from that
FINE_STEP_M = 1.0


def _check_ds(ds, name: str) -> float:
    try:
        ds = float(ds)
    except (TypeError, ValueError):
        raise LogError(f"{name}: ds must be a number of metres, not {ds!r}") from None
    if not (math.isfinite(ds) and ds > 0):
        raise LogError(f"{name}: ds must be > 0 m, not {ds!r}")
    return ds


def _increasing(lap: Lap) -> tuple[np.ndarray, np.ndarray]:
    name = source_name(lap.source)
    d = lap.data["distance"].to_numpy(float)
    if len(d) < 2 or not np.isfinite(d).all():
        raise LogError(f"{name}: lap {lap.number} has no usable distance")
    keep = np.zeros(len(d), dtype=bool)
    last = -np.inf
    for i, v in enumerate(d):
        if v > last:
            keep[i] = True
            last = v
    if d[-1] <= 0:
        raise LogError(f"{name}: lap {lap.number} has zero length")
    return d, keep


def lap_to_distance_grid(lap: Lap, ds: float = 1.0) -> pd.DataFrame:
    """The lap on a uniform distance grid 0, ds, 2 ds, ... <= lap length.

    Every column (time too) is interpolated linearly in distance; while the car stands still
    (distance not increasing) only the first sample counts.
    """
    name = source_name(lap.source)
    ds = _check_ds(ds, name)
    d, keep = _increasing(lap)
    length = float(d[-1])
    n = int(math.floor(length / ds + 1e-9)) + 1
    s = np.arange(n) * ds
    out = {"distance": s}
    for c in lap.data.columns:
        if c == "distance":
            continue
        out[c] = interp_column(s, d[keep], lap.data[c].to_numpy(float)[keep], angle=c in ANGLE_CHANNELS)
    return pd.DataFrame(out)


def _smooth_circular(values: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or len(values) < 3:
        return values.copy()
    window = min(window, len(values) if len(values) % 2 else len(values) - 1)
    half = window // 2
    padded = np.concatenate([values[-half:], values, values[:half]]) if half else values
    kernel = np.ones(window) / window
    return np.convolve(padded, kernel, mode="valid")


def track_from_log(lap: Lap, ds: float = 1.0, *, name: str | None = None,
                   smoothing_m: float = 15.0, gps_smoothing_m: float | None = None,
                   laps: list[Lap] | None = None) -> "Track":
    """The circuit of a logged lap (see the module docstring, "Circuit").

    Parameters
    ----------
    lap : Lap
        The lap whose altitude gives the elevation, and whose session (the laps split with
        it, unless ``laps`` is given) gives the line.
    ds : float
        Grid step [m].
    name : str, optional
        Track name (default: file stem and lap number).
    smoothing_m : float
        Without GPS only: moving average of lat_acc / speed^2 [m].
    gps_smoothing_m : float, optional
        Override of the data-chosen GPS smoothing: the RMS distance [m] of the line from the fixes.
    laps : list of Lap, optional
        The laps to build the line from (default: every lap of the session with GPS).

    Raises
    ------
    LogError, TrackError
        No channel to build a circuit from, or GPS too noisy / too jumpy for one.
    """
    src = source_name(lap.source)
    ds = _check_ds(ds, src)
    track_name = name if name is not None else f"{Path(lap.source).stem or 'log'} lap {lap.number}"
    session = LogSession(list(laps)) if laps is not None else (lap.session or LogSession([lap]))
    if not any(other is lap for other in session.laps):
        session = LogSession(session.laps + [lap])
    # A coarse grid is cut from a fine circuit, which keeps the curvature in the middle of its
    # steps: the QSS midpoint stages need it (Fuji lap at 5 m: -0.11 % -> -0.004 % from 0.5 m)
    if ds > FINE_STEP_M:
        return _track_on_grid(lap, FINE_STEP_M, track_name, smoothing_m, gps_smoothing_m, session).resampled(ds)
    return _track_on_grid(lap, ds, track_name, smoothing_m, gps_smoothing_m, session)


def _track_on_grid(lap: Lap, ds: float, track_name: str, smoothing_m: float, gps_smoothing_m: float | None,
                   session: LogSession) -> "Track":
    """:func:`track_from_log` on a grid of step ``ds``."""
    src = source_name(lap.source)
    if session.gps_laps():
        return track_from_gps(session, lap, ds, track_name, gps_smoothing_m)
    data = lap.data
    missing = [c for c in ("speed", "lat_acc") if c not in data]
    if missing:
        present = ", ".join(c for c in data.columns)
        raise LogError(f"{src}: lap {lap.number}: no GPS position and no {' / '.join(repr(m) for m in missing)} "
                       f"channel to build a track (lap has: {present})")
    d, keep = _increasing(lap)
    length = float(d[-1])
    n = max(int(round(length / ds)), 3)
    step = length / n
    s = np.arange(n) * step
    v = interp_column(s, d[keep], data["speed"].to_numpy(float)[keep])
    ay = interp_column(s, d[keep], data["lat_acc"].to_numpy(float)[keep])
    ok = np.isfinite(v) & np.isfinite(ay)
    if ok.sum() < 3:
        raise LogError(f"{src}: lap {lap.number}: speed / lat_acc have too few valid samples for a track")
    v = np.interp(s, s[ok], v[ok])
    ay = np.interp(s, s[ok], ay[ok])
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(v > 5.0, ay / np.maximum(v, 5.0) ** 2, 0.0)
    kappa = _smooth_circular(kappa, int(round(smoothing_m / step)) | 1)
    heading_change = float(np.sum(kappa) * step)
    turn = math.degrees(heading_change)
    warn_lap(lap, f"lap {lap.number}: no usable GPS position in the log: the circuit is lat_acc / speed^2 "
               f"alone (its heading turns {turn:.0f} deg over the lap; accelerometer bias and banking are not "
               f"corrected, the line is not closed): give the circuit with --track")
    elevation = None
    if "altitude" in data:
        z = interp_column(s, d[keep], data["altitude"].to_numpy(float)[keep])
        if np.isfinite(z).all():
            elevation = z
    return Track(track_name, s, kappa, elevation)
