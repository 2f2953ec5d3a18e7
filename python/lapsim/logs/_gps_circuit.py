"""The circuit from a session's GPS: the laps' smoothed GPS line, the check of their distances
against it, the inertial curvature fused with it, and the plausibility gate.

The rules are in the docstring of :mod:`lapsim.logs._laps` ("Circuit" and "Plausibility gate");
:func:`lapsim.logs._laps.track_from_log` and :func:`lapsim.logs._laps.split_laps` call in here.
"""

from __future__ import annotations

import math
import warnings as python_warnings  # lap warnings are lists named `warnings` here
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lapsim.errors import LapsimWarning, TrackError
from lapsim.logs._interp import interp_column
from lapsim.model import (Track, elevation_profile, fit_closed_line, fuse_curvature, local_tangent_plane,
                          remove_lap_drift, smooth_closed_samples, track_from_line)
from lapsim.units import G0, KMH

if TYPE_CHECKING:  # pragma: no cover
    from lapsim.logs._laps import Lap

__all__ = ["DISTANCE_MISMATCH_WARN", "check_lap_against_track"]

#: relative difference between integrated speed and GPS path length that is reported
DISTANCE_MISMATCH_WARN = 0.02

#: |smoothed GPS length / integrated speed - 1| within which the integrated speed is kept as it is
DISTANCE_AGREE = 0.005
#: a larger mismatch is corrected as a wheel-speed scale error only when it is this constant
#: (spread of the per-lap ratios, and bend of GPS distance against speed distance along the lap)
SCALE_CONSISTENCY = 0.004
#: GPS position noise [m per axis] above which a circuit is doubtful / meaningless
GPS_NOISE_WARN_M = 2.0
GPS_NOISE_ERROR_M = 5.0
#: below this speed [m/s] lat_acc / v^2 and yaw rate / v carry no curvature information
INERTIAL_MIN_SPEED = 8.0
#: lat_acc / v^2 must be this close (as a factor) to the GPS curvature to be fused with it
INERTIAL_AGREE = (0.8, 1.25)
#: an inertial channel off the GPS curvature by more than this factor is calibrated to it
INERTIAL_CALIBRATE = 0.05
#: wavelength [m] above which inertial and GPS curvature are compared (GPS noise is small there)
CHECK_WAVELENGTH_M = 100.0
#: implied lateral acceleration [g] that no car on a circuit reaches: a curvature glitch
IMPLAUSIBLE_LATERAL_G = 4.0
#: fraction of a lap's rows that must have a GPS fix for the lap to shape the line
MIN_GPS_FRACTION = 0.8


def source_name(source: str) -> str:
    return Path(source).name if source else "<log>"


def warn_lap(lap: Lap, message: str) -> None:
    """Record a warning on the lap and raise it as a LapsimWarning (the CLI prints it on stderr)."""
    if message not in lap.warnings:
        lap.warnings.append(message)
    python_warnings.warn(message, LapsimWarning, stacklevel=3)


class LogSession:
    """The laps split from one log, with their GPS line fitted once per smoothing choice."""

    def __init__(self, laps: list[Lap]):
        self.laps = laps
        self._lines: dict = {}
        self._gps: list | None = None
        self._period: float | None = None

    def gps_laps(self) -> list[tuple[Lap, np.ndarray, np.ndarray, np.ndarray]]:
        """(lap, lap fraction, latitude, longitude) of every fix of the laps with enough GPS."""
        if self._gps is None:
            self._gps = []
            for lap in self.laps:
                data = lap.data
                if "latitude" not in data or "longitude" not in data or lap.length <= 0:
                    continue
                lat = data["latitude"].to_numpy(float)
                lon = data["longitude"].to_numpy(float)
                fix = np.isfinite(lat) & np.isfinite(lon)
                if fix.mean() < MIN_GPS_FRACTION:
                    continue
                # a logger that samples GPS slower than its other channels repeats the last fix
                fresh = fix & np.concatenate([[True], (np.diff(lat) != 0) | (np.diff(lon) != 0)])
                fraction = data["distance"].to_numpy(float) / lap.length
                self._gps.append((lap, fraction[fresh], lat[fresh], lon[fresh]))
        return self._gps

    @property
    def period(self) -> float:
        """Reference lap length for the line's parameter: median of the laps' distances [m].

        Fixed at first use, so that a later correction of the lap distances does not move the
        parameter of a line already fitted (every lap maps to it by its fraction of the lap).
        """
        if self._period is None:
            self._period = float(np.median([entry[0].length for entry in self.gps_laps()]))
        return self._period

    def origin(self) -> tuple[float, float]:
        _, _, lat, lon = self.gps_laps()[0]
        return float(lat[0]), float(lon[0])

    def line(self, rms_m: float | None = None):
        """ClosedLineFit of every GPS fix, parameterised by lap distance (cached)."""
        if rms_m not in self._lines:

            entries = self.gps_laps()
            lat0, lon0 = self.origin()
            period = self.period
            us, xs, ys = [], [], []
            for _, fraction, lat, lon in entries:
                x, y = local_tangent_plane(lat, lon, lat0, lon0)
                u = np.clip(fraction, 0.0, 1.0 - 1e-9) * period
                if len(entries) == 1:  # laps back to back join up; a lap on its own needs closing
                    x, y = remove_lap_drift(u, x, y, period)
                us.append(u)
                xs.append(x)
                ys.append(y)
            name = source_name(self.laps[0].source)
            self._lines[rms_m] = fit_closed_line(np.concatenate(us), np.concatenate(xs), np.concatenate(ys),
                                                 period, rms_m=rms_m, name=name)
        return self._lines[rms_m]


