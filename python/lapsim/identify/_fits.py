"""The fits behind ``lapsim identify`` (see :mod:`lapsim.identify._vehicle` for the method and the API).

Every fit takes the prepared :class:`Samples` (uniform time grid, canonical SI channels) and
returns a small dataclass with the estimate, its uncertainty, the samples it used (for the
report's figures) and, when the data do not support it, ``identified = False`` with the reason.

Uncertainties are 1-sigma unless named otherwise.  Samples of one phase (a straight, a braking
zone) are strongly correlated, so the standard errors of the regressions come from a block
bootstrap over phases (contiguous runs of used samples), not from the i.i.d. formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks, savgol_filter
from scipy.stats import norm
from lapsim.analysis import grip_envelope
from lapsim.units import G0, RPM


MIN_SPEED = 5.0               # m/s; below it GPS speed, ratios and accelerations are unreliable
MAX_GAP_S = 0.5               # a hole in the time axis longer than this cuts the data
BOOTSTRAP = 200               # block-bootstrap replicates
SEED = 20240607               # the bootstrap is seeded: the same log gives the same numbers

# gears
GEAR_BIN = 0.002              # histogram bin of ln(w / v)
GEAR_KERNEL = 0.004           # Gaussian smoothing of the histogram (in ln units)
GEAR_MIN_STEP = 0.05          # adjacent gears differ by at least 5 % (ln units)
GEAR_WINDOW = 0.015           # samples within 1.5 % of a centre define it
GEAR_MIN_SAMPLES = 15
GEAR_STABLE = 0.02            # |ln r(k+1) - ln r(k-1)| below this: not shifting
# rolling resistance: a joint estimate is kept only if resolved and plausible
U0_MAX_SE = 0.003
U0_PLAUSIBLE = (0.003, 0.04)
# throttle
WOT_FRACTION = 0.98           # of the full-throttle level (the 99th percentile of the channel)
CLOSED_FRACTION = 0.03        # throttle below this fraction of the full level is "closed"
# coast-down
COAST_MIN_PHASE_S = 0.5
COAST_MIN_TOTAL_S = 4.0
COAST_MIN_PHASES = 3
COAST_MIN_SPEED_RATIO = 1.3   # v_max / v_min over the coast samples
# grip
GRIP_SMOOTH_S = 0.5
GRIP_QUANTILE = 0.95
GRIP_BANDS = 5
BAND_MIN_SAMPLES = 100        # a speed band enters the v^2 fit with this many braking / cornering samples
BAND_MIN_BLOCKS = 5           # ... from at least this many 5 s blocks
BAND_MIN_SE_G = 0.02          # floor of a band envelope's standard error (a quantile of a few corners)
APEX_MIN_DROP = 3.0           # m/s: a speed minimum this deep (prominence) is a corner's apex ...
APEX_MIN_LATERAL_G = 0.5      # ... if the car turns there at least this hard
APEX_MIN_SPACING_S = 3.0      # two apexes at least this far apart in time
APEX_MIN_COUNT = 3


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


def _savgol(y: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0,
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


def _moving_average(y: np.ndarray, window: int, segment: np.ndarray) -> np.ndarray:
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
        a = _savgol(v, window, 2, deriv=1, delta=dt, segment=segment)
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
def _phase_labels(mask: np.ndarray) -> np.ndarray:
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


# ============================================================================= gears
@dataclass
class GearFit:
    identified: bool
    reason: str = ""
    centres: np.ndarray = field(default_factory=lambda: np.empty(0))     # w / v, (rad/s)/(m/s), lowest gear first
    rel_se: np.ndarray = field(default_factory=lambda: np.empty(0))      # relative standard error of each centre
    rel_spread: np.ndarray = field(default_factory=lambda: np.empty(0))  # robust relative spread of the samples
    counts: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    phases: np.ndarray = field(default_factory=lambda: np.empty(0, int))
    gear: np.ndarray | None = None            # per sample: 0-based cluster index, -1 unassigned
    steady: np.ndarray | None = None          # samples used for the clustering
    log_ratio: np.ndarray | None = None       # ln(w / v) per sample
    histogram: tuple[np.ndarray, np.ndarray] | None = None  # (bin centres, smoothed density)
    upshifts: list[dict] = field(default_factory=list)      # {from_gear, to_gear, rpm, time}
    upshift_rpm: dict = field(default_factory=dict)         # "g->g+1" -> median rpm
    max_rpm: float | None = None

    @property
    def n(self) -> int:
        return int(self.centres.size)


def fit_gears(s: Samples, *, max_gears: int = 6) -> GearFit:
    """Gear clusters of ln(engine speed / road speed) over steady, driven samples."""
    if s.w is None:
        return GearFit(False, "no engine speed (rpm) channel in the log")
    w, v = s.w, s.v
    base = s.valid & np.isfinite(w) & (v > MIN_SPEED) & (w > 800 * RPM)
    if base.sum() < GEAR_MIN_SAMPLES * 2:
        return GearFit(False, f"only {int(base.sum())} samples above {MIN_SPEED:g} m/s with the engine running")
    x = np.full(s.n, np.nan)
    x[base] = np.log(w[base] / v[base])
    stable = np.zeros(s.n, bool)
    stable[1:-1] = np.abs(x[2:] - x[:-2]) < GEAR_STABLE
    steady = base & stable
    jerk = _savgol(s.a, max(5, int(round(0.5 / s.dt)) | 1), 2, deriv=1, delta=s.dt, segment=s.segment)
    if np.isfinite(jerk).any():
        jlim = max(float(np.nanpercentile(np.abs(jerk[steady]), 90)), 5.0) if steady.any() else 5.0
        steady &= ~(np.abs(jerk) > jlim)
    if s.throttle is not None:
        steady &= s.throttle > 0.2 * s.full_level
    if steady.sum() < GEAR_MIN_SAMPLES * 2:
        return GearFit(False, f"only {int(steady.sum())} steady driven samples for the gear clusters")

    xs = x[steady]
    lo, hi = np.percentile(xs, [0.2, 99.8])
    edges = np.arange(lo - 5 * GEAR_KERNEL, hi + 5 * GEAR_KERNEL + GEAR_BIN, GEAR_BIN)
    hist, _ = np.histogram(xs, edges)
    dens = gaussian_filter1d(hist.astype(float), GEAR_KERNEL / GEAR_BIN)
    centres_bins = 0.5 * (edges[1:] + edges[:-1])
    peaks, _ = find_peaks(dens, distance=max(1, int(GEAR_MIN_STEP / GEAR_BIN * 0.8)),
                          prominence=0.05 * dens.max())
    found = []
    for p in peaks:
        c = centres_bins[p]
        for _ in range(3):
            near = xs[np.abs(xs - c) < GEAR_WINDOW]
            if near.size == 0:
                break
            c = float(np.median(near))
        near = np.abs(xs - c) < GEAR_WINDOW
        if near.sum() >= max(GEAR_MIN_SAMPLES, 0.005 * xs.size):
            found.append(c)
    found = sorted(set(np.round(found, 6)), reverse=True)  # lowest gear = largest w/v first
    # merge peaks closer than the minimum gear step
    merged: list[float] = []
    for c in found:
        if merged and abs(merged[-1] - c) < GEAR_MIN_STEP * 0.6:
            continue
        merged.append(c)
    if not merged:
        return GearFit(False, "no cluster of engine speed / road speed stands out (no gear found)")
    if len(merged) > max_gears:
        counts = [int((np.abs(xs - c) < GEAR_WINDOW).sum()) for c in merged]
        keep = sorted(np.argsort(counts)[::-1][:max_gears])
        merged = [merged[k] for k in keep]
    cl = np.array(merged)

    # assign every running sample to the nearest centre if close enough and not shifting
    gear = np.full(s.n, -1, int)
    spread, se, counts, phases = [], [], [], []
    for k, c in enumerate(cl):
        d = np.abs(xs - c)
        near = xs[d < GEAR_WINDOW]
        mad = 1.4826 * float(np.median(np.abs(near - np.median(near))))
        spread.append(max(mad, 1e-4))
    spread = np.array(spread)
    tol = np.clip(3.0 * spread, 0.006, GEAR_WINDOW * 1.5)
    # no overlap: at most 45 % of the distance to the neighbouring centre
    gaps = np.abs(np.diff(cl))
    for k in range(cl.size):
        lim = min(gaps[k - 1] if k > 0 else np.inf, gaps[k] if k < gaps.size else np.inf)
        tol[k] = min(tol[k], 0.45 * lim)
    dist = np.abs(x[:, None] - cl[None, :])
    best = np.nanargmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
    close = np.isfinite(x) & (dist[np.arange(s.n), best] < tol[best]) & stable
    gear[close] = best[close]
    for k, c in enumerate(cl):
        member = steady & (gear == k)
        counts.append(int(member.sum()))
        nph = max(1, len(runs(member)))
        phases.append(nph)
        se.append(1.2533 * spread[k] / math.sqrt(nph))
    fit = GearFit(True, centres=np.exp(cl), rel_se=np.array(se), rel_spread=spread,
                  counts=np.array(counts), phases=np.array(phases), gear=gear, steady=steady,
                  log_ratio=x, histogram=(centres_bins, dens))
    fit.upshifts = _upshifts(s, gear)
    by_pair: dict[str, list[float]] = {}
    for u in fit.upshifts:
        by_pair.setdefault(f"{u['from_gear']}->{u['to_gear']}", []).append(u["rpm"])
    fit.upshift_rpm = {k: float(np.median(vals)) for k, vals in sorted(by_pair.items())}
    running = base & np.isfinite(w)
    fit.max_rpm = float(np.percentile(w[running], 99.8) / RPM) if running.any() else None
    return fit


def _upshifts(s: Samples, gear: np.ndarray, max_gap_s: float = 1.0) -> list[dict]:
    """Engine speed just before each change to the next higher gear (cluster index + 1)."""
    out = []
    assigned = np.flatnonzero(gear >= 0)
    for a, b in zip(assigned[:-1], assigned[1:]):
        if gear[b] == gear[a] + 1 and s.t[b] - s.t[a] <= max_gap_s and s.segment[a] == s.segment[b] >= 0:
            driven = s.a[a] > 0 if s.throttle is None else s.throttle[a] > 0.5 * s.full_level
            if driven:
                out.append({"from_gear": int(gear[a]) + 1, "to_gear": int(gear[b]) + 1,
                            "rpm": float(s.w[a] / RPM), "time": float(s.t[a])})
    return out


# ============================================================================= longitudinal
def _hat_basis(x: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation weights of ``x`` on ``nodes`` (clamped at the ends)."""
    x = np.clip(x, nodes[0], nodes[-1])
    k = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, nodes.size - 2)
    f = (x - nodes[k]) / (nodes[k + 1] - nodes[k])
    B = np.zeros((x.size, nodes.size))
    B[np.arange(x.size), k] = 1.0 - f
    B[np.arange(x.size), k + 1] = f
    return B


