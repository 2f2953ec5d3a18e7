"""The fits behind ``lapsim identify`` (see :mod:`lapsim.identify._vehicle` for the method and the API):
here the gears, the full-load torque with drag and rolling resistance, and the coast-down; the
brakes and the grip are in :mod:`lapsim.identify._grip`, the samples and the bootstrap in
:mod:`lapsim.identify._samples`.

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
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from lapsim.identify._samples import MIN_SPEED, Samples, run_labels, savgol_segments, block_bootstrap, runs
from lapsim.units import KMH, RPM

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
    jerk = savgol_segments(s.a, max(5, int(round(0.5 / s.dt)) | 1), 2, deriv=1, delta=s.dt, segment=s.segment)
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


#: a gear change disturbs the drive for about 0.2 s (torque cut, clutch, driveline): full-load
#: samples keep this far from one (at 0.15 s, a 1st-gear exit at 55 % of full-load acceleration
#: 0.2 s after a downshift read the lowest torque node of a formula car 5 % low)
SHIFT_CLEAR_S = 0.25


def wot_mask(s: Samples, gears: GearFit) -> tuple[np.ndarray, str]:
    """Full-load samples in a gear: throttle at its full level (+-0.1 s), else accelerating between shifts."""
    ingear = (gears.gear >= 0) & s.valid & (s.v > MIN_SPEED)
    # away from gear changes: the same gear SHIFT_CLEAR_S either side
    k = max(1, int(round(SHIFT_CLEAR_S / s.dt)))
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
    phase = run_labels(rows_mask)[rows]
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
        why.append(f"coast speeds span only {KMH * fit.speed_range[0]:.0f}-{KMH * fit.speed_range[1]:.0f} km/h")
    if why:
        fit.reason = "not identifiable: " + "; ".join(why)
        return fit
    v2 = s.v[rows] ** 2
    X = np.column_stack([v2, np.full(rows.size, gravity)])
    d = fit.decel
    phase = run_labels(keep)[rows]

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