def attach_session(laps: list[Lap]) -> None:
    """Link the laps to their session and check their distances against the smoothed GPS line."""
    session = LogSession(laps)
    for lap in laps:
        lap.session = session
    speed_laps = [lap for lap in laps if lap.distance_source == "speed" and lap.integrated_distance]
    entries = session.gps_laps()
    if not speed_laps or not entries:
        return
    try:
        line = session.line()
        _, table = track_from_line(line, 2.0)
    except TrackError as exc:
        for lap in speed_laps:
            lap.warnings.append(f"lap {lap.number}: distance from integrated speed, not checked against "
                                f"the GPS ({exc})")
        return
    gps_length = float(table["arc_dense"][-1])
    ratios = np.array([gps_length / lap.integrated_distance for lap in speed_laps])
    ratio = float(np.median(ratios))
    # a wheel-speed scale error stretches every lap, and every part of a lap, by one factor
    stretch = table["arc_dense"] - table["u_dense"] * gps_length / session.period
    bend = float(np.ptp(stretch)) / gps_length
    spread = float(np.ptp(ratios))
    consistent = (bend < SCALE_CONSISTENCY and spread < SCALE_CONSISTENCY
                  and line.noise_m < GPS_NOISE_WARN_M)
    numbers = ", ".join(str(lap.number) for lap in speed_laps)
    off = [lap for lap, lap_ratio in zip(speed_laps, ratios) if abs(lap_ratio - 1.0) > DISTANCE_AGREE]
    for lap in speed_laps:
        lap.gps_path_length = gps_length
        lap.gps_noise_m = line.noise_m
    if not off:
        return
    integrated = ", ".join(f"{lap.integrated_distance:.1f}" for lap in off)
    laps_text = f"lap{'s' if len(off) > 1 else ''} {', '.join(str(lap.number) for lap in off)}"
    if consistent:
        message = (f"{laps_text}: integrated speed gives {integrated} m, the smoothed GPS line {gps_length:.1f} m, "
                   f"by one factor on every lap ({numbers}) and along the lap: speed and distance scaled by "
                   f"{ratio:.4f} as a wheel-speed scale error (check the tyre circumference / speed unit)")
        for lap in off:
            lap.data["distance"] *= ratio
            lap.data["speed"] *= ratio
            lap.distance_scale = ratio
            lap.distance_source = "speed scaled to GPS"
    else:
        message = (f"{laps_text}: integrated speed gives {integrated} m, the smoothed GPS line {gps_length:.1f} m "
                   f"({100 * (ratio - 1):+.1f} %), not by one constant factor (laps differ by {100 * spread:.1f} %, "
                   f"along the lap by {100 * bend:.1f} %): distance kept from speed; check the speed channel "
                   f"and the GPS")
    for lap in off[1:]:
        lap.warnings.append(message)
    warn_lap(off[0], message)


