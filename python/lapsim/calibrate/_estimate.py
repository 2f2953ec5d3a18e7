"""Parameter estimation from a measured lap (paper sections 3.1-3.2, done properly and fast).

Pipeline of :func:`calibrate` (``lapsim estimate`` on the command line)
-----------------------------------------------------------------------
1. **Objective** (:class:`Objective`): the logged lap on the track's own grid
   (``compare.measured_on_grid``: measured speed and time-step weights ``w_j = ds / v_meas,j``,
   normalised to ``sum w = 1``).  The cost of a parameter set is the time-weighted speed RMSE
   of its QSS lap, ``sqrt(sum_j w_j (v_sim,j - v_meas,j)^2)`` (``compare.speed_rmse_batch``);
   the residual vector is ``r_j = sqrt(w_j) (v_sim,j - v_meas,j)``, so ``|r|^2 = RMSE^2``.
2. **Design exploration** (:mod:`lapsim.calibrate._doe`, paper Fig. 5): effects of Cd, mu, eta, u0, u1 and
   the ratios Cd/mu, mu/eta, Cd/eta on the RMSE; a recommendation of the parameters to keep
   (``params="auto"`` estimates those).
3. **Monte Carlo** (:mod:`lapsim.calibrate._montecarlo`, paper 3.2): ``samples`` points of an optimized
   Latin Hypercube over the ranges, costed in chunks through ``qss_batch``; streamed to a run
   folder (resumable), locally in parallel or on a Dask cluster.  Per parameter: the lower
   boundary of the error cloud and its minimum (the paper's estimate, Fig. 6), the density of
   the best 5 %, and the best sample.
4. **Refinement**: ``scipy.optimize.least_squares`` (trust region, bounded to the ranges) on the
   residual vector, in range-normalised coordinates ``z = (p - lo) / (hi - lo)``, started from
   the best sample, from the boundary estimates and from the vehicle's own values (the lowest
   final cost wins).  The Jacobian is a central finite difference (step 1e-3 of the range, one
   sided at a bound) computed as ONE ``qss_batch`` call of the 2p perturbed parameter sets.
5. **Uncertainty** from the Jacobian ``J = dr/dp`` at the estimate:
   ``Cov = s^2 (J^T J)^-1`` with ``s^2 = RMSE^2 / (n_eff - p)``.  The residuals along a lap are
   strongly correlated (a speed error persists through a corner and down the next straight),
   so the grid points are not independent: ``n_eff = L / l_c``, the lap length over the
   integral correlation length of the speed residual ``l_c = ds (1 + 2 sum_k rho_k)`` (circular
   autocorrelation, summed up to its first zero crossing).  With independent residuals
   (``l_c = ds``) this is the textbook ``s^2 = RSS / (n - p)``.  The figures are 1-sigma,
   statistical given the model: they do not contain a bias of the model itself.  As a cross-check
   the JSON also gives the sector-robust (sandwich) standard deviation, ``(J^T J)^-1 (sum_b g_b
   g_b^T) (J^T J)^-1`` with ``g_b = J_b^T r_b`` the score of sector b (sectors of ~150 m, 8 to 60
   of them, treated as independent): the linearised version of a bootstrap over sectors.
6. **Trade-offs**: a pair with ``|corr| > 0.9`` is reported as not identifiable individually.
   In log-parameter space the pair's marginal information (the inverse of its 2x2 covariance
   block) has a smallest-eigenvalue eigenvector ``d``: the flat valley along which the two
   trade.  The combination the data pin down is the orthogonal direction, ``p_a * p_b^e`` with
   ``e = -d_a / d_b`` (rounded to 2 decimals; snapped to -1 = ratio, +1 = product when within
   0.1), reported with its own uncertainty ``sqrt(c^T Cov_log c)``.  A valley of three or more
   parameters (an eigenvalue of the correlation matrix below 0.1) is reported too.
7. **Train -> test** (:func:`lap_check`): QSS lap time error and RMSE on the training lap and on a
   held-out lap, before and after; the final check also through the FMU driver lap.

Parameter names are ``Vehicle`` float fields or ``"<effect>.<param>"``; the short names Cd, mu,
eta, u0, u1 are accepted.  Default ranges: the paper's literature ranges eta 0.72-0.91,
Cd 0.30-0.44, mu 0.9-1.6; u0 0.010-0.020 and u1 4.7e-6-9.3e-6 s^2/m^2 (lapsim's choice: Jazar's
typical values 0.015 and 7e-6, which the paper uses, +- one third; used by the design exploration,
and by the estimation only when asked for); any other parameter needs a range.
"""

from __future__ import annotations

import hashlib
import html
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from lapsim.analysis import compare_lap, measured_on_grid, speed_rmse_batch
from lapsim.calibrate import _doe as doe
from lapsim.calibrate import _lsq as lsq
from lapsim.calibrate._doe import pareto_figure, short
from lapsim.calibrate._montecarlo import boundary_minimum, density_estimate, lower_boundary, run_monte_carlo
from lapsim.errors import EstimationError, LapsimError
from lapsim.model import vehicle_to_dict
from lapsim.reporting import html_report, new_figure, speed_trace_figure
from lapsim.solvers.fmu import checked_fmu_lap
from lapsim.solvers.qss import EFFECT_PARAMETERS, FLOAT_FIELDS, qss_batch, solve_qss
from lapsim.units import KMH

