"""Tracks from lines: a centreline or racing line of XY points, a GPS lap, or a fitted closed
line, resampled on a uniform arc-length grid with its curvature; the elevation profile of a lap.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import interpolate

from lapsim.errors import TrackError
from lapsim.model._closed_line import ClosedLineFit, fit_closed_line, remove_lap_drift
from lapsim.model._geodesy import local_tangent_plane
from lapsim.model._track import Track, check_grid, circular_rolling_mean, positive_number

__all__ = ["track_from_xy", "track_from_latlon", "elevation_profile", "track_from_line"]

GPS_GAP_TOLERANCE_M = 50.0          # a GPS lap never closes exactly
ELEVATION_WINDOW_M = 25.0           # altitude smoothing, so that grade() is not GPS noise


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
    return circular_rolling_mean(on_grid, samples | 1)  # odd window: no half-step shift


def _fit_line(x, y, *, ds, smoothing, closed, gap_tolerance_m, name) -> dict:
    """Spline fit and arc-length resampling shared by the XY and GPS routes."""
    x = np.asarray(x, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    ds = positive_number(ds, "ds")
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
        tolerance = max(20.0, 3.0 * spacing) if gap_tolerance_m is None else positive_number(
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
    check_grid(float(chord[-1]), ds, name)   # before the dense arc-length grid of 8 points per ds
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


def track_from_line(line: ClosedLineFit, ds: float = 1.0, *, name: str = "") -> tuple[Track, dict]:
    """A closed Track along a :class:`ClosedLineFit`, resampled every ~ds metres of arc length.

    Also returns the resampling table (``u`` of each grid point, ``u_dense``/``arc_dense`` to
    map the line's parameter to arc length).
    """
    ds = positive_number(ds, "ds")
    fit = _resample_curve(line.curve, line.period, ds, True, dense_points=int(8 * line.period / min(ds, 1.0)))
    return Track(name, fit["s"], fit["curvature"], x=fit["x"], y=fit["y"], closed=True), fit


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