def _inertial_samples(session: LogSession, table) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Curvature samples of every lap from lat_acc / v^2 and yaw rate / v: channel -> (s, curvature, weight).

    s is the position on the GPS line [m]; the weight is the inverse variance of the sample's
    curvature (the sensor's white noise, estimated from its second differences, over v^2 or
    v), so slow corners count less per sample than fast ones.
    """
    out: dict[str, list] = {}
    for lap, _, _, _ in session.gps_laps():
        data = lap.data
        if "speed" not in data:
            continue
        v = data["speed"].to_numpy(float)
        u = np.clip(data["distance"].to_numpy(float) / lap.length, 0.0, 1.0 - 1e-9) * session.period
        arc = np.interp(u, table["u_dense"], table["arc_dense"])
        moving = np.isfinite(v) & (v > INERTIAL_MIN_SPEED)
        for channel, power in (("lat_acc", 2), ("yaw_rate", 1)):
            if channel not in data:
                continue
            signal = data[channel].to_numpy(float)
            ok = moving & np.isfinite(signal)
            if ok.sum() < 10:
                continue
            second = np.diff(signal[np.isfinite(signal)], 2)   # the signal's own are far smaller
            sigma = max(1.4826 * float(np.median(np.abs(second))) / math.sqrt(6.0), 1e-3)
            out.setdefault(channel, []).append((arc[ok], signal[ok] / v[ok] ** power,
                                                v[ok] ** (2 * power) / sigma ** 2))
    return {c: tuple(np.concatenate(part) for part in zip(*pieces)) for c, pieces in out.items()}


def _binned(arc: np.ndarray, values: np.ndarray, weights: np.ndarray, h: float, n: int):
    """Weighted mean of the samples in each grid cell (NaN where none) and the cells' total weight."""
    cells = np.rint(arc / h).astype(int) % n
    total = np.bincount(cells, weights, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(total > 0, np.bincount(cells, weights * values, n) / total, np.nan), total


_CHANNEL_TEXT = {"lat_acc": "lat_acc / speed^2", "yaw_rate": "yaw rate / speed"}


def _inertial_curvature(lap: Lap, session: LogSession, line, table, s: np.ndarray, k_line: np.ndarray):
    """Inertial curvature on s that agrees with the GPS line, and its noise spectral density.

    Each channel is compared with the GPS curvature at wavelengths over ~100 m (the channel
    filtered as the GPS line is): a channel off by more than INERTIAL_AGREE is not used (a
    warning names the factor); one within it is calibrated to the GPS (a mounting or unit
    scale; warned above 5 %).  The samples of the channels kept are smoothed together by a
    weighted periodic spline whose smoothing GCV chooses.  Returns (curvature or None, psd).
    """

    h = float(s[1] - s[0])
    length = h * s.size
    kept = []
    reference = _lowpass(k_line, h, CHECK_WAVELENGTH_M)
    for channel, (arc, kappa, weight) in _inertial_samples(session, table).items():
        binned, _ = _binned(arc, kappa, weight, h, s.size)
        has = np.isfinite(binned)
        if has.sum() < 10:
            continue
        filled = np.interp(s, s[has], binned[has], period=length)   # cells between samples
        seen = _lowpass(_lowpass(filled, h, line.cutoff_m), h, CHECK_WAVELENGTH_M)
        # the GPS curvature is the noisier of the two: regress it on the channel (not the reverse,
        # which would shrink the factor by the GPS noise)
        ratio = float(np.sum(seen ** 2) / np.sum(reference * seen)) if np.sum(reference * seen) > 0 else \
            float(np.sum(reference * seen) / max(np.sum(reference ** 2), 1e-30))
        what = _CHANNEL_TEXT[channel]
        if not INERTIAL_AGREE[0] <= ratio <= INERTIAL_AGREE[1]:
            warn_lap(lap, f"lap {lap.number}: {what} is {ratio:.2f} times the GPS curvature (expected 1): not used "
                       f"for the circuit; check the channel's sign and unit"
                       + (" (AiM logs it positive to the right)" if ratio < 0 else ""))
            continue
        if abs(ratio - 1.0) > INERTIAL_CALIBRATE:
            warn_lap(lap, f"lap {lap.number}: {what} is {ratio:.2f} times the GPS curvature: calibrated to the GPS "
                       f"for the circuit (sensor mounting or scale)")
        else:
            ratio = 1.0   # within what the GPS can tell: the sensor's own scale is the better one
        kept.append((arc, kappa / ratio, weight * ratio ** 2))
    if not kept:
        return None, 0.0
    arc, kappa, weight = (np.concatenate(part) for part in zip(*kept))
    nodes, _ = smooth_closed_samples(arc, kappa, weight, length)
    smoothed = np.interp(s, np.arange(nodes.size) * (length / nodes.size), nodes, period=length)
    _, cell_weight = _binned(arc, kappa, weight, h, s.size)
    psd_cells = h / cell_weight[cell_weight > 0]
    corners = (np.abs(k_line) > 1.0 / 150.0)[cell_weight > 0]
    psd = float(np.median(psd_cells[corners] if corners.sum() > 10 else psd_cells))
    return smoothed, psd


def _lowpass(values: np.ndarray, h: float, wavelength: float) -> np.ndarray:
    w = 2.0 * np.pi * np.fft.rfftfreq(values.size, h)
    return np.fft.irfft(np.fft.rfft(values) / (1.0 + (w * wavelength / (2 * np.pi)) ** 4), n=values.size)


def track_from_gps(session: LogSession, lap: Lap, ds: float, track_name: str, rms_m: float | None) -> "Track":
    src = source_name(lap.source)
    line = session.line(rms_m)
    if line.noise_m > GPS_NOISE_ERROR_M:
        raise TrackError(f"{src}: GPS positions scatter {line.noise_m:.1f} m per axis around the smoothed line "
                         f"(a usable receiver: under {GPS_NOISE_WARN_M:.0f} m): no circuit from this GPS; "
                         f"give the circuit with --track")
    if line.noise_m > GPS_NOISE_WARN_M:
        warn_lap(lap, f"lap {lap.number}: GPS position noise {line.noise_m:.1f} m per axis (usually under "
                   f"{GPS_NOISE_WARN_M:.0f} m): apexes of the circuit are doubtful; prefer --track")
    if line.outliers:
        warn_lap(lap, f"lap {lap.number}: {line.outliers} GPS fixes up to {line.largest_outlier_m:.0f} m off the "
                   f"line dropped as receiver jumps; check the GPS antenna/fix if this is frequent")
    line_track, table = track_from_line(line, ds, name=track_name)
    s, k_line = line_track.s, line_track.curvature
    curvature = k_line
    k_in, psd = _inertial_curvature(lap, session, line, table, s, k_line)
    if k_in is not None:
        line_psd = line.noise_m ** 2 * line.period / max(line.points, 1)
        curvature, _ = fuse_curvature(s, k_line, line.cutoff_m, line_psd, k_in, psd)
    _plausibility(lap, s, curvature, line_track.length)
    elevation = None
    data = lap.data
    if "altitude" in data:
        z = data["altitude"].to_numpy(float)
        ok = np.isfinite(z)
        if ok.sum() >= 10:
            u = np.clip(data["distance"].to_numpy(float) / lap.length, 0.0, 1.0 - 1e-9) * session.period
            where = np.interp(u, table["u_dense"], table["arc_dense"])
            elevation = elevation_profile(where[ok], z[ok], s, line_track.length)
    return Track(track_name, s, curvature, elevation, line_track.x, line_track.y, closed=True)


#: a logged lap this much longer or shorter than a given circuit is warned about
TRACK_LENGTH_WARN = 0.01


def check_lap_against_track(lap: Lap, track_length: float, *, refused_above: float | None = None) -> None:
    """LapsimWarning when the lap's distance differs from a given circuit's length by over 1 %.

    Comparisons rescale the distance a little and refuse a large mismatch (``refused_above``,
    relative: no warning then, the caller's error says it); in between the numbers are made,
    but the speed channel's scale or the circuit file is probably off.
    """
    mismatch = abs(lap.length / float(track_length) - 1.0)
    if mismatch <= TRACK_LENGTH_WARN or (refused_above is not None and mismatch > refused_above):
        return
    ratio = lap.length / float(track_length)
    hint = (f"the GPS line of the log is {lap.gps_path_length:.0f} m" if lap.gps_path_length else
            "the log has no GPS to check it")
    warn_lap(lap, f"lap {lap.number}: the logged lap is {lap.length:.0f} m, the circuit given {track_length:.0f} m "
               f"({100 * (ratio - 1):+.1f} %; {hint}): check the --track file and the speed channel's scale")


def _plausibility(lap: Lap, s: np.ndarray, curvature: np.ndarray, length: float) -> None:
    """Warnings for a circuit from a log that cannot be right (see the module docstring)."""
    if "speed" in lap.data:
        v = interp_column(s * lap.length / length, lap.data["distance"].to_numpy(float),
                          lap.data["speed"].to_numpy(float))
        g_lat = np.where(np.isfinite(v), v, 0.0) ** 2 * np.abs(curvature) / G0
        worst = int(np.argmax(g_lat))
        if g_lat[worst] > IMPLAUSIBLE_LATERAL_G:
            warn_lap(lap, f"lap {lap.number}: the circuit has a {1 / abs(curvature[worst]):.1f} m radius at "
                       f"{s[worst]:.0f} m where the car does {v[worst] * KMH:.0f} km/h ({g_lat[worst]:.1f} g): "
                       f"a GPS glitch; raise --gps-smoothing or give --track")
    if lap.distance_source != "gps" and abs(length / lap.length - 1.0) > DISTANCE_MISMATCH_WARN:
        warn_lap(lap, f"lap {lap.number}: the circuit from the GPS is {length:.0f} m, the lap's distance "
                   f"{lap.length:.0f} m ({100 * (length / lap.length - 1):+.1f} %): check the speed channel "
                   f"(unit, wheel scale) or the GPS")
