"""Circuits as curvature against distance (paper section 2.6), from arcs, XY lines or GPS.

A Track is sampled on a uniform distance grid. For a closed lap the grid does not repeat the
start point: s runs 0 .. length - ds and every operation wraps around.
"""

from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import interpolate, optimize, sparse
from scipy.sparse import linalg as sparse_linalg

from lapsim.errors import TrackError

__all__ = [
    "Track",
    "EXAMPLE_TRACK",
    "load_track",
    "track_from_segments",
    "track_from_xy",
    "track_from_latlon",
    "local_tangent_plane",
    "ClosedLineFit",
    "fit_closed_line",
    "fuse_curvature",
    "track_from_line",
    "remove_lap_drift",
]

EXAMPLE_TRACK = Path(__file__).resolve().parents[1] / "data" / "example_circuit.csv"

SEGMENT_TYPES = {"straight": 0, "left": 1, "right": -1}   # sign of the curvature
WGS84_A = 6378137.0                 # m, semi-major axis
WGS84_F = 1.0 / 298.257223563       # flattening
GPS_GAP_TOLERANCE_M = 50.0          # a GPS lap never closes exactly
GPS_NODE_STEP_M = 0.5               # m, node spacing of the GPS line smoother (linear pieces)
GPS_CUTOFF_RANGE_M = (5.0, 400.0)   # m, wavelengths between which the GPS smoothing is chosen
                                    # (below ~10 node steps linear pieces leave a curvature ripple)
GPS_OUTLIER_M = 5.0                 # m: a fix this far (and 8 sigma) off the smoothed line is a glitch
ELEVATION_WINDOW_M = 25.0           # altitude smoothing, so that grade() is not GPS noise
MAX_LAP_LENGTH_M = 100_000.0        # longer than any circuit (Isle of Man TT: 60.7 km); a typo beyond
MAX_GRID_POINTS = 1_000_000         # 8 MB an array (the spline fit's is 8 times denser); more helps no one


@dataclass(frozen=True, eq=False)
class Track:
    """Signed curvature (left positive) on a uniform distance grid, plus optional geometry."""

    name: str
    s: np.ndarray
    curvature: np.ndarray
    elevation: np.ndarray | None = None
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    closed: bool = True

    def __post_init__(self):
        s = _frozen_array(self.s, "s", self.name)
        if s.size < 2:
            raise TrackError(f"track {self.name!r}: needs at least 2 grid points (got {s.size})")
        step = np.diff(s)
        ds = (s[-1] - s[0]) / (s.size - 1)
        if s[0] != 0 or not ds > 0 or not np.allclose(step, ds, rtol=1e-6, atol=1e-9):
            raise TrackError(f"track {self.name!r}: s must be a uniform grid starting at 0")
        object.__setattr__(self, "s", s)
        for field in ("curvature", "elevation", "x", "y"):
            value = getattr(self, field)
            if value is None:
                if field == "curvature":
                    raise TrackError(f"track {self.name!r}: curvature is required")
                continue
            value = _frozen_array(value, field, self.name)
            if value.shape != s.shape:
                raise TrackError(f"track {self.name!r}: {field} has {value.size} points, s has {s.size}")
            object.__setattr__(self, field, value)
        if (self.x is None) != (self.y is None):
            raise TrackError(f"track {self.name!r}: give both x and y or neither")

    @property
    def ds(self) -> float:
        """Grid step [m]."""
        return float((self.s[-1] - self.s[0]) / (self.s.size - 1))

    @property
    def length(self) -> float:
        """Lap length [m]: a closed lap includes the step from the last point back to the start."""
        return float(self.s[-1] + self.ds) if self.closed else float(self.s[-1])

    def resampled(self, ds: float) -> "Track":
        """Linear resampling; ds is adjusted slightly so that it divides the lap length."""
        ds = _positive(ds, "ds", TrackError)
        if self.closed:
            _check_grid(self.length, ds, self.name)
            n = max(2, round(self.length / ds))
            s_new = np.arange(n) * (self.length / n)
            period = self.length
        else:
            _check_grid(self.length, ds, self.name)
            n = max(1, round(self.length / ds))
            s_new = np.linspace(0.0, self.length, n + 1)
            period = None

        def resample(values):
            return None if values is None else np.interp(s_new, self.s, values, period=period)

        return Track(self.name, s_new, resample(self.curvature), resample(self.elevation),
                     resample(self.x), resample(self.y), self.closed)

    def grade(self) -> np.ndarray:
        """d(elevation)/ds [-] (tan of the slope); zeros without elevation."""
        if self.elevation is None:
            return np.zeros_like(self.s)
        return _derivative(self.elevation, self.ds, self.closed)

    def heading(self) -> np.ndarray:
        """Direction of travel [rad], continuous: from x, y when known, else the integral of curvature."""
        if self.x is not None:
            dx = _derivative(self.x, self.ds, self.closed)
            dy = _derivative(self.y, self.ds, self.closed)
            return np.unwrap(np.arctan2(dy, dx))
        k = self.curvature
        return np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * self.ds)])


def _frozen_array(values, field: str, name: str) -> np.ndarray:
    try:
        array = np.array(values, dtype=float).reshape(-1) if np.ndim(values) <= 1 else None
    except (TypeError, ValueError):
        array = None
    if array is None:
        raise TrackError(f"track {name!r}: {field} must be a 1-D array of numbers")
    if not np.all(np.isfinite(array)):
        raise TrackError(f"track {name!r}: {field} contains NaN or inf")
    array.setflags(write=False)
    return array


