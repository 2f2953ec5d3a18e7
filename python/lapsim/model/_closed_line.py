"""Noisy closed lines: a closed line smoothed through noisy GPS fixes with the smoothing chosen by
generalised cross-validation (a periodic P-spline), the periodic smoothing of scalar samples,
the fusion of GPS and inertial curvature, and the spreading of a single lap's closing drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import interpolate, optimize, sparse
from scipy.sparse import linalg as sparse_linalg

from lapsim.errors import TrackError
from lapsim.model._track import positive_number

__all__ = ["ClosedLineFit", "fit_closed_line", "fuse_curvature", "remove_lap_drift", "smooth_closed_samples"]

GPS_NODE_STEP_M = 0.5               # m, node spacing of the GPS line smoother (linear pieces)
GPS_CUTOFF_RANGE_M = (5.0, 400.0)   # m, wavelengths between which the GPS smoothing is chosen
                                    # (below ~10 node steps linear pieces leave a curvature ripple)
GPS_OUTLIER_M = 5.0                 # m: a fix this far (and 8 sigma) off the smoothed line is a glitch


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
                                 positive_number(period, "period"), node_step, weights)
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
    period = positive_number(period, "period")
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
