"""The prepared samples every fit of ``lapsim identify`` works on (the log on a uniform time grid,
its acceleration and grade, the gap-free pieces), the smoothing helpers on those pieces, and
the block bootstrap over phases that gives the fits their standard errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

MIN_SPEED = 5.0               # m/s; below it GPS speed, ratios and accelerations are unreliable
MAX_GAP_S = 0.5               # a hole in the time axis longer than this cuts the data
BOOTSTRAP = 200               # block-bootstrap replicates
SEED = 20240607               # the bootstrap is seeded: the same log gives the same numbers


# ============================================================================= samples
@dataclass
class Samples:
    """The log on a uniform time grid; optional channels are None when not logged."""

    t: np.ndarray                 # s
    dt: float
    v: np.ndarray                 # m/s
    a: np.ndarray                 # m/s^2, longitudinal (kinematic: dv/dt)
    accel_source: str
    w: np.ndarray | None          # rad/s, engine
    throttle: np.ndarray | None   # 0..1
    brake: np.ndarray | None      # Pa
    ay: np.ndarray | None         # m/s^2, lateral
    sin_grade: np.ndarray         # sin(theta), 0 where no altitude
    has_grade: bool
    valid: np.ndarray             # bool: no gap, finite speed and acceleration
    segment: np.ndarray           # int: index of the gap-free piece each sample belongs to
    wot_level: float | None = None   # the throttle's full-load reading (99 % quantile), None if never above 20 %

    @property
    def full_level(self) -> float:
        return self.wot_level or 1.0

    @property
    def n(self) -> int:
        return int(self.t.size)


def _uniform(t: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(grid.shape, np.nan)
    out = np.interp(grid, t[ok], y[ok])
    # a NaN run in the source stays NaN
    bad = np.interp(grid, t, (~ok).astype(float))
    out[bad > 0.5] = np.nan
    return out


def _segments(valid: np.ndarray) -> np.ndarray:
    """Label contiguous runs of True with 0, 1, ... and False with -1."""
    label = np.full(valid.size, -1, int)
    starts = np.flatnonzero(valid & ~np.concatenate([[False], valid[:-1]]))
    ends = np.flatnonzero(valid & ~np.concatenate([valid[1:], [False]]))
    for k, (a, b) in enumerate(zip(starts, ends)):
        label[a:b + 1] = k
    return label


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end inclusive) of every run of True."""
    mask = np.asarray(mask, bool)
    starts = np.flatnonzero(mask & ~np.concatenate([[False], mask[:-1]]))
    ends = np.flatnonzero(mask & ~np.concatenate([mask[1:], [False]]))
    return list(zip(starts.tolist(), ends.tolist()))


def savgol_segments(y: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0,
                    segment: np.ndarray | None = None) -> np.ndarray:
    """Savitzky-Golay on every gap-free piece separately (NaN where a piece is too short)."""
    out = np.full(y.shape, np.nan)
    pieces = runs(np.isfinite(y) if segment is None else (segment >= 0) & np.isfinite(y))
    for a, b in pieces:
        n = b - a + 1
        win = min(window, n if n % 2 else n - 1)
        if win <= order + 1:
            continue
        out[a:b + 1] = savgol_filter(y[a:b + 1], win, order, deriv=deriv, delta=delta)
    return out


def moving_average(y: np.ndarray, window: int, segment: np.ndarray) -> np.ndarray:
    """Centred moving average of ``window`` samples on every gap-free piece (shorter at the ends)."""
    out = np.full(y.shape, np.nan)
    half = window // 2
    for a, b in runs((segment >= 0) & np.isfinite(y)):
        piece = y[a:b + 1]
        c = np.concatenate([[0.0], np.cumsum(piece)])
        k = np.arange(piece.size)
        lo, hi = np.maximum(k - half, 0), np.minimum(k + half + 1, piece.size)
        out[a:b + 1] = (c[hi] - c[lo]) / (hi - lo)
    return out