@dataclass
class LongitudinalFit:
    """Full-load torque, drag and rolling resistance from the force balance of the WOT phases.

    ``m a + m g sin(theta) = eta T(w) w / v - c2 v^2 - c0 m g`` (the gear ratio and the rolling
    radius cancel: ``i / R = w / v``).  ``T`` is piecewise linear on ``nodes``; ``c2`` is
    ``1/2 rho CdA`` plus the speed-dependent rolling term, ``c0`` is ``u0``.
    """

    identified: bool
    reason: str = ""
    mode: str = ""                     # "throttle" | "acceleration envelope"
    nodes: np.ndarray = field(default_factory=lambda: np.empty(0))    # rad/s
    torque: np.ndarray = field(default_factory=lambda: np.empty(0))   # N m
    band_low: np.ndarray = field(default_factory=lambda: np.empty(0))
    band_high: np.ndarray = field(default_factory=lambda: np.empty(0))
    torque_se: np.ndarray = field(default_factory=lambda: np.empty(0))
    support: np.ndarray = field(default_factory=lambda: np.empty(0, int))  # samples near each node
    c2: float | None = None
    c2_se: float | None = None
    c0: float | None = None
    c0_se: float | None = None
    c0_estimated: bool = False
    c0_reason: str = ""                # why c0 was not estimated
    c2_estimated: bool = False
    n_samples: int = 0
    n_phases: int = 0
    rows: np.ndarray | None = None                 # sample indices used
    sample_torque: np.ndarray | None = None        # per used sample, with the fitted c2, c0
    notes: list[str] = field(default_factory=list)