def _derivative(values: np.ndarray, ds: float, closed: bool) -> np.ndarray:
    """Central differences; a closed lap wraps around instead of using one-sided ends."""
    if closed:
        return (np.roll(values, -1) - np.roll(values, 1)) / (2.0 * ds)
    return np.gradient(values, ds)


def _positive(value, name: str, error=TrackError) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{name} must be a number (got {value!r})")
    if not (math.isfinite(value) and value > 0):
        raise error(f"{name} must be > 0 and finite (got {value!r})")
    return float(value)


def _check_grid(length: float, ds: float, name: str) -> None:
    """TrackError for a lap no circuit has, or a grid of ``length / ds`` points too large for memory (a 1e9 m segment used to end in MemoryError or the OOM killer)."""
    if not length <= MAX_LAP_LENGTH_M:
        raise TrackError(f"track {name!r}: lap length {length:.6g} m is longer than any circuit "
                         f"(limit {MAX_LAP_LENGTH_M / 1000:.0f} km): check the lengths and their units")
    n = length / ds
    if not n <= MAX_GRID_POINTS:
        raise TrackError(f"track {name!r}: a {length:.0f} m lap at ds = {ds:g} m needs {n:.3g} grid points "
                         f"(limit {MAX_GRID_POINTS:.0e}): use a larger ds")


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise TrackError(f"{name} must be an integer >= 1 (got {value!r})")
    return int(value)


# --------------------------------------------------------------------------- arcs and straights


def track_from_segments(types, lengths_m, radii_m, *, upsample=16, window=20,
                        straight_radius_m=600.0, base_step_m=16.0, name="") -> Track:
    """The paper's "rolling mean track data": constant-radius arcs and straights, smoothed.

    Each segment is sampled at about ``base_step_m`` (at least once), linearly upsampled
    ``upsample`` times and smoothed by a centred rolling mean of ``window`` samples that wraps
    around the lap. As in the paper the radius magnitude is averaged (straights count as
    ``straight_radius_m``); the left/right sign comes from the averaged turn direction, so a
    left-right flick does not average the radius through zero. x, y are the exact geometry of
    the arcs and straights (without the smoothing), which closes if the layout does.
    """
    upsample, window = _count(upsample, "upsample"), _count(window, "window")
    straight_radius = _positive(straight_radius_m, "straight_radius_m")
    base_step = _positive(base_step_m, "base_step_m")
    types, lengths, radii = list(types), list(lengths_m), list(radii_m)
    if not len(types) == len(lengths) == len(radii):
        raise TrackError(f"track {name!r}: types, lengths_m and radii_m differ in length "
                         f"({len(types)}, {len(lengths)}, {len(radii)})")
    if not types:
        raise TrackError(f"track {name!r}: no segments")

    direction, length, radius = [], [], []
    for i, (kind, seg_length, seg_radius) in enumerate(zip(types, lengths, radii), start=1):
        where = f"track {name!r} segment {i}"
        kind_key = str(kind).strip().lower()
        if kind_key not in SEGMENT_TYPES:
            raise TrackError(f"{where}: unknown type {kind!r} (expected straight, left or right)")
        length.append(_positive(seg_length, f"{where}: length_m"))
        direction.append(SEGMENT_TYPES[kind_key])
        radius.append(straight_radius if kind_key == "straight"
                      else _positive(seg_radius, f"{where}: radius_m"))
    direction, length, radius = map(np.asarray, (direction, length, radius))
    starts = np.concatenate([[0.0], np.cumsum(length)])
    lap = float(starts[-1])
    _check_grid(lap, base_step / upsample, name)

    # Coarse piecewise-constant samples at the centres of equal cells of each segment.
    cells = np.maximum(1, np.round(length / base_step).astype(int))
    coarse_s = np.concatenate([starts[i] + (np.arange(c) + 0.5) * length[i] / c
                               for i, c in enumerate(cells)])
    segment_of = np.repeat(np.arange(length.size), cells)

    n = max(2, round(lap * upsample / base_step))
    s = np.arange(n) * (lap / n)
    fine_radius = np.interp(s, coarse_s, radius[segment_of], period=lap)
    fine_direction = np.interp(s, coarse_s, direction[segment_of].astype(float), period=lap)
    mean_radius = _circular_rolling_mean(fine_radius, window)
    sign = np.where(_circular_rolling_mean(fine_direction, window) >= 0.0, 1.0, -1.0)

    x, y = _arc_geometry(s, starts, direction / np.where(direction == 0, np.inf, radius))
    return Track(name, s, sign / mean_radius, x=x, y=y, closed=True)