def _grade(t, v, altitude, valid, window_m: float = 100.0) -> np.ndarray:
    """sin(theta) from d(altitude)/ds, altitude smoothed over ``window_m`` of distance."""
    ok = valid & np.isfinite(altitude) & np.isfinite(v)
    out = np.zeros(t.size)
    if ok.sum() < 20:
        return out
    dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    d, alt = dist[ok], altitude[ok]
    keep = np.concatenate([[True], np.diff(d) > 0.05])
    d, alt = d[keep], alt[keep]
    if d.size < 20 or d[-1] - d[0] < 2 * window_m:
        return out
    grid = np.arange(d[0], d[-1], 1.0)
    z = np.interp(grid, d, alt)
    win = int(window_m) | 1
    slope = savgol_filter(z, win, 1, deriv=1, delta=1.0)
    slope = np.clip(slope, -0.3, 0.3)
    out[ok] = np.interp(dist[ok], grid, slope)
    return out / np.sqrt(1.0 + out ** 2)


def prepare_samples(data: pd.DataFrame) -> Samples:
    """Canonical channels (``Log.channels`` or ``Lap.data``) -> :class:`Samples` on a uniform grid."""
    t_raw = data["time"].to_numpy(float)
    ok_t = np.isfinite(t_raw)
    t_raw = t_raw[ok_t]
    frame = data[ok_t]
    steps = np.diff(t_raw)
    dt = float(np.median(steps[steps > 0])) if (steps > 0).any() else 0.05
    t = np.arange(t_raw[0], t_raw[-1] + 0.5 * dt, dt)

    def channel(name):
        if name not in frame:
            return None
        y = _uniform(t_raw, frame[name].to_numpy(float), t)
        return y if np.isfinite(y).any() else None

    v = channel("speed")
    # a grid point is in a gap when the nearest logged samples around it are far apart
    idx = np.clip(np.searchsorted(t_raw, t), 1, t_raw.size - 1)
    gap = (t_raw[idx] - t_raw[idx - 1]) > MAX_GAP_S
    valid = ~gap & np.isfinite(v)
    segment = _segments(valid)
    window = max(5, int(round(0.5 / dt)) | 1)
    lon = channel("lon_acc")
    if lon is not None and np.isfinite(lon[valid]).mean() > 0.9:
        a, source = lon, "lon_acc channel"
    else:
        a = savgol_segments(v, window, 2, deriv=1, delta=dt, segment=segment)
        source = "d(speed)/dt, Savitzky-Golay over 0.5 s"
    valid &= np.isfinite(a)
    segment = _segments(valid)
    alt = channel("altitude")
    sin_grade = _grade(t, v, alt, valid) if alt is not None else np.zeros(t.size)
    throttle = channel("throttle")
    samples = Samples(t=t, dt=dt, v=v, a=a, accel_source=source, w=channel("engine_speed"),
                      throttle=throttle, brake=channel("brake"), ay=channel("lat_acc"),
                      sin_grade=sin_grade, has_grade=alt is not None, valid=valid, segment=segment)
    if throttle is not None:
        level = float(np.nanpercentile(throttle[valid], 99)) if valid.any() else float("nan")
        samples.wot_level = level if level > 0.2 else None
    return samples


# ============================================================================= bootstrap
def run_labels(mask: np.ndarray) -> np.ndarray:
    lab = np.full(mask.size, -1, int)
    for k, (a, b) in enumerate(runs(mask)):
        lab[a:b + 1] = k
    return lab


def block_bootstrap(fit, phase: np.ndarray, n_boot: int = BOOTSTRAP, seed: int = SEED) -> np.ndarray:
    """Refit ``fit(rows)`` on phase-resampled row sets; returns the stacked estimates (NaN rows dropped)."""
    ids = np.unique(phase)
    if ids.size < 3:
        return np.empty((0, 0))
    members = {k: np.flatnonzero(phase == k) for k in ids}
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_boot):
        pick = rng.choice(ids, size=ids.size, replace=True)
        rows = np.concatenate([members[k] for k in pick])
        est = fit(rows)
        if est is not None and np.all(np.isfinite(est)):
            out.append(est)
    return np.array(out)