def wot_mask(s: Samples, gears: GearFit) -> tuple[np.ndarray, str]:
    """Full-load samples in a gear: throttle at its full level (+-0.1 s), else accelerating between shifts."""
    ingear = (gears.gear >= 0) & s.valid & (s.v > MIN_SPEED)
    # away from gear changes: the same gear 0.15 s either side
    k = max(1, int(round(0.15 / s.dt)))
    same = ingear.copy()
    g = gears.gear
    for j in range(1, k + 1):
        same[j:] &= g[j:] == g[:-j]
        same[:-j] &= g[:-j] == g[j:]
        same[:j] = False
        same[-j:] = False
    if s.throttle is not None:
        full = s.throttle >= WOT_FRACTION * s.wot_level if s.wot_level else np.zeros(s.n, bool)
        held = full.copy()
        for j in range(1, max(1, int(round(0.1 / s.dt))) + 1):
            held[j:] &= full[:-j]
            held[:-j] &= full[j:]
        return same & held, "throttle"
    # no throttle channel: accelerating, in gear, for at least 1 s
    acc = same & (s.a > 0.3)
    keep = np.zeros(s.n, bool)
    for a, b in runs(acc):
        if s.t[b] - s.t[a] >= 1.0:
            keep[a:b + 1] = True
    return keep, "acceleration envelope"