ALIASES = {"cd": "drag_coefficient", "mu": "friction_coefficient", "eta": "driveline_efficiency",
           "u0": "rolling_resistance_u0", "u1": "rolling_resistance_u1"}
DEFAULT_PARAMS = ("drag_coefficient", "driveline_efficiency", "friction_coefficient")
LITERATURE_RANGES = {"driveline_efficiency": (0.72, 0.91), "drag_coefficient": (0.30, 0.44),
                     "friction_coefficient": (0.9, 1.6)}
# u0, u1: Jazar's typical 0.015 and 7e-6 s^2/m^2 (the paper's values), +- one third
DEFAULT_RANGES = {**LITERATURE_RANGES, "rolling_resistance_u0": (0.010, 0.020),
                  "rolling_resistance_u1": (4.7e-6, 9.3e-6)}
DOE_FACTORS = ("drag_coefficient", "friction_coefficient", "driveline_efficiency",
               "rolling_resistance_u0", "rolling_resistance_u1")
CORRELATION_LIMIT = 0.9        # |corr| above this: the pair trades, not identifiable individually
FD_STEP = 1e-3                 # finite-difference step, fraction of the range
MIN_SAMPLES = 20
SECTOR_M = 150.0               # sector length of the sector-robust cross-check of the uncertainty
DENSITY_FRACTION = 0.05


# ============================================================================ parameters
def canonical_name(name: str) -> str:
    """Vehicle field / effect parameter name for a name or short alias (Cd, mu, eta, u0, u1)."""
    key = str(name).strip()
    return ALIASES.get(key.lower(), key)


def _float_fields() -> tuple[str, ...]:
    return tuple(FLOAT_FIELDS)


def vehicle_value(vehicle, name: str) -> float | None:
    """The vehicle's value of a parameter (None for an effect parameter the vehicle does not set)."""
    if "." in name:
        effect, param = name.split(".", 1)
        value = vehicle.effects.get(effect, {}).get(param)
        return None if value is None else float(value)
    return float(getattr(vehicle, name))


def check_param_names(names: Sequence[str]) -> list[str]:
    out: list[str] = []
    fields = _float_fields()
    for raw in names:
        name = canonical_name(raw)
        if not name:
            raise EstimationError("--params: empty parameter name")
        if "." in name:
            effect, param = name.split(".", 1)
            if effect not in EFFECT_PARAMETERS or param not in EFFECT_PARAMETERS[effect]:
                known = ", ".join(f"{e}.{p}" for e, ps in EFFECT_PARAMETERS.items() for p in ps)
                raise EstimationError(f"unknown effect parameter {raw!r} (known: {known})")
        elif name not in fields:
            raise EstimationError(f"unknown parameter {raw!r}: use a vehicle float field "
                                  f"({', '.join(fields)}), an effect parameter, or Cd, mu, eta, u0, u1")
        if name in out:
            raise EstimationError(f"parameter {name} is given twice")
        out.append(name)
    if not out:
        raise EstimationError("no parameters to estimate")
    return out


