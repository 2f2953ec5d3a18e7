"""The brake and grip fits of ``lapsim identify``: brake gain and peak deceleration from the
braking phases, and the grip envelope by speed band and side, downforce and the grip used at
the corner apexes (see :mod:`lapsim.identify._vehicle` for the method).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.signal import find_peaks
from scipy.stats import norm

from lapsim.analysis import grip_envelope
from lapsim.identify._fits import WOT_FRACTION
from lapsim.identify._samples import (BOOTSTRAP, MIN_SPEED, SEED, Samples, moving_average, run_labels,
                                      block_bootstrap, runs)
from lapsim.units import G0, KMH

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
BRAKING_ZONE_G = 0.4          # a braking zone: the tyres' smoothed deceleration above this ...
BRAKING_ZONE_MIN_S = 1.0      # ... for at least this long
BRAKING_MIN_COUNT = 3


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
    sm = moving_average(s.a + gravity * s.sin_grade, max(3, int(round(0.25 / s.dt)) | 1), s.segment)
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
    phase = run_labels(mask)[rows]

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
    braking_mu: float | None = None          # median grip used at the braking zones' peaks (downforce taken off)
    braking_mu_se: float | None = None
    braking_zones: pd.DataFrame | None = None  # time, speed, tyre deceleration g, grip used per zone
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
    ax_s = moving_average(ax_t, win, s.segment)
    ay_s = moving_average(s.ay, win, s.segment)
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
        table.append({"v_low_kmh": KMH * edges[k], "v_high_kmh": KMH * edges[k + 1],
                      "v_mid_kmh": KMH * float(np.median(vv[sel])), "samples": int(sel.sum()),
                      "blocks_5s": blocks, "envelope_g": float(np.quantile(sub, quantile)),
                      "se_g": float(np.std(b[:, 0])) if b.size else float("nan"),
                      "in_v2_fit": bool(sel.sum() >= BAND_MIN_SAMPLES and blocks >= BAND_MIN_BLOCKS)})
    fit.bands = pd.DataFrame(table)
    fitted = fit.bands[fit.bands["in_v2_fit"]] if len(table) else fit.bands
    if len(fitted) >= 3:
        vm = fitted["v_mid_kmh"].to_numpy() / KMH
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
                f"the grip envelope grows with v^2 ({100 * growth:.0f} % from {KMH * vm.min():.0f} to "
                f"{KMH * vm.max():.0f} km/h, slope {fit.slope_per_v2:.2e} +- {fit.slope_se:.1e} g/(m/s)^2): "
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
    _braking_grip(fit, s, ax_s, ay_s, mass=mass, gravity=gravity, rho=rho)
    return fit


def _braking_grip(fit: GripFit, s: Samples, ax_s: np.ndarray, ay_s: np.ndarray, *, mass: float,
                  gravity: float, rho: float) -> None:
    """The grip used in braking: ``sqrt(a_x^2 + a_y^2) m / (m g + 1/2 rho ClA v^2)`` at the peak of
    each braking zone (tyre deceleration above ``BRAKING_ZONE_G`` for ``BRAKING_ZONE_MIN_S``).

    The braking side's twin of :func:`_apex_grip`: the quasi-steady lap brakes at the limit into
    every corner, so the ``mu_braking`` that gives the driver's braking distances is what the
    driver used at each zone's peak, not the most the car gave anywhere. Median over the zones,
    1-sigma from a seeded bootstrap over zones; the lateral part counts (a driver who trails the
    brakes into the corner uses the grip in both directions).
    """
    decel = np.where(s.valid & np.isfinite(ax_s), -ax_s, np.nan)
    zones = [(i, j) for i, j in runs(np.nan_to_num(decel) > BRAKING_ZONE_G * G0)
             if (j - i + 1) * s.dt >= BRAKING_ZONE_MIN_S and s.v[i] > MIN_SPEED]
    if len(zones) < BRAKING_MIN_COUNT:
        fit.notes.append(f"only {len(zones)} braking zones (tyre deceleration above {BRAKING_ZONE_G:g} g for "
                         f"{BRAKING_ZONE_MIN_S:g} s): the grip used in braking is not identified")
        return
    peak = np.array([i + int(np.nanargmax(decel[i:j + 1])) for i, j in zones])
    cla = fit.cl_a_m2 if fit.downforce_indicated else 0.0
    load = mass * gravity + 0.5 * rho * cla * s.v[peak] ** 2
    combined = np.hypot(ax_s[peak], np.nan_to_num(ay_s[peak]))
    used = combined * mass / load
    fit.braking_mu = float(np.median(used))
    rng = np.random.default_rng(SEED)
    boot = np.median(used[rng.integers(0, used.size, size=(BOOTSTRAP, used.size))], axis=1)
    fit.braking_mu_se = float(np.std(boot))
    fit.braking_zones = pd.DataFrame({"time_s": s.t[peak], "speed_kmh": KMH * s.v[peak],
                                      "deceleration_g": decel[peak] / G0, "grip_used": used})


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
    fit.apexes = pd.DataFrame({"time_s": s.t[idx], "speed_kmh": KMH * v[idx], "lateral_g": lateral / G0,
                               "grip_used": used})