def fit_longitudinal(s: Samples, gears: GearFit, *, mass: float, eta: float, gravity: float,
                     c2_given: float, c0_given: float, c2_fixed: bool = False, c0_fixed: bool = False,
                     max_nodes: int = 12, min_spacing_rpm: float = 250.0) -> LongitudinalFit:
    if not gears.identified:
        return LongitudinalFit(False, f"needs the gears: {gears.reason}")
    rows_mask, mode = wot_mask(s, gears)
    if s.throttle is None:
        mode = "acceleration envelope"
    rows = np.flatnonzero(rows_mask & np.isfinite(s.w))
    if rows.size < 30:
        return LongitudinalFit(False, f"only {rows.size} full-load samples in a gear (need 30)", mode=mode)
    w, v = s.w[rows], s.v[rows]
    lo, hi = np.percentile(w, [1.0, 99.0])
    span_rpm = (hi - lo) / RPM
    if span_rpm < 2 * min_spacing_rpm:
        return LongitudinalFit(False, f"full-load samples cover only {span_rpm:.0f} rpm", mode=mode)
    n_nodes = int(np.clip(span_rpm // min_spacing_rpm + 1, 3, max_nodes))
    nodes = np.linspace(lo, hi, n_nodes)
    phase = _phase_labels(rows_mask)[rows]
    y = mass * (s.a[rows] + gravity * s.sin_grade[rows])
    B = _hat_basis(w, nodes) * (eta * w / v)[:, None]
    n_t = nodes.size
    # smoothness: a small second-difference penalty, so that a node with few samples follows its neighbours
    D = np.diff(np.eye(n_t), 2, axis=0)
    scale = float(np.sqrt(np.mean(np.sum(B * B, axis=1))))
    lam = 0.3 * scale * math.sqrt(rows.size / n_t)

    notes: list[str] = []
    c0_reason = ""
    if mode == "throttle":
        est_c2, est_c0 = not c2_fixed, not c0_fixed
    else:
        est_c2, est_c0 = False, False
        notes.append("no throttle channel: full load is taken as the upper envelope (80th percentile per "
                     "rpm bin) of the accelerating phases between shifts; drag and rolling resistance are "
                     "not fitted jointly")
        c0_reason = "not fitted from the full-load phases without a throttle channel"

    def design(r_idx, with_c2, with_c0):
        cols = [B[r_idx]]
        if with_c2:
            cols.append(-(v[r_idx] ** 2)[:, None])
        if with_c0:
            cols.append(-np.full((r_idx.size, 1), mass * gravity))
        X = np.hstack(cols)
        pen = np.hstack([lam * D, np.zeros((D.shape[0], X.shape[1] - n_t))])
        return X, pen

    def solve(r_idx, with_c2, with_c0):
        X, pen = design(r_idx, with_c2, with_c0)
        target = y[r_idx].copy()
        if not with_c2:
            target += c2_given * v[r_idx] ** 2
        if not with_c0:
            target += c0_given * mass * gravity
        A = np.vstack([X, pen])
        b = np.concatenate([target, np.zeros(pen.shape[0])])
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        return sol

    def envelope(r_idx):
        t_s = (y[r_idx] + c2_given * v[r_idx] ** 2 + c0_given * mass * gravity) * v[r_idx] / (eta * w[r_idx])
        return _binned_quantile(w[r_idx], t_s, nodes, 0.8)

    all_rows = np.arange(rows.size)
    if mode == "throttle":
        sol = solve(all_rows, est_c2, est_c0)
        boot = block_bootstrap(lambda r: solve(r, est_c2, est_c0), phase)
        if est_c0 and boot.size:
            c0_hat, c0_sd = sol[-1], float(np.std(boot[:, -1]))
            if not (U0_PLAUSIBLE[0] <= c0_hat <= U0_PLAUSIBLE[1]) or c0_sd > U0_MAX_SE:
                c0_reason = (f"not resolved by the full-load phases (estimate {c0_hat:.4f} +- {c0_sd:.4f}, "
                             f"needs +- {U0_MAX_SE:g} within {U0_PLAUSIBLE[0]:g}..{U0_PLAUSIBLE[1]:g})")
                est_c0 = False
                sol = solve(all_rows, est_c2, est_c0)
                boot = block_bootstrap(lambda r: solve(r, est_c2, est_c0), phase)
        torque = sol[:n_t]
    else:
        torque = envelope(all_rows)
        boot = block_bootstrap(envelope, phase)
    fit = LongitudinalFit(True, mode=mode, nodes=nodes, torque=torque, notes=notes, c0_reason=c0_reason,
                          n_samples=int(rows.size), n_phases=int(np.unique(phase).size), rows=rows)
    fit.support = np.array([int((np.abs(w - n) < 0.5 * (nodes[1] - nodes[0])).sum()) for n in nodes])
    if boot.size:
        fit.band_low = np.percentile(boot[:, :n_t], 5, axis=0)
        fit.band_high = np.percentile(boot[:, :n_t], 95, axis=0)
        fit.torque_se = np.std(boot[:, :n_t], axis=0)
    else:
        fit.band_low = fit.band_high = torque.copy()
        fit.torque_se = np.full(n_t, np.nan)
    k = n_t
    fit.c2, fit.c2_estimated = (float(sol[k]), True) if mode == "throttle" and est_c2 else (c2_given, False)
    if fit.c2_estimated:
        fit.c2_se = float(np.std(boot[:, k])) if boot.size else None
        k += 1
    fit.c0, fit.c0_estimated = (float(sol[k]), True) if mode == "throttle" and est_c0 else (c0_given, False)
    if fit.c0_estimated:
        fit.c0_se = float(np.std(boot[:, k])) if boot.size else None
    fit.sample_torque = (y + fit.c2 * v ** 2 + fit.c0 * mass * gravity) * v / (eta * w)
    return fit


def _binned_quantile(x, y, nodes, q):
    half = 0.5 * (nodes[1] - nodes[0])
    out = np.full(nodes.size, np.nan)
    for k, n in enumerate(nodes):
        sel = np.abs(x - n) <= half
        if sel.sum() >= 5:
            out[k] = np.quantile(y[sel], q)
    ok = np.isfinite(out)
    if ok.sum() == 0:
        return None
    return np.interp(nodes, nodes[ok], out[ok])


# ============================================================================= coast-down
@dataclass
class CoastFit:
    """Textbook coast-down (Ex. 4.1) over every lift-off phase: ``decel = k2 v^2 + g u0``."""

    identified: bool
    reason: str = ""
    k2: float | None = None            # (1/2 rho CdA + u1 m g) / m, 1/m
    k2_se: float | None = None
    u0: float | None = None
    u0_se: float | None = None
    n_samples: int = 0
    n_phases: int = 0
    duration_s: float = 0.0
    speed_range: tuple[float, float] | None = None
    rows: np.ndarray | None = None
    decel: np.ndarray | None = None     # per used sample: -(a + g sin theta)
    in_gear_fraction: float | None = None
    notes: list[str] = field(default_factory=list)


def coast_mask(s: Samples, gears: GearFit | None) -> np.ndarray:
    m = s.valid & (s.v > MIN_SPEED)
    closed = s.throttle < CLOSED_FRACTION * s.full_level
    m &= closed
    if s.brake is not None:
        rest = float(np.nanpercentile(s.brake[s.valid], 5))
        span = float(np.nanpercentile(s.brake[s.valid], 99)) - rest
        m &= s.brake < rest + max(0.03 * span, 0.5e5)
    if gears is not None and gears.identified and s.w is not None:
        # not shifting: ratio stable (or clutch in / neutral, no ratio at all, which is the ideal coast)
        x = gears.log_ratio
        moving = np.zeros(s.n, bool)
        moving[1:-1] = np.abs(x[2:] - x[:-2]) > GEAR_STABLE
        m &= ~moving
    # drop the first and last 0.15 s of each phase: the pedals are moving there
    k = max(1, int(round(0.15 / s.dt)))
    out = np.zeros(s.n, bool)
    for a, b in runs(m):
        if b - a + 1 > 2 * k:
            out[a + k:b - k + 1] = True
    return out


def fit_coastdown(s: Samples, gears: GearFit | None, *, gravity: float) -> CoastFit:
    if s.throttle is None:
        return CoastFit(False, "no throttle channel: a lift-off cannot be told from part throttle")
    mask = coast_mask(s, gears)
    phases = [(a, b) for a, b in runs(mask) if s.t[b] - s.t[a] + s.dt >= COAST_MIN_PHASE_S]
    keep = np.zeros(s.n, bool)
    for a, b in phases:
        keep[a:b + 1] = True
    rows = np.flatnonzero(keep)
    fit = CoastFit(False, n_samples=int(rows.size), n_phases=len(phases), duration_s=float(rows.size * s.dt),
                   rows=rows)
    if rows.size:
        fit.speed_range = (float(s.v[rows].min()), float(s.v[rows].max()))
        fit.decel = -(s.a[rows] + gravity * s.sin_grade[rows])
        if gears is not None and gears.identified:
            fit.in_gear_fraction = float((gears.gear[rows] >= 0).mean())
    why = []
    if len(phases) < COAST_MIN_PHASES:
        why.append(f"{len(phases)} lift-off phase(s) of at least {COAST_MIN_PHASE_S:g} s (need {COAST_MIN_PHASES})")
    if fit.duration_s < COAST_MIN_TOTAL_S:
        why.append(f"{fit.duration_s:.1f} s of coasting in all (need {COAST_MIN_TOTAL_S:g} s)")
    if fit.speed_range and fit.speed_range[1] < COAST_MIN_SPEED_RATIO * fit.speed_range[0]:
        why.append(f"coast speeds span only {3.6 * fit.speed_range[0]:.0f}-{3.6 * fit.speed_range[1]:.0f} km/h")
    if why:
        fit.reason = "not identifiable: " + "; ".join(why)
        return fit
    v2 = s.v[rows] ** 2
    X = np.column_stack([v2, np.full(rows.size, gravity)])
    d = fit.decel
    phase = _phase_labels(keep)[rows]

    def solve(r):
        sol, *_ = np.linalg.lstsq(X[r], d[r], rcond=None)
        return sol

    sol = solve(np.arange(rows.size))
    boot = block_bootstrap(solve, phase)
    fit.k2, fit.u0 = float(sol[0]), float(sol[1])
    if boot.size:
        fit.k2_se, fit.u0_se = float(np.std(boot[:, 0])), float(np.std(boot[:, 1]))
    fit.identified = True
    if fit.in_gear_fraction and fit.in_gear_fraction > 0.5:
        fit.notes.append(f"{100 * fit.in_gear_fraction:.0f} % of the coasting samples are in gear: engine "
                         "braking adds to the deceleration, so CdA and u0 from the coast-down are upper bounds")
    if fit.k2 <= 0 or (fit.k2_se is not None and fit.k2_se > 0.5 * abs(fit.k2)):
        fit.identified = False
        fit.reason = (f"not identifiable: the v^2 slope {fit.k2:.2e} 1/m is not resolved "
                      f"(+- {fit.k2_se or float('nan'):.1e}) by {len(phases)} phases")
    return fit


# ============================================================================= brakes
@dataclass
class BrakeFit:
    """Braking phases: ``m (a + g sin theta) = -k_b (p - p_rest) - c2 v^2 - u0 m g`` and the peak deceleration."""

    peak_decel: float | None = None          # m/s^2, kinematic, smoothed over 0.25 s
    peak_tyre_force: float | None = None     # N, brake + tyre share: m * decel - resistances
    gain: float | None = None                # k_b, N per Pa
    gain_se: float | None = None
    offset: float | None = None              # resting pressure reading, Pa (5 % quantile)
    c2: float | None = None
    c2_se: float | None = None
    identified_gain: bool = False
    reason: str = ""
    n_samples: int = 0
    n_phases: int = 0
    rows: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)


def brake_mask(s: Samples) -> np.ndarray:
    if s.brake is None:
        return np.zeros(s.n, bool)
    rest = float(np.nanpercentile(s.brake[s.valid], 5))
    top = float(np.nanpercentile(s.brake[s.valid], 99))
    m = s.valid & (s.v > MIN_SPEED) & (s.brake > rest + max(0.1 * (top - rest), 2e5))
    if s.throttle is not None:
        m &= s.throttle < 0.1 * s.full_level
    k = max(1, int(round(0.1 / s.dt)))
    out = np.zeros(s.n, bool)
    for a, b in runs(m):
        if b - a + 1 > 2 * k + 2:
            out[a + k:b - k + 1] = True
    return out


def fit_brakes(s: Samples, *, mass: float, gravity: float, c2: float, c0: float,
               estimate_c2: bool = True) -> BrakeFit:
    fit = BrakeFit()
    ok = s.valid & (s.v > MIN_SPEED)
    if ok.sum() < 10:
        fit.reason = "too few moving samples"
        return fit
    sm = _moving_average(s.a + gravity * s.sin_grade, max(3, int(round(0.25 / s.dt)) | 1), s.segment)
    decel = -sm
    k = int(np.nanargmax(np.where(ok, decel, -np.inf)))
    fit.peak_decel = float(decel[k])
    fit.peak_tyre_force = float(mass * decel[k] - c2 * s.v[k] ** 2 - c0 * mass * gravity)
    if s.brake is None:
        fit.reason = "no brake pressure channel"
        return fit
    mask = brake_mask(s)
    rows = np.flatnonzero(mask)
    fit.rows, fit.n_samples, fit.n_phases = rows, int(rows.size), len(runs(mask))
    if rows.size < 20 or fit.n_phases < 3:
        fit.reason = f"only {rows.size} braking samples in {fit.n_phases} phases"
        return fit
    # brake force proportional to the pressure above its resting reading (no free offset: with one,
    # braking on the friction circle, p = (F_grip - c2 v^2) / k_b, would make p, v^2 and 1 collinear)
    fit.offset = float(np.nanpercentile(s.brake[s.valid], 5))
    y = mass * (s.a[rows] + gravity * s.sin_grade[rows]) + c0 * mass * gravity
    p, v2 = s.brake[rows] - fit.offset, s.v[rows] ** 2
    phase = _phase_labels(mask)[rows]

    def solve(r, with_c2=estimate_c2):
        cols = [-p[r]]
        target = y[r].copy()
        if with_c2:
            cols.append(-v2[r])
        else:
            target += c2 * v2[r]
        sol, *_ = np.linalg.lstsq(np.column_stack(cols), target, rcond=None)
        return sol

    sol = solve(np.arange(rows.size))
    boot = block_bootstrap(solve, phase)
    fit.gain = float(sol[0])
    fit.gain_se = float(np.std(boot[:, 0])) if boot.size else None
    if estimate_c2:
        fit.c2 = float(sol[1])
        fit.c2_se = float(np.std(boot[:, 1])) if boot.size else None
    fit.identified_gain = fit.gain > 0
    if not fit.identified_gain:
        fit.reason = "the deceleration does not grow with the brake pressure"
    return fit


# ============================================================================= grip
@dataclass
class GripFit:
    identified: bool
    reason: str = ""
    mu: float | None = None                  # envelope of the tyre's combined acceleration / g
    mu_se: float | None = None
    quantile: float = GRIP_QUANTILE
    noise_g: float | None = None             # accelerometer noise estimate (raw - smoothed), g
    noise_bias_g: float | None = None        # taken off the quantile (z_q times the noise left after smoothing)
    bands: pd.DataFrame | None = None        # speed band: v_low, v_high, v_mid, n, envelope_g, se
    slope_per_v2: float | None = None        # d(envelope_g)/d(v^2), 1/(m/s)^2
    slope_se: float | None = None
    intercept_g: float | None = None
    cl_a_m2: float | None = None             # if the growth is read as downforce
    downforce_indicated: bool = False
    ax_g: np.ndarray | None = None           # tyre longitudinal (resistances added back), smoothed, g
    ay_g: np.ndarray | None = None
    v: np.ndarray | None = None
    used: np.ndarray | None = None           # samples of the envelope (braking / cornering side)
    sides: pd.DataFrame | None = None        # per speed band: lateral, braking, traction envelope [g], bias removed
    apex_mu: float | None = None             # median grip used at the corners' apexes (downforce taken off)
    apex_mu_se: float | None = None
    apexes: pd.DataFrame | None = None       # time, speed, lateral g, grip used per apex
    notes: list[str] = field(default_factory=list)


def fit_grip(s: Samples, *, mass: float, gravity: float, c2: float, c0: float, rho: float,
             quantile: float = GRIP_QUANTILE, bands: int = GRIP_BANDS) -> GripFit:
    if s.ay is None:
        return GripFit(False, "no lateral acceleration channel")
    win = max(3, int(round(GRIP_SMOOTH_S / s.dt)) | 1)
    # the tyre's longitudinal force: the kinematic acceleration plus what drag, rolling and grade took away
    ax_t = s.a + (c2 * s.v ** 2) / mass + c0 * gravity + gravity * s.sin_grade
    # A moving average, not a Savitzky-Golay filter: a positive kernel never overshoots the signal
    # (at the step into a braking zone a quadratic fit would ring above the true deceleration).
    ax_s = _moving_average(ax_t, win, s.segment)
    ay_s = _moving_average(s.ay, win, s.segment)
    ok = s.valid & (s.v > MIN_SPEED) & np.isfinite(ax_s) & np.isfinite(ay_s)
    if ok.sum() < 50:
        return GripFit(False, f"only {int(ok.sum())} samples with both accelerations above {MIN_SPEED:g} m/s")
    # accelerometer noise from the second difference of the raw lateral samples (robust: MAD), which
    # is sqrt(6) sigma for white noise and nearly blind to the smooth signal; sigma / sqrt(n) is
    # what is left in the average of n samples
    d2 = s.ay[2:] - 2.0 * s.ay[1:-1] + s.ay[:-2]
    d2 = d2[ok[1:-1] & np.isfinite(d2)]
    noise = float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0) / G0) if d2.size else 0.0
    noise_left = noise / math.sqrt(win)
    comb = np.sqrt(ax_s ** 2 + ay_s ** 2) / G0
    # The tyres limit braking and cornering; forward acceleration is mostly the engine's limit
    # (at full throttle above all), so those samples would drag the envelope down at speed.
    grip_side = ax_s < 0.5 * np.abs(ay_s)
    if s.throttle is not None and s.wot_level:
        grip_side &= s.throttle < WOT_FRACTION * s.wot_level
    rows = np.flatnonzero(ok & grip_side)
    if rows.size < 50:
        return GripFit(False, f"only {rows.size} braking or cornering samples above {MIN_SPEED:g} m/s")
    phase = (s.t[rows] // 5.0).astype(int)   # 5 s blocks for the bootstrap
    # Noise pushes a high quantile up by about z_q times the noise left after smoothing (exact when
    # the envelope samples sit at the limit, an upper bound otherwise): that much is taken off.
    bias = float(norm.ppf(quantile)) * noise_left
    comb = comb - bias
    mu = float(np.quantile(comb[rows], quantile))
    boot = block_bootstrap(lambda r: np.array([np.quantile(comb[rows][r], quantile)]), phase)
    fit = GripFit(True, mu=mu * G0 / gravity, mu_se=float(np.std(boot[:, 0])) * G0 / gravity if boot.size else None,
                  quantile=quantile, noise_g=noise, noise_bias_g=bias, ax_g=ax_s / G0, ay_g=ay_s / G0, v=s.v.copy())
    fit.used = rows
    vv = s.v[rows]
    lo, hi = np.percentile(vv, [1, 99])
    edges = np.linspace(lo, hi, bands + 1)
    table = []
    for k in range(bands):
        sel = (vv >= edges[k]) & (vv <= edges[k + 1])
        if sel.sum() < 30:
            continue
        sub = comb[rows][sel]
        b = block_bootstrap(lambda r, sub=sub: np.array([np.quantile(sub[r], quantile)]), phase[sel], n_boot=100)
        blocks = int(np.unique(phase[sel]).size)
        table.append({"v_low_kmh": 3.6 * edges[k], "v_high_kmh": 3.6 * edges[k + 1],
                      "v_mid_kmh": 3.6 * float(np.median(vv[sel])), "samples": int(sel.sum()),
                      "blocks_5s": blocks, "envelope_g": float(np.quantile(sub, quantile)),
                      "se_g": float(np.std(b[:, 0])) if b.size else float("nan"),
                      "in_v2_fit": bool(sel.sum() >= BAND_MIN_SAMPLES and blocks >= BAND_MIN_BLOCKS)})
    fit.bands = pd.DataFrame(table)
    fitted = fit.bands[fit.bands["in_v2_fit"]] if len(table) else fit.bands
    if len(fitted) >= 3:
        vm = fitted["v_mid_kmh"].to_numpy() / 3.6
        e = fitted["envelope_g"].to_numpy()
        se = np.maximum(np.nan_to_num(fitted["se_g"].to_numpy(), nan=1.0), BAND_MIN_SE_G)
        Wt = 1.0 / se ** 2
        X = np.column_stack([np.ones_like(vm), vm ** 2])
        cov = np.linalg.inv(X.T @ (X * Wt[:, None]))
        beta = cov @ (X.T @ (Wt * e))
        fit.intercept_g, fit.slope_per_v2 = float(beta[0]), float(beta[1])
        fit.slope_se = float(math.sqrt(cov[1, 1]))
        growth = fit.slope_per_v2 * (vm.max() ** 2 - vm.min() ** 2) / max(fit.intercept_g, 1e-6)
        if fit.slope_per_v2 > 2.0 * fit.slope_se and growth > 0.05:
            fit.downforce_indicated = True
            mu0 = fit.intercept_g * G0 / gravity
            fit.cl_a_m2 = float(2.0 * mass * fit.slope_per_v2 * G0 / (mu0 * rho))
            fit.notes.append(
                f"the grip envelope grows with v^2 ({100 * growth:.0f} % from {3.6 * vm.min():.0f} to "
                f"{3.6 * vm.max():.0f} km/h, slope {fit.slope_per_v2:.2e} +- {fit.slope_se:.1e} g/(m/s)^2): "
                f"this points to downforce, about ClA = {fit.cl_a_m2:.2f} m^2 with mu0 = {mu0:.2f} "
                "(written as the downforce effect)")
        else:
            fit.notes.append(f"the grip envelope does not grow with v^2 beyond its noise (slope "
                             f"{fit.slope_per_v2:.2e} +- {fit.slope_se:.1e} g/(m/s)^2, {100 * growth:+.0f} % over "
                             "the speed range): no sign of downforce")
    else:
        fit.notes.append(f"only {len(fitted)} speed bands with enough braking / cornering samples "
                         "(need 3): the growth of the envelope with speed is not identified")
    if len(table) and not fit.bands["in_v2_fit"].all():
        fit.notes.append("speed bands with few braking / cornering samples are shown but not fitted: a band "
                         "whose corners never need the limit shows the track, not the car")
    # the same envelope per side (lateral, braking, traction), as the diagnosis shows it
    sides = pd.DataFrame(grip_envelope(s.v[ok], ax_s[ok], ay_s[ok], np.full(int(ok.sum()), s.dt), quantile=quantile))
    for column in ("lateral_g", "braking_g", "traction_g"):
        if column in sides:
            sides[column] = sides[column] - bias
    fit.sides = sides
    _apex_grip(fit, s, ay_s, mass=mass, gravity=gravity, rho=rho)
    return fit


def _apex_grip(fit: GripFit, s: Samples, ay_s: np.ndarray, *, mass: float, gravity: float, rho: float) -> None:
    """The grip used at the corners' apexes: ``|a_y| m / (m g + 1/2 rho ClA v^2)`` at each speed minimum
    (the largest ``|a_y|`` within a quarter second of it).

    The quasi-steady lap sets each corner's speed from ``mu`` at its speed minimum, so the grip
    a driver uses there is the ``mu`` that gives the driver's corner speeds; the envelope is the
    most the car gave anywhere (a driver short of the limit at most apexes uses less). The
    median over the apexes, its 1-sigma from a seeded bootstrap over apexes; the downforce of
    the envelope's rise with ``v^2`` (if indicated) is taken off the load.
    """
    v = np.where(s.valid, s.v, np.nan)
    filled = np.nan_to_num(v, nan=np.nanmax(v))
    peaks, _ = find_peaks(-filled, prominence=APEX_MIN_DROP, distance=max(int(APEX_MIN_SPACING_S / s.dt), 1))
    peaks = [i for i in peaks if s.valid[i] and v[i] > MIN_SPEED and np.isfinite(ay_s[i])
             and abs(ay_s[i]) >= APEX_MIN_LATERAL_G * G0]
    if len(peaks) < APEX_MIN_COUNT:
        fit.notes.append(f"only {len(peaks)} corner apexes (speed minima turning at >= {APEX_MIN_LATERAL_G:g} g): "
                         "the grip used at the apexes is not identified")
        return
    idx = np.asarray(peaks)
    # The corner's lateral peak within half a smoothing span of its speed minimum: the two are not
    # the same sample (a driver trails the brakes into the apex; in a short turn the 0.5 s average
    # at the minimum still holds some of the entry).
    half = max(int(round(0.5 * GRIP_SMOOTH_S / s.dt)), 0)
    lateral = np.array([np.nanmax(np.abs(ay_s[max(i - half, 0): i + half + 1])) for i in idx])
    cla = fit.cl_a_m2 if fit.downforce_indicated else 0.0
    load = mass * gravity + 0.5 * rho * cla * v[idx] ** 2
    used = lateral * mass / load
    fit.apex_mu = float(np.median(used))
    rng = np.random.default_rng(SEED)
    boot = np.median(used[rng.integers(0, used.size, size=(BOOTSTRAP, used.size))], axis=1)
    fit.apex_mu_se = float(np.std(boot))
    fit.apexes = pd.DataFrame({"time_s": s.t[idx], "speed_kmh": 3.6 * v[idx], "lateral_g": lateral / G0,
                               "grip_used": used})