def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``"drag_coefficient=0.3:0.6"`` -> ("drag_coefficient", (0.3, 0.6))."""
    key, sep, value = str(text).partition("=")
    lo_text, sep2, hi_text = value.partition(":")
    if not sep or not sep2 or not key.strip():
        raise EstimationError(f"--range {text!r}: expected name=low:high, e.g. drag_coefficient=0.3:0.6")
    try:
        lo, hi = float(lo_text), float(hi_text)
    except ValueError:
        raise EstimationError(f"--range {text!r}: low and high must be numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise EstimationError(f"--range {text!r}: need finite low < high")
    return canonical_name(key), (lo, hi)


def resolve_ranges(vehicle, names: Sequence[str], overrides: Mapping[str, tuple[float, float]] | None = None
                   ) -> dict[str, tuple[float, float]]:
    """Range of every name: override, else the default table; each end checked on the vehicle."""
    overrides = {canonical_name(k): v for k, v in (overrides or {}).items()}
    out: dict[str, tuple[float, float]] = {}
    for name in names:
        if name in overrides:
            lo, hi = (float(x) for x in overrides[name])
        elif name in DEFAULT_RANGES:
            lo, hi = DEFAULT_RANGES[name]
        else:
            raise EstimationError(f"parameter {name} has no default range: give one with --range {name}=low:high")
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise EstimationError(f"range of {name}: need finite low < high (got {lo}:{hi})")
        for end in (lo, hi):
            try:
                vehicle.with_params(**{name: end})
            except LapsimError as exc:
                raise EstimationError(f"range of {name} ({lo:g}:{hi:g}) is not valid for the vehicle: {exc}") from None
        out[name] = (lo, hi)
    return out


# ============================================================================ objective
class Objective:
    """The cost of parameter sets against one logged lap on one track (see the module doc)."""

    def __init__(self, track, vehicle, lap):
        self.track = track
        self.vehicle = vehicle
        speed, weights = measured_on_grid(lap, track)
        self.measured = np.asarray(speed, float)
        self.weights = np.asarray(weights, float) / float(np.sum(weights))
        self.sqrt_w = np.sqrt(self.weights)
        self.lap_time_measured = float(lap.lap_time)
        self.length = float(track.length)
        self._fp = None

    def fingerprint(self) -> str:
        """SHA-256 of everything the costs depend on (track grid, vehicle, measured lap)."""
        if self._fp is None:
            h = hashlib.sha256()
            for a in (self.track.s, self.track.curvature, self.track.elevation, self.measured, self.weights):
                if a is not None:
                    h.update(np.ascontiguousarray(a, float).tobytes())
            h.update(str(bool(self.track.closed)).encode())
            h.update(json.dumps(vehicle_to_dict(self.vehicle), sort_keys=True, default=str).encode())
            self._fp = h.hexdigest()
        return self._fp

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_fp"] = self.fingerprint()
        return state

    def speeds(self, params: Mapping[str, Any], workers: int | None = None):
        """(lap_time (N,), speed (N, n_points)) of the QSS laps of N parameter sets."""
        extra = {} if workers is None else {"workers": workers}
        res = qss_batch(self.track, self.vehicle, dict(params), return_speed=True, **extra)
        return np.asarray(res.lap_time, float), np.asarray(res.speed, float)

    def evaluate(self, params: Mapping[str, Any], workers: int | None = None):
        """(RMSE [m/s] (N,), lap time [s] (N,)) of N parameter sets."""
        lap_time, speed = self.speeds(params, workers)
        return speed_rmse_batch(speed, self.measured, self.weights), lap_time

    def residuals(self, params: Mapping[str, Any]) -> np.ndarray:
        """(N, n_points) weighted residuals ``sqrt(w) (v_sim - v_meas)``."""
        _, speed = self.speeds(params)
        return (speed - self.measured) * self.sqrt_w


# ============================================================================ refinement
@dataclass
class Refinement:
    values: dict[str, float]
    rmse: float                 # m/s
    nfev: int
    start: str
    starts: dict[str, dict]     # start name -> {"start": values, "values": ..., "rmse_kmh": ...}
    success: bool
    message: str


def _to_params(names, ranges, Z) -> dict[str, np.ndarray]:
    Z = np.atleast_2d(Z)
    return {k: ranges[k][0] + Z[:, j] * (ranges[k][1] - ranges[k][0]) for j, k in enumerate(names)}


def refine(objective: Objective, names, ranges, starts: Mapping[str, Mapping[str, float]], *,
           step: float = FD_STEP, max_nfev: int = 100) -> Refinement:
    """Bounded least squares from each start; the lowest final cost wins (first on ties)."""
    lo = np.array([ranges[k][0] for k in names])
    width = np.array([ranges[k][1] - ranges[k][0] for k in names])
    batch = _batch_residuals(objective, names, ranges)
    best = None
    record: dict[str, dict] = {}
    for label, start in starts.items():
        z0 = np.clip((np.array([start[k] for k in names]) - lo) / width, 0.0, 1.0)
        sol = lsq.refine(batch, z0, np.zeros(len(names)), np.ones(len(names)), step=step, max_nfev=max_nfev)
        rmse = float(np.sqrt(2.0 * sol.cost))
        values = {k: float(lo[j] + sol.x[j] * width[j]) for j, k in enumerate(names)}
        record[label] = {"start": {k: float(start[k]) for k in names}, "values": values,
                         "rmse_kmh": KMH * rmse, "nfev": int(sol.nfev)}
        if best is None or rmse < best[0] - 1e-12:
            best = (rmse, label, values, sol)
    rmse, label, values, sol = best
    return Refinement(values=values, rmse=rmse, nfev=sum(r["nfev"] for r in record.values()), start=label,
                      starts=record, success=bool(sol.success), message=str(sol.message))


def _batch_residuals(objective: Objective, names, ranges):
    """Residual rows of range-normalised points ``Z`` (k, p): the batch function of :mod:`._lsq`."""
    return lambda Z: objective.residuals(_to_params(names, ranges, Z))


# ============================================================================ uncertainty
@dataclass
class Uncertainty:
    sd: dict[str, float]
    cov: np.ndarray               # parameter units
    corr: np.ndarray
    cov_log: np.ndarray           # of log(p)
    correlation_length_m: float
    effective_samples: float
    rmse: float                   # m/s at the estimate
    jacobian: np.ndarray          # (n, p), parameter units
    rank_deficient: list[str] = field(default_factory=list)
    sd_sectors: dict[str, float] = field(default_factory=dict)   # sector-robust cross-check
    sectors: int = 0


def uncertainty(objective: Objective, names, ranges, values: Mapping[str, float], *, step: float = FD_STEP
                ) -> Uncertainty:
    """Covariance ``s^2 (J^T J)^-1`` with ``s^2 = RMSE^2 / (n_eff - p)`` (see the module doc)."""
    p = len(names)
    lo = np.array([ranges[k][0] for k in names])
    width = np.array([ranges[k][1] - ranges[k][0] for k in names])
    x = np.array([values[k] for k in names])
    z = (x - lo) / width
    batch = _batch_residuals(objective, names, ranges)
    r = batch(z[None, :])[0]
    J = lsq.fd_jacobian(batch, z, step, np.zeros(p), np.ones(p)) / width   # d r / d p
    rmse = float(np.sqrt(np.sum(r * r)))
    ds = float(objective.track.ds)
    e = r / np.where(objective.sqrt_w > 0, objective.sqrt_w, 1.0)   # plain speed error, m/s
    lc = lsq.correlation_length(e, ds)
    n = r.size
    n_eff = float(min(n, max(objective.length / lc, p + 1.0)))
    solved = lsq.covariance(J, r, n_eff)
    cov, inv = solved.cov, solved.information_inverse
    deficient = [names[i] for i in solved.rank_deficient]
    sd = np.sqrt(np.diag(cov))
    # cross-check: sector-robust (sandwich) covariance, sectors of ~SECTOR_M as independent clusters
    n_sec = int(min(60, max(8, round(objective.length / SECTOR_M))))
    scores = np.array([J[i].T @ r[i] for i in np.array_split(np.arange(n), n_sec)])
    meat = scores.T @ scores * n_sec / max(n_sec - p, 1)
    cov_sec = inv @ meat @ inv if np.all(np.isfinite(inv)) else np.full((p, p), np.nan)
    sd_sec = np.sqrt(np.abs(np.diag(cov_sec)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr[~np.isfinite(corr)] = np.nan
    np.fill_diagonal(corr, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov_log = cov / np.outer(x, x)
    return Uncertainty(sd={k: float(s) for k, s in zip(names, sd)}, cov=cov, corr=corr, cov_log=cov_log,
                       correlation_length_m=lc, effective_samples=n_eff, rmse=rmse, jacobian=J,
                       rank_deficient=deficient, sd_sectors={k: float(s) for k, s in zip(names, sd_sec)},
                       sectors=n_sec)


def _snap(e: float) -> float:
    for target in (-1.0, 1.0):
        if abs(e - target) <= 0.1:
            return target
    return round(e, 2)


def _combination_name(names: Sequence[str], exponents: Sequence[float]) -> str:
    num, den = [], []
    for k, e in zip(names, exponents):
        if e == 0:
            continue
        target = num if e > 0 else den
        target.append(short(k) if abs(e) == 1 else f"{short(k)}^{abs(e):g}")
    text = " * ".join(num) if num else "1"
    if den:
        text += " / " + (den[0] if len(den) == 1 else "(" + " * ".join(den) + ")")
    return text


def tradeoffs(names: Sequence[str], values: Mapping[str, float], unc: Uncertainty,
              limit: float = CORRELATION_LIMIT) -> list[dict]:
    """Pairs (and larger valleys) that trade against each other, with the identified combination."""
    out: list[dict] = []
    p = len(names)
    x = np.array([values[k] for k in names])
    flagged: set[frozenset] = set()

    def order(k):   # the combination reads the same whatever the order of --params: Cd before eta
        return (DOE_FACTORS.index(names[k]) if names[k] in DOE_FACTORS else len(DOE_FACTORS), names[k])

    for i0 in range(p):
        for j0 in range(i0 + 1, p):
            i, j = sorted((i0, j0), key=order)
            rho = unc.corr[i, j]
            if not (np.isfinite(rho) and abs(rho) > limit) or x[i] <= 0 or x[j] <= 0:
                continue
            block = unc.cov_log[np.ix_([i, j], [i, j])]
            info = np.linalg.inv(block)
            evals, evecs = np.linalg.eigh(info)
            d = evecs[:, 0]                                   # flat direction (least information)
            c = np.zeros(p)                                   # identified: orthogonal to d
            if abs(d[1]) <= 0.05 * abs(d[0]):                 # the valley runs along a alone: b is known
                pair, exps = [names[j]], [1.0]
                c[j] = 1.0
            elif abs(d[0]) <= 0.05 * abs(d[1]):               # ... along b alone: a is known
                pair, exps = [names[i]], [1.0]
                c[i] = 1.0
            else:
                exponent = _snap(-d[0] / d[1])
                pair, exps = [names[i], names[j]], [1.0, exponent]
                c[i], c[j] = 1.0, exponent
            value = float(np.exp(c @ np.log(np.where(x > 0, x, np.nan))))
            sd_log = float(np.sqrt(c @ unc.cov_log @ c))
            sd_flat = float(1.0 / np.sqrt(evals[0])) if evals[0] > 0 else math.inf
            name = _combination_name(pair, exps)
            out.append({
                "kind": "pair", "parameters": [names[i], names[j]], "correlation": float(rho),
                "identified": {"name": name, "parameters": pair, "exponents": exps, "value": value,
                               "uncertainty": value * sd_log, "uncertainty_pct": 100.0 * sd_log},
                "flat_direction_log": {names[i]: float(d[0]), names[j]: float(d[1])},
                "flat_direction_sd_pct": 100.0 * sd_flat,
                "message": (f"{names[i]} and {names[j]} trade against each other (correlation {rho:+.2f}): "
                            f"not identifiable individually from this lap; the data pin down "
                            f"{name} = {value:.4g} +- {value * sd_log:.2g} ({100 * sd_log:.2g} %)"),
            })
            flagged.add(frozenset((i, j)))
    # larger valleys: a small eigenvalue of the correlation matrix
    corr = unc.corr
    if p >= 3 and np.all(np.isfinite(corr)):
        evals, evecs = np.linalg.eigh(corr)
        if evals[0] < 1.0 - limit:
            v = evecs[:, 0]
            involved = [int(k) for k in np.nonzero(np.abs(v) >= 0.3)[0]]
            if len(involved) >= 3 or (len(involved) == 2 and frozenset(involved) not in flagged):
                direction = {names[k]: float(v[k]) for k in involved}
                out.append({
                    "kind": "valley", "parameters": [names[k] for k in involved],
                    "correlation_eigenvalue": float(evals[0]), "flat_direction": direction,
                    "message": ("a flat valley: " + ", ".join(names[k] for k in involved)
                                + " can move together along (" + ", ".join(f"{v[k]:+.2f}" for k in involved)
                                + ") in sigma units with little change of the fit; treat them as one combination"),
                })
    return out


# ============================================================================ whole calibration
@dataclass
class Calibration:
    names: list[str]
    ranges: dict[str, tuple[float, float]]
    initial: dict[str, float]
    values: dict[str, float]
    uncertainty: Uncertainty
    tradeoffs: list[dict]
    vehicle: Any                       # calibrated Vehicle
    exploration: Any                   # doe.Exploration or None
    monte_carlo: Any                   # calibrate._montecarlo.MonteCarloResult
    boundary: dict[str, dict]          # per parameter: centres, boundary, counts, estimate
    density: dict[str, tuple[float, float, float]]
    refinement: Refinement
    cost: dict[str, float]             # km/h
    warnings: list[str]
    timing_s: dict[str, float]

    def estimates_json(self) -> dict:
        out = {}
        trading = {k for t in self.tradeoffs for k in t["parameters"]}
        for j, k in enumerate(self.names):
            lo, hi = self.ranges[k]
            v = self.values[k]
            sd = self.uncertainty.sd[k]
            at = "low" if v <= lo + 1e-6 * (hi - lo) else "high" if v >= hi - 1e-6 * (hi - lo) else None
            out[k] = {"value": v, "uncertainty": sd, "uncertainty_pct": 100.0 * sd / abs(v) if v else None,
                      "uncertainty_sectors": self.uncertainty.sd_sectors.get(k),
                      "initial": self.initial.get(k), "range": [lo, hi],
                      "best_sample": self.monte_carlo.best()[k], "boundary_minimum": self.boundary[k]["estimate"],
                      "density_median": self.density[k][0], "density_iqr": [self.density[k][1], self.density[k][2]],
                      "at_bound": at, "identifiable": k not in trading and k not in self.uncertainty.rank_deficient}
        return out


def _round6(x: float) -> float:
    return float(f"{x:.6g}")


def calibrate(track, vehicle, lap, *, params: Sequence[str] | str = DEFAULT_PARAMS,
              ranges: Mapping[str, tuple[float, float]] | None = None, samples: int = 10_000, seed: int = 0,
              chunk_size: int | None = None, run_dir=None, resume: bool = False, dask=None,
              progress: bool | None = None, on_chunk: Callable[[int], None] | None = None,
              explore: bool = True, doe_design: str = "olhs", doe_runs: int = 128,
              log: Callable[[str], None] | None = None) -> Calibration:
    """Estimate ``params`` of ``vehicle`` from the logged ``lap`` on ``track`` (see the module doc)."""
    say = log or (lambda _msg: None)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise EstimationError(f"--seed must be a whole number >= 0 (got {seed!r})")
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < MIN_SAMPLES:
        raise EstimationError(f"--samples must be a whole number >= {MIN_SAMPLES} (got {samples!r})")
    auto = isinstance(params, str) and params.strip().lower() == "auto"
    names = None if auto else check_param_names([params] if isinstance(params, str) else params)
    overrides = {canonical_name(k): v for k, v in (ranges or {}).items()}
    if overrides:
        check_param_names(list(overrides))
    timing: dict[str, float] = {}
    warnings: list[str] = []

    t0 = time.perf_counter()
    objective = Objective(track, vehicle, lap)
    exploration = None
    if explore or auto:
        factors = list(DOE_FACTORS) + [k for k in (names or []) if k not in DOE_FACTORS]
        factor_ranges = resolve_ranges(vehicle, factors, overrides)
        say(f"design exploration: {doe_design}, {len(factors)} factors")
        exploration = doe.explore(objective, factor_ranges, design=doe_design, n=doe_runs,
                                  seed=np.random.SeedSequence(int(seed), spawn_key=(1,)))
        timing["design_exploration"] = time.perf_counter() - t0
        if auto:
            names = list(exploration.keep)
            say("parameters kept by the design exploration: " + ", ".join(names))
        else:
            dropped = [k for k in names if k in exploration.drop]
            if dropped:
                warnings.append("the design exploration finds a small effect of " + ", ".join(dropped)
                                + " on the error: estimating it risks overfitting (paper 3.1)")
    span = resolve_ranges(vehicle, names, overrides)
    initial = {k: vehicle_value(vehicle, k) for k in names}

    t1 = time.perf_counter()
    say(f"Monte Carlo: {samples} OLHS samples of {', '.join(names)} (a new N and seed first draws the "
        f"optimized design, ~1 ms per sample)")
    mc = run_monte_carlo(objective, span, int(samples), seed=int(seed), chunk_size=chunk_size,
                         run_dir=run_dir, resume=resume, dask=dask, progress=progress, on_chunk=on_chunk)
    timing["monte_carlo"] = time.perf_counter() - t1
    if not np.isfinite(mc.rmse).any():
        raise EstimationError("every Monte Carlo sample failed: check the ranges and the vehicle")
    boundary, density = {}, {}
    for j, k in enumerate(names):
        centres, bnd, counts = lower_boundary(mc.samples[:, j], mc.rmse, *span[k])
        boundary[k] = {"centres": centres, "boundary": bnd, "counts": counts,
                       "estimate": boundary_minimum(centres, bnd)}
        density[k] = density_estimate(mc.samples[:, j], mc.rmse, DENSITY_FRACTION)

    t2 = time.perf_counter()
    starts = {"best sample": mc.best(),
              "lower boundary": {k: float(np.clip(boundary[k]["estimate"], *span[k])) for k in names}}
    if all(v is not None for v in initial.values()):
        starts["vehicle file"] = {k: float(np.clip(initial[k], *span[k])) for k in names}
    ref = refine(objective, names, span, starts)
    values = {k: _round6(v) for k, v in ref.values.items()}
    timing["refinement"] = time.perf_counter() - t2
    unc = uncertainty(objective, names, span, values)
    trades = tradeoffs(names, values, unc)
    timing["uncertainty"] = time.perf_counter() - t2 - timing["refinement"]
    calibrated = vehicle.with_params(**values)

    for k in names:
        lo, hi = span[k]
        v = values[k]
        if v <= lo + 1e-6 * (hi - lo) or v >= hi - 1e-6 * (hi - lo):
            end = "low" if v <= lo + 1e-6 * (hi - lo) else "high"
            warnings.append(f"{k} = {v:.4g} is at the {end} end of its range {lo:g}:{hi:g}: the data want a value "
                            f"outside it (or another parameter is wrong); widen it with --range {k}=low:high")
    for k in unc.rank_deficient:
        warnings.append(f"{k} has no measurable effect on the error at the estimate: not identifiable")
    warnings += [t["message"] for t in trades]
    warnings += mc.notes
    if not ref.success:
        warnings.append(f"least squares did not report convergence: {ref.message}")

    init_cost = None
    if all(v is not None for v in initial.values()):
        r0, _ = objective.evaluate({k: np.array([initial[k]]) for k in names})
        init_cost = KMH * float(r0[0])
    cost = {"initial_rmse_kmh": init_cost, "best_sample_rmse_kmh": KMH * float(mc.rmse[mc.best_index]),
            "boundary_start_rmse_kmh": ref.starts["lower boundary"]["rmse_kmh"],
            "calibrated_rmse_kmh": KMH * unc.rmse}
    return Calibration(names=list(names), ranges=span, initial=initial, values=values, uncertainty=unc,
                       tradeoffs=trades, vehicle=calibrated, exploration=exploration, monte_carlo=mc,
                       boundary=boundary, density=density, refinement=ref, cost=cost, warnings=warnings,
                       timing_s=timing)


# ============================================================================ train -> test
def lap_check(track, vehicle, lap, method: str = "qss", *, ds: float = 1.0) -> dict:
    """Lap time error and speed RMSE of ``vehicle`` against ``lap`` (``lapsim.analysis.compare_lap``)."""
    if method == "fmu":
        simulated = checked_fmu_lap(track, vehicle)   # > 1 % from QSS: an error, not a figure
    else:
        simulated = solve_qss(track, vehicle)
    m = compare_lap(lap, simulated, ds=ds, track_length=track.length).metrics
    return {k: m[k] for k in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct",
                              "speed_rmse_kmh", "top_speed_measured_kmh", "top_speed_simulated_kmh")}


def train_test_checks(before, after, train: tuple, test: tuple | None = None, *, fmu: bool = True,
                      ds: float = 1.0) -> tuple[dict, list[str]]:
    """{"train": {...}, "test": {...}} with qss before/after and fmu after; (track, lap) pairs."""
    out: dict = {}
    notes: list[str] = []
    for label, pair in (("train", train), ("test", test)):
        if pair is None:
            continue
        track, lap = pair
        entry = {"qss_before": lap_check(track, before, lap, "qss", ds=ds),
                 "qss_after": lap_check(track, after, lap, "qss", ds=ds)}
        if fmu:
            try:
                entry["fmu_after"] = lap_check(track, after, lap, "fmu", ds=ds)
            except LapsimError as exc:
                entry["fmu_after"] = {"error": str(exc)}
                notes.append(f"FMU check on the {label} lap failed: {exc}")
        out[label] = entry
    return out, notes


# ============================================================================ output
def _clean(obj):
    """JSON-ready copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_clean(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def result_json(cal: Calibration, checks: dict | None = None, *, inputs: Mapping | None = None,
                extra_warnings: Sequence[str] = ()) -> dict:
    """The JSON document of ``lapsim estimate`` (deterministic for a seed: no timings, no paths in results)."""
    unc = cal.uncertainty
    doc = {
        "format": "lapsim estimate", "version": 1,
        "inputs": dict(inputs or {}),
        "parameters": cal.names,
        "estimates": cal.estimates_json(),
        "correlation": {a: {b: float(unc.corr[i, j]) for j, b in enumerate(cal.names)}
                        for i, a in enumerate(cal.names)},
        "uncertainty_method": ("1-sigma from the Jacobian: Cov = s^2 (J^T J)^-1, s^2 = RMSE^2 / (n_eff - p), "
                               "n_eff = lap length / correlation length of the speed residual"),
        "correlation_length_m": unc.correlation_length_m,
        "effective_samples": unc.effective_samples,
        "tradeoffs": cal.tradeoffs,
        "cost": cal.cost,
        "checks": checks or {},
        "warnings": list(cal.warnings) + list(extra_warnings),
        "monte_carlo": {"samples": int(cal.monte_carlo.samples.shape[0]), "seed": cal.monte_carlo.seed,
                        "chunk_size": cal.monte_carlo.chunk_size,
                        "design": "latinized Owen-scrambled Sobol' (lapsim.calibrate.unit_olhs)",
                        "ranges": {k: list(v) for k, v in cal.ranges.items()},
                        "best_sample": cal.monte_carlo.best(),
                        "best_sample_lap_time_s": float(cal.monte_carlo.lap_time[cal.monte_carlo.best_index])},
        "refinement": {"start": cal.refinement.start, "starts": cal.refinement.starts,
                       "nfev": cal.refinement.nfev, "success": cal.refinement.success},
        "design_exploration": cal.exploration.to_json() if cal.exploration is not None else None,
    }
    return _clean(doc)


def error_cloud_figure(cal: Calibration):
    """Paper Fig. 6: error vs each parameter, grey circles sized by the sample density, the lower
    boundary dashed, the boundary minimum, the best sample and the refined estimate marked."""
    mc = cal.monte_carlo
    p = len(cal.names)
    fig = new_figure(figsize=(5.2 * p, 4.4))
    y = KMH * mc.rmse
    ok = np.isfinite(y)
    top = float(np.percentile(y[ok], 90)) if ok.any() else 1.0
    bottom = float(np.min(y[ok])) if ok.any() else 0.0
    for j, k in enumerate(cal.names):
        ax = fig.add_subplot(1, p, j + 1)
        lo, hi = cal.ranges[k]
        x = mc.samples[:, j]
        xb, yb = 30, 30
        counts, xe, ye = np.histogram2d(x[ok], y[ok], bins=(xb, yb), range=((lo, hi), (bottom, top)))
        xc, yc = np.meshgrid(0.5 * (xe[1:] + xe[:-1]), 0.5 * (ye[1:] + ye[:-1]), indexing="ij")
        m = counts > 0
        ax.scatter(xc[m], yc[m], s=120.0 * counts[m] / counts.max(), color="0.55", alpha=0.6, lw=0,
                   label="samples (size: density)")
        b = cal.boundary[k]
        ax.plot(b["centres"], KMH * b["boundary"], "k--", lw=1.2, label="lower boundary")
        ax.axvline(b["estimate"], color="k", lw=0.8, ls=":", label=f"boundary min {b['estimate']:.4g}")
        best = mc.best()[k]
        ax.plot([best], [KMH * mc.rmse[mc.best_index]], "x", color="tab:green", ms=9, mew=2,
                label=f"best sample {best:.4g}")
        v, sd = cal.values[k], cal.uncertainty.sd[k]
        ax.axvline(v, color="tab:red", lw=1.5, label=f"refined {v:.4g} +- {sd:.2g}")
        if math.isfinite(sd) and sd > 0:
            ax.axvspan(max(lo, v - sd), min(hi, v + sd), color="tab:red", alpha=0.12)
        ax.set_xlim(lo, hi)
        ax.set_ylim(bottom - 0.05 * (top - bottom), top)
        ax.set_xlabel(f"{k} ({short(k)})")
        if j == 0:
            ax.set_ylabel("time-weighted speed RMSE [km/h]")
        ax.legend(fontsize=7, loc="upper center")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Monte Carlo error cloud: {mc.samples.shape[0]} OLHS samples (seed {mc.seed})", fontsize=11)
    fig.tight_layout()
    return fig


def tradeoff_figure(cal: Calibration, trade: dict):
    """The best 10 % of the samples of a trading pair, coloured by error, with the identified combination."""
    a, b = trade["parameters"][:2]
    ia, ib = cal.names.index(a), cal.names.index(b)
    mc = cal.monte_carlo
    order = np.argsort(np.where(np.isfinite(mc.rmse), mc.rmse, np.inf), kind="stable")
    best = order[:max(10, mc.rmse.size // 10)]
    fig = new_figure(figsize=(6.5, 5))
    ax = fig.add_subplot(111)
    sc = ax.scatter(mc.samples[best, ia], mc.samples[best, ib], c=KMH * mc.rmse[best], s=10, cmap="viridis_r")
    fig.colorbar(sc, ax=ax, label="speed RMSE [km/h]")
    ax.plot([cal.values[a]], [cal.values[b]], "*", color="tab:red", ms=14, label="refined estimate")
    ident = trade["identified"]
    if len(ident["exponents"]) == 2 and ident["exponents"][1] != 0:
        xs = np.linspace(*cal.ranges[a], 100)
        ys = (ident["value"] / xs) ** (1.0 / ident["exponents"][1])
        ax.plot(xs, ys, "r--", lw=1, label=f"{ident['name']} = {ident['value']:.4g}")
    ax.set_xlim(*cal.ranges[a])
    ax.set_ylim(*cal.ranges[b])
    ax.set_xlabel(f"{a} ({short(a)})")
    ax.set_ylabel(f"{b} ({short(b)})")
    ax.set_title(f"trade-off {short(a)} - {short(b)}: correlation {trade['correlation']:+.2f}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def report_html(cal: Calibration, doc: dict, *, comparison=None, title: str | None = None,
                parameters: Mapping | None = None) -> str:
    """Self-contained HTML: estimates, Fig. 6 cloud, Fig. 5 Pareto, trade-offs, checks, speed trace."""
    rows = []
    for k, e in doc["estimates"].items():
        rows.append({"parameter": k, "initial": e["initial"], "estimate": e["value"], "1-sigma": e["uncertainty"],
                     "1-sigma %": e["uncertainty_pct"], "best sample": e["best_sample"],
                     "boundary min (Fig. 6)": e["boundary_minimum"], "density median (best 5 %)": e["density_median"],
                     "range": f"{e['range'][0]:g} - {e['range'][1]:g}", "at bound": e["at_bound"] or "",
                     "identifiable": e["identifiable"]})
    sections: list[tuple[str, Any]] = [("Estimates", pd.DataFrame(rows))]
    cost = {k: v for k, v in doc["cost"].items() if v is not None}
    cost["correlation length of the residual [m]"] = doc["correlation_length_m"]
    cost["effective independent samples"] = doc["effective_samples"]
    sections.append(("Cost (time-weighted speed RMSE)", cost))
    if doc["warnings"]:
        sections.append(("Warnings", "<ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in doc["warnings"])
                         + "</ul>"))
    sections.append(("Error against each parameter (paper Fig. 6)", error_cloud_figure(cal)))
    for t in cal.tradeoffs:
        if t["kind"] == "pair":
            sections.append((f"Trade-off {t['parameters'][0]} / {t['parameters'][1]}", tradeoff_figure(cal, t)))
    corr = pd.DataFrame({"": cal.names, **{b: [doc["correlation"][a][b] for a in cal.names] for b in cal.names}})
    sections.append(("Correlation of the estimates", corr))
    if cal.exploration is not None:
        ex = cal.exploration
        table = ex.effects[["term", "kind", "effect_kmh", "share_pct"]].copy()
        sections.append(("Design exploration (paper Fig. 5)", [
            pareto_figure(ex),
            f"<p class=\"note\">Effect: change of the speed RMSE [km/h] from the low to the high end of the "
            f"range (positive: the error grows with the parameter). Keep: {html.escape(', '.join(ex.keep))}; "
            f"drop: {html.escape(', '.join(ex.drop) or 'none')} (share of the importance below "
            f"{100 * ex.keep_share:.0f} %).</p>", table]))
    checks = doc.get("checks") or {}
    rows = []
    for label, entry in checks.items():
        for key, m in entry.items():
            rows.append({"lap": label, "check": key, **({k: v for k, v in m.items()} if "error" not in m
                                                          else {"error": m["error"]})})
    if rows:
        sections.append(("Train / test checks", pd.DataFrame(rows)))
    if comparison is not None:
        sections.append(("Calibrated QSS lap against the training lap", speed_trace_figure(comparison)))
    if parameters:
        sections.append(("Run", dict(parameters)))
    return html_report(title or "lapsim estimate", sections)