def _circular_rolling_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Centred pandas rolling mean on a closed lap: the ends borrow from each other."""
    if window == 1:
        return values.copy()
    pad = window
    padded = np.pad(values, pad, mode="wrap")
    rolled = pd.Series(padded).rolling(window, center=True).mean().to_numpy()
    return rolled[pad:pad + values.size]


def _arc_geometry(s: np.ndarray, starts: np.ndarray, curvature: np.ndarray):
    """Exact x, y at distances s along consecutive constant-curvature pieces, starting east at 0, 0."""
    x0 = np.zeros(curvature.size)
    y0 = np.zeros(curvature.size)
    h0 = np.zeros(curvature.size)
    x = y = h = 0.0
    for i, k in enumerate(curvature):
        x0[i], y0[i], h0[i] = x, y, h
        x, y, h = _advance(x, y, h, k, starts[i + 1] - starts[i])
    i = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, curvature.size - 1)
    return _advance(x0[i], y0[i], h0[i], curvature[i], s - starts[i])[:2]


def _advance(x, y, heading, k, distance):
    """Position and heading after ``distance`` along a constant curvature k (0 = straight)."""
    k = np.asarray(k, dtype=float)
    turn = k * distance
    straight = np.abs(turn) < 1e-12
    k_safe = np.where(straight, 1.0, k)
    dx = np.where(straight, distance * np.cos(heading), (np.sin(heading + turn) - np.sin(heading)) / k_safe)
    dy = np.where(straight, distance * np.sin(heading), (np.cos(heading) - np.cos(heading + turn)) / k_safe)
    if np.ndim(dx) == 0:
        return float(x + dx), float(y + dy), float(heading + turn)
    return x + dx, y + dy, heading + turn


# --------------------------------------------------------------------------- XY and GPS lines


def track_from_xy(x, y, *, ds=1.0, smoothing=None, closed=True, gap_tolerance_m=None, name="") -> Track:
    """Track from a centreline or racing line given as points x, y [m].

    A cubic smoothing spline (periodic for a closed loop) is resampled every ``ds`` metres of
    arc length. ``smoothing`` is the RMS distance [m] the spline may stay from the points
    (None or 0: pass through them). Closed loops: points at the end that come back to or past
    the start are dropped; the remaining gap to the first point must not exceed
    ``gap_tolerance_m`` (default: the larger of 20 m and 3 median point spacings).
    """
    fit = _fit_line(x, y, ds=ds, smoothing=smoothing, closed=closed,
                    gap_tolerance_m=gap_tolerance_m, name=name)
    return Track(name, fit["s"], fit["curvature"], x=fit["x"], y=fit["y"], closed=closed)


def track_from_latlon(lat_deg, lon_deg, altitude_m=None, *, ds=1.0, smoothing=None, name="") -> Track:
    """Closed track from a GPS lap: tangent-plane projection, then :func:`track_from_xy`.

    The lap may overlap its start or stop short of it by up to 50 m. ``smoothing`` is the RMS
    distance [m] the line keeps from the points; None (default) chooses it from the data by
    generalised cross-validation (:func:`fit_closed_line`), so a filtered logger's positions
    are nearly interpolated and a noisy receiver's are smoothed just enough. Altitude, if
    given, has its lap drift removed and is put on the grid and smoothed over ~25 m.
    """
    x, y = local_tangent_plane(lat_deg, lon_deg)
    fit = _fit_line(x, y, ds=ds, smoothing="gcv" if smoothing is None else smoothing,
                    closed=True, gap_tolerance_m=GPS_GAP_TOLERANCE_M, name=name)
    elevation = None
    if altitude_m is not None:
        altitude = np.asarray(altitude_m, dtype=float).reshape(-1)
        if altitude.shape != x.shape or not np.all(np.isfinite(altitude)):
            raise TrackError(f"track {name!r}: altitude_m must be finite and match lat/lon "
                             f"({altitude.size} vs {x.size} points)")
        elevation = elevation_profile(fit["s_points"], altitude[fit["kept"]], fit["s"], fit["length"])
    return Track(name, fit["s"], fit["curvature"], elevation, fit["x"], fit["y"], closed=True)


def elevation_profile(s_points, altitude, s, length):
    """Logged altitude at lap positions s_points (ascending) -> smoothed elevation on the closed grid s.

    GPS altitude drifts by metres over a lap; the closing mismatch is spread linearly so the
    wrap-around does not become a cliff in grade(); then a ~25 m centred mean.
    """
    s_points = np.asarray(s_points, dtype=float)
    altitude = np.asarray(altitude, dtype=float)
    altitude = altitude - (altitude[-1] - altitude[0]) * s_points / length
    on_grid = np.interp(s, s_points, altitude, period=length)
    samples = max(1, round(ELEVATION_WINDOW_M / (length / s.size)))
    return _circular_rolling_mean(on_grid, samples | 1)  # odd window: no half-step shift


def local_tangent_plane(lat_deg, lon_deg, lat0=None, lon0=None):
    """East and north [m] of each point in the plane tangent to WGS-84 at (lat0, lon0).

    Exact ECEF rotation (heights taken as zero); the origin defaults to the first point.
    """
    lat = np.asarray(lat_deg, dtype=float).reshape(-1)
    lon = np.asarray(lon_deg, dtype=float).reshape(-1)
    if lat.shape != lon.shape or lat.size == 0:
        raise TrackError(f"latitude and longitude must have the same, nonzero length ({lat.size}, {lon.size})")
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise TrackError("latitude/longitude contain NaN or inf")
    if np.any(np.abs(lat) > 90):
        raise TrackError(f"latitude must be within +-90 deg (got {lat[np.abs(lat) > 90][0]!r})")
    if (lat0 is None) != (lon0 is None):
        raise TrackError("give both lat0 and lon0, or neither")
    lat0 = lat[0] if lat0 is None else float(lat0)
    lon0 = lon[0] if lon0 is None else float(lon0)
    e2 = WGS84_F * (2.0 - WGS84_F)

    def ecef(phi, lam):
        prime_vertical = WGS84_A / np.sqrt(1.0 - e2 * np.sin(phi) ** 2)
        return (prime_vertical * np.cos(phi) * np.cos(lam),
                prime_vertical * np.cos(phi) * np.sin(lam),
                prime_vertical * (1.0 - e2) * np.sin(phi))

    phi0, lam0 = math.radians(lat0), math.radians(lon0)
    X, Y, Z = ecef(np.radians(lat), np.radians(lon))
    X0, Y0, Z0 = ecef(phi0, lam0)
    dX, dY, dZ = X - X0, Y - Y0, Z - Z0
    east = -math.sin(lam0) * dX + math.cos(lam0) * dY
    north = (-math.sin(phi0) * math.cos(lam0) * dX - math.sin(phi0) * math.sin(lam0) * dY
             + math.cos(phi0) * dZ)
    return east, north



def latlon_from_tangent_plane(east_m, north_m, lat0: float, lon0: float):
    """Inverse of :func:`local_tangent_plane` about (lat0, lon0), to well under a millimetre.

    Starts from the local meridian and prime-vertical radii and corrects with the exact
    forward projection; two corrections suffice for a circuit-sized area.
    """
    east = np.asarray(east_m, dtype=float).reshape(-1)
    north = np.asarray(north_m, dtype=float).reshape(-1)
    e2 = WGS84_F * (2.0 - WGS84_F)
    phi0 = math.radians(lat0)
    meridian = WGS84_A * (1.0 - e2) / (1.0 - e2 * math.sin(phi0) ** 2) ** 1.5
    prime_vertical = WGS84_A / math.sqrt(1.0 - e2 * math.sin(phi0) ** 2)
    lat = lat0 + np.degrees(north / meridian)
    lon = lon0 + np.degrees(east / (prime_vertical * math.cos(phi0)))
    for _ in range(3):
        e, n = local_tangent_plane(lat, lon, lat0, lon0)
        lat = lat + np.degrees((north - n) / meridian)
        lon = lon + np.degrees((east - e) / (prime_vertical * math.cos(phi0)))
    return lat, lon

def _fit_line(x, y, *, ds, smoothing, closed, gap_tolerance_m, name) -> dict:
    """Spline fit and arc-length resampling shared by the XY and GPS routes."""
    x = np.asarray(x, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    ds = _positive(ds, "ds")
    from_data = isinstance(smoothing, str) and smoothing == "gcv"
    rms = 0.0 if smoothing is None or from_data else float(smoothing)
    if not (math.isfinite(rms) and rms >= 0):
        raise TrackError(f"track {name!r}: smoothing must be >= 0 m (got {smoothing!r})")
    if x.shape != y.shape:
        raise TrackError(f"track {name!r}: x and y differ in length ({x.size}, {y.size})")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        bad = int(np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))[0])
        raise TrackError(f"track {name!r}: point {bad + 1} is NaN or inf")

    # Repeated points (a stationary logger) would give zero-length spline steps.
    kept = np.flatnonzero(np.concatenate([[True], np.hypot(np.diff(x), np.diff(y)) > 1e-6]))
    if kept.size < 5:
        raise TrackError(f"track {name!r}: needs at least 5 distinct points (got {kept.size})")
    spacing = float(np.median(np.hypot(np.diff(x[kept]), np.diff(y[kept]))))

    if closed:
        tolerance = max(20.0, 3.0 * spacing) if gap_tolerance_m is None else _positive(
            gap_tolerance_m, "gap_tolerance_m")
        kept = _drop_lap_overlap(x, y, kept, spacing, tolerance)
        gap = float(np.hypot(x[kept[-1]] - x[kept[0]], y[kept[-1]] - y[kept[0]]))
        if gap > tolerance:
            raise TrackError(f"track {name!r}: open loop: the last point is {gap:.1f} m from the first "
                             f"(tolerance {tolerance:.1f} m); pass closed=False for an open course")
        if kept.size < 5:
            raise TrackError(f"track {name!r}: needs at least 5 distinct points (got {kept.size})")
        px = np.append(x[kept], x[kept[0]])   # splprep(per=1) wants the first point repeated
        py = np.append(y[kept], y[kept[0]])
    else:
        px, py = x[kept], y[kept]

    chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(px), np.diff(py)))])
    _check_grid(float(chord[-1]), ds, name)   # before the dense arc-length grid of 8 points per ds
    line = None
    if from_data:
        # the chord of noisy points is only a parameter here; the line's own arc length is the length
        lx, ly = remove_lap_drift(chord[:-1], px[:-1], py[:-1], chord[-1])
        line = fit_closed_line(chord[:-1], lx, ly, chord[-1], name=name)
        curve = line.curve
    elif rms == 0:
        try:
            tck, _ = interpolate.splprep([px, py], u=chord, k=3, s=0, per=int(closed), quiet=1)
        except (ValueError, TypeError) as exc:
            raise TrackError(f"track {name!r}: spline fit failed ({exc})") from None

        def curve(u, der=0):
            return interpolate.splev(u, tck, der=der)
    else:
        curve = _smoothing_curve(chord, px, py, rms, closed)
    fit = _resample_curve(curve, chord[-1], ds, closed, dense_points=16 * px.size)
    fit["kept"] = kept
    fit["line"] = line
    fit["s_points"] = np.interp(chord[:kept.size], fit["u_dense"], fit["arc_dense"])  # where each kept point lies
    return fit


def _resample_curve(curve, u_end, ds, closed, *, dense_points=0) -> dict:
    """Grid s every ~ds metres of arc length along curve(u), 0 <= u <= u_end, with its curvature."""
    dense = np.linspace(0.0, u_end, max(dense_points, int(8 * u_end / ds), 4000))
    dx, dy = curve(dense, 1)
    speed = np.hypot(dx, dy)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(dense))])
    length = float(arc[-1])
    n = max(2, round(length / ds))
    s = np.arange(n) * (length / n) if closed else np.linspace(0.0, length, n + 1)
    u = np.interp(s, arc, dense)
    gx, gy = curve(u)
    d1x, d1y = curve(u, 1)
    d2x, d2y = curve(u, 2)
    curvature = (d1x * d2y - d1y * d2x) / np.hypot(d1x, d1y) ** 3
    return {"s": s, "x": np.asarray(gx), "y": np.asarray(gy), "curvature": curvature,
            "length": length, "u": u, "u_dense": dense, "arc_dense": arc}


def _smoothing_curve(chord, px, py, rms, closed):
    """Cubic smoothing spline x(u), y(u) that stays about ``rms`` metres (RMS, +-3 %) from the points.

    A Reinsch smoothing spline (a knot at every point) rather than FITPACK's splprep(s=...):
    splprep meets the tolerance with as few knots as it can, which leaves a ripple of several
    per cent in the curvature of a clean circle. A closed loop is made periodic by fitting
    half a lap of wrapped points on each side and using the middle lap.
    """
    if closed:
        u, xy, period = chord[:-1], np.column_stack([px[:-1], py[:-1]]), chord[-1]
        pad = u.size // 2
        u_fit = np.concatenate([u[-pad:] - period, u, u[:pad] + period])
        xy_fit = np.concatenate([xy[-pad:], xy, xy[:pad]])
    else:
        u, xy = chord, np.column_stack([px, py])
        u_fit, xy_fit = u, xy

    def fit(lam):
        spline = interpolate.make_smoothing_spline(u_fit, xy_fit, lam=lam)
        return spline, float(np.sqrt(np.mean(np.sum((spline(u) - xy) ** 2, axis=1))))

    # The residual grows with lam: bisect log10(lam) until it matches the requested RMS
    # (unless even the stiffest fit, nearly a straight line, is within it).
    low, high = -6.0, 14.0
    spline, residual = fit(10.0 ** high)
    if residual > rms:
        for _ in range(60):
            middle = 0.5 * (low + high)
            spline, residual = fit(10.0 ** middle)
            if abs(residual / rms - 1.0) < 0.03:
                break
            low, high = (middle, high) if residual < rms else (low, middle)

    def curve(u_eval, der=0):
        values = spline(u_eval, nu=der)
        return values[:, 0], values[:, 1]

    return curve


# --------------------------------------------------------------------------- noisy GPS lines


@dataclass(frozen=True, eq=False)
class ClosedLineFit:
    """A closed line x(u), y(u) smoothed from noisy points, with what the data said about the noise.

    ``u`` is any parameter that grows along the lap and wraps at ``period`` (for a logged lap the
    distance from integrated speed, so several laps fall on one axis).  ``noise_m`` is the
    estimated position noise per axis (residual RMS corrected for the fit's degrees of freedom),
    ``cutoff_m`` the wavelength at which the smoother passes half of a feature (shorter wiggles
    are taken for noise), ``outliers`` the number of points dropped as glitches and
    ``largest_outlier_m`` how far the worst of them was from the line.
    """

    period: float
    nodes_x: np.ndarray
    nodes_y: np.ndarray
    noise_m: float
    cutoff_m: float
    points: int
    outliers: int
    largest_outlier_m: float
    chosen_by: str            # "gcv" or "rms"
    residual_rms_m: float     # RMS distance of the kept points from the line

    def curve(self, u, der: int = 0):
        """x, y (or their ``der``-th derivatives by u) at parameter u: periodic cubic through the nodes."""
        spline = self._spline()
        values = spline(np.mod(np.asarray(u, dtype=float), self.period), der)
        return values[..., 0], values[..., 1]

    def _spline(self):
        cached = self.__dict__.get("_cached_spline")
        if cached is None:
            n = self.nodes_x.size
            knots = np.arange(n + 1) * (self.period / n)
            values = np.column_stack([np.append(self.nodes_x, self.nodes_x[0]),
                                      np.append(self.nodes_y, self.nodes_y[0])])
            cached = interpolate.CubicSpline(knots, values, bc_type="periodic")
            object.__setattr__(self, "_cached_spline", cached)
        return cached


def _interpolation_matrix(u, n, h):
    """Sparse matrix that interpolates n periodic nodes h apart linearly at parameters u."""
    pos = np.mod(u, n * h) / h
    left = np.floor(pos).astype(int) % n
    frac = pos - np.floor(pos)
    rows = np.arange(u.size)
    return sparse.csr_matrix((np.concatenate([1.0 - frac, frac]),
                              (np.concatenate([rows, rows]), np.concatenate([left, (left + 1) % n]))),
                             shape=(u.size, n))


class _PeriodicSmoother:
    """Penalised least squares on a periodic grid of nodes (Eilers' P-spline with linear pieces).

    Minimises sum |p_i - B f|^2 + lam sum (second difference of f)^2: the discrete form of a
    cubic smoothing spline, solved as one sparse banded system per lam, so that lam can be
    chosen by generalised cross-validation over thousands of points in well under a second
    (scipy's make_smoothing_spline needs tens of seconds for its own GCV at this size).
    """

    def __init__(self, u, xy, period, node_step, weights=None):
        n = max(16, int(round(period / node_step)))
        self.n, self.h, self.period = n, period / n, period
        self.B = _interpolation_matrix(u, n, self.h)
        self.xy = xy.reshape(len(u), -1)
        # weights: inverse noise variance of each point, normalised to a mean of 1
        self.w = np.ones(len(u)) if weights is None else np.asarray(weights, dtype=float) / np.mean(weights)
        W = sparse.diags(self.w)
        self.BtB = (self.B.T @ W @ self.B).tocsc()
        self.Bty = self.B.T @ (self.w[:, None] * self.xy)
        second = (sparse.diags([1.0, -2.0, 1.0], [-1, 0, 1], shape=(n, n), format="lil"))
        second[0, n - 1] = 1.0
        second[n - 1, 0] = 1.0
        second = second.tocsr()
        self.P = (second.T @ second).tocsc()
        self.density = len(u) / n          # points per node
        self._probes = np.random.default_rng(0).choice([-1.0, 1.0], size=(n, 24))

    def lam_for_cutoff(self, cutoff_m):
        """lam whose half-power wavelength is cutoff_m: H = 1/(1 + lam/density (w h)^4) = 1/2."""
        return self.density * (cutoff_m / (2.0 * math.pi * self.h)) ** 4

    def cutoff_for_lam(self, lam):
        return 2.0 * math.pi * self.h * (lam / self.density) ** 0.25

    def fit(self, lam):
        lu = sparse_linalg.splu((self.BtB + lam * self.P).tocsc())
        nodes = lu.solve(np.asarray(self.Bty))
        residual = self.xy - self.B @ nodes
        return nodes, residual, lu

    def trace(self, lu):
        """Hutchinson estimate of trace(hat matrix) = trace((B'WB + lam P)^-1 B'WB)."""
        z = self._probes
        return float(np.mean(np.sum(z * lu.solve(np.asarray(self.BtB @ z)), axis=0)))

    def gcv(self, lam):
        nodes, residual, lu = self.fit(lam)
        m = residual.size                 # scalar observations (every axis)
        df = residual.shape[1] * self.trace(lu)
        rss = float(np.sum(self.w[:, None] * residual ** 2))
        return m * rss / max(m - df, 1.0) ** 2, nodes, residual, df


def smooth_closed_samples(u, values, weights, period, *, node_step=GPS_NODE_STEP_M):
    """Weighted periodic smoothing of scalar samples (e.g. curvature) with the smoothing chosen by GCV.

    Returns (node values on ``period / n`` steps from 0, half-power cutoff wavelength [m]).
    """
    smoother = _PeriodicSmoother(np.asarray(u, dtype=float), np.asarray(values, dtype=float),
                                 _positive(period, "period"), node_step, weights)
    nodes, _, lam, _, _ = _choose_smoothing(smoother, None)
    return nodes[:, 0], smoother.cutoff_for_lam(lam)


def fit_closed_line(u, x, y, period, *, rms_m=None, node_step=GPS_NODE_STEP_M, name="") -> ClosedLineFit:
    """Smooth a closed line through noisy points, choosing the smoothing from the data.

    Parameters
    ----------
    u : array_like
        Parameter of each point along the lap [m], e.g. lap distance from integrated speed;
        values wrap at ``period`` so several laps may be stacked.
    x, y : array_like
        Positions [m] (east, north).
    period : float
        Lap length in the units of u [m].
    rms_m : float, optional
        Override: the RMS distance [m] the line keeps from the points.  None chooses the
        smoothing by generalised cross-validation, which estimates the noise from the data.
    node_step : float
        Node spacing of the smoother [m].
    name : str
        Track name for error messages.

    Returns
    -------
    ClosedLineFit

    Notes
    -----
    Points more than ``GPS_OUTLIER_M`` and 8 noise sigmas off the first fit are dropped as
    glitches (a receiver jump) and the fit is repeated; TrackError when more than 2 % of the
    points are such glitches, since the line would then be the glitches' average.
    """
    u = np.asarray(u, dtype=float).reshape(-1)
    xy = np.column_stack([np.asarray(x, dtype=float).reshape(-1), np.asarray(y, dtype=float).reshape(-1)])
    period = _positive(period, "period")
    if not (u.size == xy.shape[0] and np.all(np.isfinite(u)) and np.all(np.isfinite(xy))):
        raise TrackError(f"track {name!r}: u, x, y must be finite and of the same length")
    if u.size < 16:
        raise TrackError(f"track {name!r}: needs at least 16 GPS points (got {u.size})")
    keep = np.ones(u.size, dtype=bool)
    outlier_distance = 0.0
    for _ in range(3):
        smoother = _PeriodicSmoother(u[keep], xy[keep], period, node_step)
        nodes, residual, lam, chosen, df = _choose_smoothing(smoother, rms_m)
        m = residual.size
        noise = math.sqrt(float(np.sum(residual ** 2)) / max(m - df, 1.0))
        # robust scale: a glitch must not inflate the sigma it is judged by
        robust = 1.4826 * float(np.median(np.abs(residual)))
        off = np.hypot(*(xy - _interpolation_matrix(u, smoother.n, smoother.h) @ nodes).T)
        bad = off > max(GPS_OUTLIER_M, 8.0 * robust)
        if not np.any(bad & keep) and np.array_equal(~bad, keep):
            break
        if bad.sum() > 0.02 * u.size:
            raise TrackError(f"track {name!r}: {int(bad.sum())} of {u.size} GPS points lie more than "
                             f"{max(GPS_OUTLIER_M, 8.0 * robust):.1f} m off the smoothed line (up to "
                             f"{off.max():.0f} m): the GPS jumps too often for a circuit; pass --track")
        keep = ~bad
        outlier_distance = float(off[bad].max()) if bad.any() else 0.0
    residual_rms = float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))
    return ClosedLineFit(period, nodes[:, 0].copy(), nodes[:, 1].copy(), noise, smoother.cutoff_for_lam(lam),
                         int(keep.sum()), int((~keep).sum()), outlier_distance, chosen, residual_rms)


def fuse_curvature(s, line_curvature, line_cutoff_m, line_noise_psd, inertial_curvature, inertial_psd):
    """Curvature from a smoothed GPS line fused with inertial curvature (a_y/v^2, r/v) on a closed lap.

    Parameters
    ----------
    s : ndarray
        Uniform closed grid [m].
    line_curvature : ndarray
        Curvature of the GPS line on s [1/m], smoothed by the line's filter
        H(w) = 1 / (1 + (w / w_c)^4), w_c = 2 pi / ``line_cutoff_m``.
    line_noise_psd : float
        Spectral density of the lateral GPS position noise along the lap [m^2 / (1/m)], i.e.
        noise variance per axis divided by points per metre; its curvature noise is that
        times w^4.
    inertial_curvature : ndarray
        Inertial curvature on s [1/m]; NaN where there is none (standing still, no channel).
    inertial_psd : float
        Spectral density of its (white) noise [(1/m)^2 / (1/m)].

    Returns
    -------
    curvature : ndarray
    crossover_m : float
        Wavelength below which the inertial channel carries more weight than the GPS.

    Notes
    -----
    The blend is the Wiener weight of two measurements of one curvature:
    W = S_inertial / (S_inertial + S_gps w^4) on the GPS, 1 - W on the inertial channel.
    Because the GPS curvature is already filtered by H, what is fused is
    k = k_in + W (k_gps - H k_in): exact for the true curvature whatever W is, and W only
    decides which noise is let through.  W(0) = 1, so the heading change over the lap, and
    with it the closing of the lap, comes from the GPS alone: accelerometer bias, banking
    and a yaw-rate offset cannot make the heading drift.
    """
    s = np.asarray(s, dtype=float)
    k_line = np.asarray(line_curvature, dtype=float)
    k_in = np.asarray(inertial_curvature, dtype=float).copy()
    missing = ~np.isfinite(k_in)
    k_in[missing] = k_line[missing]   # no inertial data here: the GPS line stands in for it
    if not (line_noise_psd > 0 and inertial_psd > 0):
        return (k_line.copy(), math.inf) if not inertial_psd > 0 else (k_in, 0.0)
    h = (s[-1] - s[0]) / (s.size - 1)
    w = 2.0 * math.pi * np.fft.rfftfreq(s.size, h)
    w_cross = (inertial_psd / line_noise_psd) ** 0.25
    weight = 1.0 / (1.0 + (w / w_cross) ** 4)
    line_filter = 1.0 / (1.0 + (w * line_cutoff_m / (2.0 * math.pi)) ** 4)
    blend = np.fft.irfft(weight * (np.fft.rfft(k_line) - line_filter * np.fft.rfft(k_in)), n=s.size)
    return k_in + blend, 2.0 * math.pi / w_cross


def track_from_line(line: ClosedLineFit, ds: float = 1.0, *, name: str = "") -> tuple[Track, dict]:
    """A closed Track along a :class:`ClosedLineFit`, resampled every ~ds metres of arc length.

    Also returns the resampling table (``u`` of each grid point, ``u_dense``/``arc_dense`` to
    map the line's parameter to arc length).
    """
    ds = _positive(ds, "ds")
    fit = _resample_curve(line.curve, line.period, ds, True, dense_points=int(8 * line.period / min(ds, 1.0)))
    return Track(name, fit["s"], fit["curvature"], x=fit["x"], y=fit["y"], closed=True), fit


def remove_lap_drift(u, x, y, period, *, window_m=15.0):
    """Spread the mismatch between a single lap's end and its start linearly over the lap.

    A GPS fix wanders by decimetres over a lap, so the line where the lap ends is not quite
    where it began; left in, the mismatch is a kink at the start line that the closed spline
    turns into a curvature spike.  The points within ``window_m`` either side of the start
    (the tail of the lap moved to negative u) are fitted by one cubic in u plus a step for the
    tail: the step is the mismatch, and ``step * u / period`` is added to every point (u
    ascending, 0 <= u < period).  A lap that closes exactly is returned unchanged.
    """
    u, x, y = (np.asarray(a, dtype=float) for a in (u, x, y))
    head, tail = u <= u[0] + window_m, u >= period - window_m
    if head.sum() < 3 or tail.sum() < 3 or np.any(head & tail):
        return x, y
    w = np.concatenate([u[head], u[tail] - period])
    design = np.column_stack([np.ones_like(w), w, w ** 2, w ** 3,
                              np.concatenate([np.zeros(head.sum()), np.ones(tail.sum())])])
    if design.shape[0] <= design.shape[1]:
        return x, y
    steps = [np.linalg.lstsq(design, np.concatenate([v[head], v[tail]]), rcond=None)[0][-1] for v in (x, y)]
    fraction = u / period
    return x - steps[0] * fraction, y - steps[1] * fraction


def _choose_smoothing(smoother, rms_m):
    """(nodes, residual, lam, how, degrees of freedom) by GCV, or to a requested RMS distance."""
    lo, hi = (math.log(c) for c in GPS_CUTOFF_RANGE_M)
    if rms_m is None:
        grid = np.linspace(lo, hi, 13)
        scores = [smoother.gcv(smoother.lam_for_cutoff(math.exp(g)))[0] for g in grid]
        k = int(np.argmin(scores))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        best = optimize.minimize_scalar(lambda g: smoother.gcv(smoother.lam_for_cutoff(math.exp(g)))[0],
                                        bounds=(a, b), method="bounded", options={"xatol": 0.01})
        lam = smoother.lam_for_cutoff(math.exp(best.x))
        _, nodes, residual, df = smoother.gcv(lam)
        return nodes, residual, lam, "gcv", df
    rms = float(rms_m)
    if not (math.isfinite(rms) and rms > 0):
        raise TrackError(f"GPS smoothing must be > 0 m RMS (got {rms_m!r})")

    def distance(g):
        _, residual, _ = smoother.fit(smoother.lam_for_cutoff(math.exp(g)))
        return float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))

    if distance(lo) >= rms:
        g = lo
    elif distance(hi) <= rms:
        g = hi
    else:
        g = optimize.brentq(lambda g: distance(g) - rms, lo, hi, xtol=1e-3)
    lam = smoother.lam_for_cutoff(math.exp(g))
    _, nodes, residual, df = smoother.gcv(lam)
    return nodes, residual, lam, "rms", df


def _drop_lap_overlap(x, y, kept, spacing, tolerance):
    """Drop trailing points that have come back over the start line (a logged lap overlaps it).

    A point counts as overlap while it lies ahead of the first point (or within half a spacing
    behind it) along the start direction, less than ``tolerance`` to the side of it, and within
    the first tenth of the lap. A periodic spline through such points would fold back on itself.
    """
    tx, ty = x[kept[1]] - x[kept[0]], y[kept[1]] - y[kept[0]]
    norm = math.hypot(tx, ty)
    tx, ty = tx / norm, ty / norm
    path = float(np.sum(np.hypot(np.diff(x[kept]), np.diff(y[kept]))))
    end = kept.size
    while end > 3:
        dx, dy = x[kept[end - 1]] - x[kept[0]], y[kept[end - 1]] - y[kept[0]]
        ahead, aside = dx * tx + dy * ty, -dx * ty + dy * tx
        if -0.5 * spacing < ahead < 0.1 * path and abs(aside) <= tolerance:
            end -= 1
        else:
            break
    return kept[:end]


# --------------------------------------------------------------------------- files


def load_track(path: str | os.PathLike) -> Track:
    """Read a circuit CSV, telling the layout by its header.

    ``type,length_m,radius_m``: arcs and straights (:func:`track_from_segments`);
    ``x_m,y_m[,...]``: a closed XY line, e.g. the TUMFTM racetrack-database (``# x_m,y_m,...``);
    ``lat_deg,lon_deg[,altitude_m]``: a GPS lap (:func:`track_from_latlon`).
    Lines starting with ``#`` (other than such a header) and blank lines are ignored.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise TrackError(f"{path}: track file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: cannot read track file ({exc})") from None
    header, rows = _split_csv(text)
    where = path.name
    if header is None:
        raise TrackError(f"{where}: empty track file (expected a header type,length_m,radius_m or x_m,y_m)")
    columns = set(header)
    if "type" in columns or "length_m" in columns or "radius_m" in columns:
        return _segments_from_rows(header, rows, where, name=path.stem)
    if {"x_m", "y_m"} <= columns:
        x, y = _numeric_columns(header, rows, ("x_m", "y_m"), where)
        return track_from_xy(x, y, name=path.stem)
    if {"lat_deg", "lon_deg"} <= columns:
        names = ("lat_deg", "lon_deg") + (("altitude_m",) if "altitude_m" in columns else ())
        values = _numeric_columns(header, rows, names, where)
        return track_from_latlon(*values, name=path.stem)
    raise TrackError(f"{where}: cannot tell the track layout from the header {','.join(header)!r} "
                     f"(expected type,length_m,radius_m or x_m,y_m or lat_deg,lon_deg)")


def _split_csv(text: str):
    """(lower-case header, [(line number, fields)]) skipping blank and comment lines."""
    header, rows = None, []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            # The TUMFTM database writes its header as a comment: "# x_m,y_m,w_tr_right_m,w_tr_left_m".
            candidate = [c.strip().lower() for c in stripped.lstrip("#").split(",")]
            if header is None and {"x_m", "y_m"} <= set(candidate):
                header = candidate
            continue
        fields = [f.strip() for f in next(csv.reader(io.StringIO(stripped)))]
        if header is None:
            header = [f.lower() for f in fields]
        else:
            rows.append((number, fields))
    return header, rows


def _segments_from_rows(header, rows, where, name) -> Track:
    for column in ("type", "length_m", "radius_m"):
        if column not in header:
            raise TrackError(f"{where}: missing column {column!r} (header must be type,length_m,radius_m)")
    if not rows:
        raise TrackError(f"{where}: no segments after the header")
    i_type, i_length, i_radius = (header.index(c) for c in ("type", "length_m", "radius_m"))
    types, lengths, radii = [], [], []
    for row_number, (line, fields) in enumerate(rows, start=1):
        at = f"{where} row {row_number} (line {line})"
        fields = fields + [""] * (len(header) - len(fields))
        kind = fields[i_type].lower()
        if kind not in SEGMENT_TYPES:
            raise TrackError(f"{at}: unknown type {fields[i_type]!r} (expected straight, left or right)")
        length = _parse_float(fields[i_length], f"{at}: length_m")
        if not length > 0:
            raise TrackError(f"{at}: length_m must be > 0 (got {fields[i_length]})")
        radius = math.nan
        if kind != "straight":
            radius = _parse_float(fields[i_radius], f"{at}: radius_m (needed for a {kind} corner)")
            if not radius > 0:
                raise TrackError(f"{at}: radius_m must be > 0 for a corner (got {fields[i_radius]})")
        types.append(kind)
        lengths.append(length)
        radii.append(radius)
    return track_from_segments(types, lengths, radii, name=name)


def _parse_float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TrackError(f"{what} must be a number (got {text!r})") from None
    if not math.isfinite(value):
        raise TrackError(f"{what} must be finite (got {text!r})")
    return value


def _numeric_columns(header, rows, names, where):
    if len(rows) < 5:
        raise TrackError(f"{where}: needs at least 5 points (got {len(rows)})")
    index = [header.index(n) for n in names]
    columns = [np.empty(len(rows)) for _ in names]
    for row_number, (line, fields) in enumerate(rows, start=1):
        for column, i, n in zip(columns, index, names):
            if i >= len(fields):
                raise TrackError(f"{where} row {row_number} (line {line}): missing value for {n}")
            column[row_number - 1] = _parse_float(fields[i], f"{where} row {row_number} (line {line}): {n}")
    return columns
