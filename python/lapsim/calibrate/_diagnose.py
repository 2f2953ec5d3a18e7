"""Diagnosis: what the simulation gets wrong, which effects explain it, and the gain.

1. Calibrate the base model on the training lap: friction coefficient and drag coefficient
   by least squares on the time-weighted speed residual (the estimation issue's cost).
   The driveline efficiency stays as given: it scales the thrust exactly like a wrong
   torque curve (``power_loss``), so fitting both would make that effect unfindable.
2. The candidates are the effects of the effect table (``lapsim.model.EFFECT_PARAMETERS``):
   each with the fit range of its parameters (:data:`FIT_RANGES`, or a rule by the
   parameter's name for friction and exponent parameters); an effect with a parameter that
   has neither is listed as not fitted, with the reason.
3. Forward selection, scored on held-out data: the other laps of the log (or of
   ``--holdout-log``), or, with a single lap, the sectors left out of the fit
   (cross-validation by sector). In each round every remaining candidate is fitted together
   with the base parameters and the effects already chosen (started from their values); the
   one with the lowest held-out error is added if its gain over the current model, mean over
   the held-out laps, is at least ``1 - (1 - GAIN_PER_PARAMETER)^k`` for its ``k`` new
   parameters and larger than twice the spread of the gain across the held-out laps. A bigger
   model must earn each parameter. The selection stops when no candidate earns its
   parameters, after ``MAX_EFFECTS`` effects, or when the current model's held-out error is
   within ``NOISE_FACTOR`` of the noise floor (the lap-to-lap scatter of the measured laps
   themselves and, for a circuit built from their GPS, the error its own noise causes, which
   is common to every lap: :func:`circuit_noise_kmh`): there is nothing left to explain. The
   first round (every candidate alone) is kept as the candidates table.
4. The answer: ``cause`` is the name of the one effect chosen, the list of names when several
   are, ``none`` when the base model is already at the noise floor, ``unexplained`` when it is
   not and no candidate earns its parameters. ``steps`` gives each round's gain.
5. The residual by phase (braking, apex, traction, straight) before and after, on the
   training lap and on the first held-out lap; write the extended vehicle file, build the
   matching FMU variant (ExtendedCar with the fitted values as its defaults), and rerun the
   FMU driver lap: speed RMSE and lap time error before -> after on the held-out laps.

The fits use the quasi-steady solver (milliseconds per lap, and a whole finite-difference
Jacobian is one vectorised ``qss_batch`` call); the FMU runs only for the final check.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lapsim.analysis import compare_lap, grip_envelope, measured_on_grid, speed_band_edges, weighted_rmse
from lapsim.build import LIBRARY_NAME, MODELICA_DIR
from lapsim.calibrate import _lsq as lsq
from lapsim.errors import LapsimError
from lapsim.logs import track_from_log
from lapsim.model import EFFECT_PARAMETERS, EFFECTS
from lapsim.solvers.fmu import CarFmu, checked_fmu_lap, extended_parameters
from lapsim.solvers.qss import qss_batch, solve_qss
from lapsim.units import KMH

LOG_ACCEL_SMOOTHING_S = 0.5  # logged accelerations are averaged over this before their envelope

BASE_PARAMETERS = ("friction_coefficient", "drag_coefficient")
GAIN_PER_PARAMETER = 0.10  # each new parameter must cut the current held-out RMSE by this fraction
NOISE_FACTOR = 1.6  # held-out RMSE within this factor of the noise floor: nothing (more) to explain
MAX_EFFECTS = 4     # forward selection stops after this many effects

# From the one parameter table (lapsim.model.EFFECTS): "effect.parameter" -> (start, low, high,
# fit log10 of it; stiffness-like quantities that span decades are fitted in log10), and the
# effect parameters held at a value rather than fitted (the wheels' inertia is not separable
# from the engine's on one lap, so the engine's carries both).
FIT_RANGES: dict[str, tuple[float, float, float, bool]] = {row.key: row.fit for row in EFFECTS if row.fit is not None}
HELD: dict[str, float] = {row.key: row.held for row in EFFECTS if row.held is not None}
# The parameter named in the answer, when an effect has several fitted ones.
REPORTED = {"wind": "speed_m_s"}


@dataclass(frozen=True)
class Parameter:
    """One fitted quantity: ``key`` as qss_batch takes it, fitted as ``to_fit(value)``."""

    key: str
    start: float
    low: float
    high: float
    log: bool = False  # fit log10(value): stiffness-like quantities spanning decades

    def to_fit(self, value):
        return np.log10(value) if self.log else value

    def from_fit(self, x):
        return 10.0 ** x if self.log else x


@dataclass(frozen=True)
class Candidate:
    effect: str
    parameters: tuple[Parameter, ...]
    reported: str  # the parameter named in the result

    def usable(self, vehicle, track) -> str | None:
        """Why this candidate cannot be fitted here, or None."""
        if self.effect == "grade" and track.elevation is None:
            return "no elevation on the track or in the log"
        if self.effect == "traction_limit" and (vehicle.chassis is None or vehicle.drive == "AWD"):
            return "needs a [chassis] section and a FWD or RWD car"
        return None


def _range_by_name(key: str, vehicle) -> tuple[float, float, float, bool] | None:
    """Fit range of an effect parameter not in FIT_RANGES, from what its name says it is.

    A friction coefficient (``mu...`` or ``...friction...``) starts at the vehicle's and spans the
    range of road tyres to slicks with downforce; an exponent (friction ellipse or load
    sensitivity shape) spans 1 (diamond) to 6 (nearly a box).
    """
    name = key.split(".", 1)[1]
    if name.startswith("mu") or "friction" in name:
        return (float(vehicle.friction_coefficient), 0.3, 3.0, False)
    if "exponent" in name:
        return (2.0, 1.0, 6.0, False)
    return None


def candidates(vehicle) -> tuple[list[Candidate], dict[str, str]]:
    """The candidate effects of the effect table, and those without a fit range (with the reason)."""
    out, skipped = [], {}
    for effect, names in EFFECT_PARAMETERS.items():
        parameters, missing = [], []
        for name in names:
            key = f"{effect}.{name}"
            if key in HELD:
                continue
            spec = FIT_RANGES.get(key) or _range_by_name(key, vehicle)
            if spec is None:
                missing.append(key)
                continue
            parameters.append(Parameter(key, *spec))
        if missing:
            skipped[effect] = f"no fit range for {', '.join(missing)}"
        elif parameters:
            reported = REPORTED.get(effect, parameters[0].key.split(".", 1)[1])
            out.append(Candidate(effect, tuple(parameters), reported))
    return out, skipped


_BASE = {
    "friction_coefficient": Parameter("friction_coefficient", 1.0, 0.3, 3.0),
    "drag_coefficient": Parameter("drag_coefficient", 0.4, 0.05, 2.0),
}


@dataclass
class Measured:
    """A logged lap on the simulation grid: speed and the time-step weights."""

    lap: object
    speed: np.ndarray
    weights: np.ndarray
    mask: np.ndarray  # the grid points this lap contributes (sector cross-validation)


@dataclass
class Fit:
    effect: str                 # the effect this fit added ("base" for the calibrated base model)
    values: dict[str, float]
    uncertainty: dict[str, float]
    train_rmse_kmh: float
    holdout_rmse_kmh: list[float]
    vehicle: object
    note: str = ""
    effects: tuple[str, ...] = ()  # every effect in this model, in the order chosen

    @property
    def holdout_kmh(self) -> float:
        return float(np.mean(self.holdout_rmse_kmh))


@dataclass
class Diagnosis:
    cause: str | list[str]
    base: Fit
    candidates: list[Fit]       # the first round: every candidate alone on the base model
    skipped: dict[str, str]
    phases: list[dict]
    worst_places: list[dict]
    noise_floor_kmh: float
    fmu_check: dict = field(default_factory=dict)
    extended_vehicle: object = None
    variant_fmu: Path | None = None
    steps: list[dict] = field(default_factory=list)   # each round of the forward selection
    final: Fit | None = None    # the model with every chosen effect (None: nothing chosen)
    holdout_phases: list[dict] = field(default_factory=list)
    envelope: list[dict] = field(default_factory=list)  # G-G by speed band: log, base, extended
    reported: dict[str, str] = field(default_factory=dict)  # effect -> its reported parameter
    circuit_noise_kmh: float = 0.0  # what the noise of a circuit built from the laps costs (0: given)

    @property
    def causes(self) -> list[str]:
        """The chosen effects, in order (empty for ``none`` and ``unexplained``)."""
        return list(self.final.effects) if self.final is not None else []

    @property
    def best(self) -> Fit | None:
        """The final model with every chosen effect, or None."""
        return self.final

    def to_json(self) -> dict:
        final = self.final
        keys = [f"{e}.{self.reported[e]}" for e in self.causes]
        values = [final.values.get(k) for k in keys] if final else []
        sigmas = [final.uncertainty.get(k) for k in keys] if final else []
        one = len(keys) == 1
        out = {
            "cause": self.cause,
            "parameter": (keys[0] if one else keys) if keys else None,
            "value": (values[0] if one else values) if keys else None,
            "uncertainty": (sigmas[0] if one else sigmas) if keys else None,
            "rmse_before_kmh": self.fmu_check.get("rmse_before_kmh"),
            "rmse_after_kmh": self.fmu_check.get("rmse_after_kmh"),
            "lap_time_error_before_pct": self.fmu_check.get("lap_time_error_before_pct"),
            "lap_time_error_after_pct": self.fmu_check.get("lap_time_error_after_pct"),
            "qss_holdout_rmse_before_kmh": self.base.holdout_kmh,
            "qss_holdout_rmse_after_kmh": final.holdout_kmh if final else self.base.holdout_kmh,
            "qss_train_rmse_before_kmh": self.base.train_rmse_kmh,
            "qss_train_rmse_after_kmh": final.train_rmse_kmh if final else self.base.train_rmse_kmh,
            "noise_floor_kmh": self.noise_floor_kmh,
            "circuit_noise_kmh": self.circuit_noise_kmh,
            "base_calibration": {"values": self.base.values, "uncertainty": self.base.uncertainty},
            "final_model": ({"effects": list(final.effects), "values": final.values,
                             "uncertainty": final.uncertainty} if final else None),
            "steps": self.steps,
            "candidates": [
                {
                    "effect": c.effect,
                    "values": c.values,
                    "uncertainty": c.uncertainty,
                    "train_rmse_kmh": c.train_rmse_kmh,
                    "holdout_rmse_kmh": c.holdout_kmh,
                    "gain": step_gain(self.base, c)[0],
                    "significant": significant(self.base, c, _new_parameters(c)),
                    "note": c.note,
                }
                for c in self.candidates
            ],
            "skipped": self.skipped,
            "phases": self.phases,
            "holdout_phases": self.holdout_phases,
            "envelope": self.envelope,
            "worst_places": self.worst_places,
            "fmu_check": self.fmu_check,
            "variant_fmu": str(self.variant_fmu) if self.variant_fmu else None,
        }
        return out


# --------------------------------------------------------------------------- fitting


def speeds_on_grid(track, vehicle, params: dict[str, np.ndarray]) -> np.ndarray:
    return qss_batch(track, vehicle, params, return_speed=True).speed


def _residuals(speeds, measured: list[Measured]) -> np.ndarray:
    """Stacked sqrt(w) (v_sim - v_meas) of every training lap, per parameter set (rows)."""
    parts = [np.sqrt(m.weights[m.mask]) * (speeds[:, m.mask] - m.speed[m.mask]) for m in measured]
    return np.concatenate(parts, axis=1)


def weighted_rmse_kmh(speed, measured: Measured, mask=None) -> float:
    mask = measured.mask if mask is None else mask
    return KMH * weighted_rmse(speed[mask] - measured.speed[mask], measured.weights[mask])


def fit(track, vehicle, parameters: list[Parameter], training: list[Measured]):
    """Least squares of the time-weighted speed residual over ``parameters``.

    Returns the fitted values by key and their 1-sigma uncertainties.
    """
    x0 = np.array([p.to_fit(p.start) for p in parameters])
    lower = np.array([p.to_fit(p.low) for p in parameters])
    upper = np.array([p.to_fit(p.high) for p in parameters])
    steps = np.maximum(1e-3 * np.abs(upper - lower), 1e-6)

    def batch(xs):  # (k, p) fit-space rows -> (k, n) stacked residual rows
        values = {p.key: p.from_fit(xs[:, i]) for i, p in enumerate(parameters)}
        return _residuals(speeds_on_grid(track, vehicle, values), training)

    solution = lsq.refine(batch, x0, lower, upper, step=steps, x_scale=steps * 1e3, max_nfev=60,
                          xtol=1e-8, ftol=1e-10, gtol=1e-10)
    fitted = {p.key: float(p.from_fit(solution.x[i])) for i, p in enumerate(parameters)}
    uncertainty = _uncertainty(solution, parameters, training, track)
    return fitted, uncertainty


def _uncertainty(solution, parameters, training, track) -> dict[str, float]:
    """1-sigma from :func:`._lsq.covariance`, with n_eff from the residual's correlation length."""
    residual = solution.fun                                    # stacked sqrt(w) (v_sim - v_meas)
    weights = np.concatenate([np.sqrt(m.weights[m.mask]) for m in training])
    error = residual / np.where(weights > 0, weights, 1.0)     # plain speed error, m/s
    length = float(residual.size * track.ds)                   # of the fitted points, all laps
    n_eff = float(min(residual.size, max(length / lsq.correlation_length(error, track.ds), len(parameters) + 1.0)))
    cov = lsq.covariance(solution.jac, residual, n_eff).cov
    out = {}
    for i, p in enumerate(parameters):
        sigma = math.sqrt(max(cov[i, i], 0.0)) if np.isfinite(cov[i, i]) else math.inf
        value = p.from_fit(solution.x[i])
        out[p.key] = float(value * math.log(10) * sigma) if p.log else float(sigma)
    return out


def _apply(vehicle, values: dict[str, float]):
    """``vehicle`` with the fitted values; an effect's held parameters at their HELD value."""
    changes, effects = {}, {k: dict(v) for k, v in vehicle.effects.items()}
    for key, value in values.items():
        if "." in key:
            effect, name = key.split(".", 1)
            effects.setdefault(effect, {})[name] = value
        else:
            changes[key] = value
    for key, value in HELD.items():
        effect, name = key.split(".", 1)
        if effect in effects:
            effects[effect].setdefault(name, value)
    return vehicle.with_params(**changes, effects=effects)


def _fit_model(track, vehicle, chosen: list[Candidate], new: Candidate | None, training, holdout,
               start: dict[str, float] | None = None) -> Fit:
    """Fit the base parameters, the ``chosen`` effects and ``new`` together on ``vehicle``.

    Every parameter starts from ``start`` (the current model's fitted values) when it is there,
    else from its candidate's start (the base parameters: from the vehicle).
    """
    start = start or {}
    base = [Parameter(name, start.get(name, float(getattr(vehicle, name))), _BASE[name].low, _BASE[name].high)
            for name in BASE_PARAMETERS]
    known = [Parameter(p.key, start.get(p.key, p.start), p.low, p.high, p.log)
             for c in chosen for p in c.parameters]
    extra = list(new.parameters) if new else []
    # wind: the fit of its direction has a local minimum per quadrant, so it starts from four
    starts = [extra] if not new or new.effect != "wind" else [
        [Parameter(p.key, d, p.low, p.high) if p.key == "wind.direction_deg" else p for p in extra]
        for d in (0.0, 90.0, 180.0, 270.0)]
    best = None
    for attempt in starts:
        values, uncertainty = fit(track, vehicle, base + known + attempt, training)
        fitted = _apply(vehicle, values)
        speed = speeds_on_grid(track, fitted, {})[0]
        train = float(np.sqrt(np.mean([weighted_rmse_kmh(speed, m) ** 2 for m in training])))
        if best is None or train < best.train_rmse_kmh:
            held = [weighted_rmse_kmh(speed, m) for m in holdout]
            best = Fit(new.effect if new else "base", values, uncertainty, train, held, fitted,
                       effects=tuple(c.effect for c in chosen) + ((new.effect,) if new else ()))
    if "wind.direction_deg" in best.values:
        best.values["wind.direction_deg"] = float((best.values["wind.direction_deg"] + 180.0) % 360.0 - 180.0)
    return best


def _fit_candidate(track, vehicle, candidate: Candidate | None, training, holdout) -> Fit:
    """One candidate alone on the base model (the first round of the selection)."""
    return _fit_model(track, vehicle, [], candidate, training, holdout)


def gain_threshold(new_parameters: int) -> float:
    """The held-out gain a step with this many new parameters must reach: each must earn its share."""
    return 1.0 - (1.0 - GAIN_PER_PARAMETER) ** max(int(new_parameters), 1)


def _new_parameters(trial: Fit) -> int:
    return sum(1 for key in trial.values if key.split(".", 1)[0] == trial.effect)


def step_gain(current: Fit, trial: Fit) -> tuple[float, float]:
    """Mean held-out gain ``1 - rmse_trial / rmse_current`` over the held-out laps, and its spread."""
    if current.holdout_kmh <= 0:
        return 0.0, 0.0
    gains = 1.0 - np.array(trial.holdout_rmse_kmh) / np.maximum(np.array(current.holdout_rmse_kmh), 1e-12)
    return float(gains.mean()), float(np.std(gains)) if gains.size > 1 else 0.0


def significant(current: Fit, trial: Fit, new_parameters: int | None = None) -> bool:
    """The trial's gain reaches :func:`gain_threshold` and is larger than twice its spread across the held-out laps."""
    n = _new_parameters(trial) if new_parameters is None else new_parameters
    gain, spread = step_gain(current, trial)
    return bool(gain >= gain_threshold(n) and gain > 2.0 * spread)


# --------------------------------------------------------------------------- residual breakdown

PHASES = ("braking", "apex", "traction", "straight")


def phase_labels(track, measured_speed: np.ndarray) -> np.ndarray:
    """Driving phase of every grid point, from the measured speed and the track's curvature.

    ``apex``: within 15 m of a speed minimum in a corner (radius under 300 m); ``braking``: the
    measured deceleration exceeds 2 m/s^2; ``traction``: the rest of the corners; ``straight``.
    """
    v = measured_speed
    accel = v * np.gradient(v, track.ds)
    curved = np.abs(track.curvature) > 1.0 / 300.0
    minima = np.zeros(v.size, dtype=bool)
    window = max(int(round(15.0 / track.ds)), 1)
    for i in np.flatnonzero((v <= np.roll(v, 1)) & (v <= np.roll(v, -1)) & curved):
        minima[max(i - window, 0): i + window + 1] = True
    braking = accel < -2.0
    return np.where(minima, "apex", np.where(braking, "braking", np.where(curved, "traction", "straight")))


def phase_table(track, measured: Measured, before: np.ndarray, after: np.ndarray | None = None) -> list[dict]:
    """Residual by driving phase of the base model (``before``) and, if given, the extended one."""
    labels = phase_labels(track, measured.speed)
    rows = []
    for name in PHASES:
        sel = labels == name
        if not sel.any():
            continue
        w = measured.weights[sel]
        row = {"phase": name, "share_of_time": float(w.sum() / measured.weights.sum())}
        for tag, speed in (("before", before), ("after", after)):
            if speed is None:
                continue
            error = (speed[sel] - measured.speed[sel]) * KMH
            suffix = "" if after is None else f"_{tag}"
            row[f"mean_error_kmh{suffix}"] = float(np.sum(w * error) / w.sum())
            row[f"rmse_kmh{suffix}"] = weighted_rmse(error, w)
        rows.append(row)
    return rows


def worst_places(track, measured: Measured, speed: np.ndarray, count: int = 5) -> list[dict]:
    """The 100 m windows with the largest mean speed error of ``speed``."""
    labels = phase_labels(track, measured.speed)
    error = (speed - measured.speed) * KMH
    v = measured.speed
    size = max(int(round(100.0 / track.ds)), 1)
    windows = []
    for start in range(0, v.size - size + 1, size):
        part = slice(start, start + size)
        w = measured.weights[part]
        windows.append({
            "from_m": float(track.s[start]),
            "to_m": float(track.s[min(start + size, v.size - 1)]),
            "mean_error_kmh": float(np.sum(w * error[part]) / w.sum()),
            "phase": str(max(set(labels[part]), key=list(labels[part]).count)),
        })
    windows.sort(key=lambda row: -abs(row["mean_error_kmh"]))
    return windows[:count]


def envelope_comparison(track, lap, vehicles: dict[str, object]) -> list[dict]:
    """The G-G envelope by speed band (:func:`lapsim.analysis.grip_envelope`) of the log and of each model.

    The log's ``lat_acc`` / ``lon_acc`` are averaged over ``LOG_ACCEL_SMOOTHING_S`` first (a
    high quantile of raw accelerometer samples measures their noise); each model's is its
    quasi-steady lap on ``track``, every grid point weighted by its time ``ds / v``. Rows:
    ``source`` ("log" or the name given) and the band's envelope. Empty when the log has no
    acceleration channels.
    """
    data = lap.data
    if not all(c in data for c in ("lat_acc", "lon_acc", "speed", "time")):
        return []
    t = data["time"].to_numpy(float)
    dt = float(np.nanmedian(np.diff(t))) if t.size > 1 else 0.0
    if not dt > 0:
        return []
    width = max(int(round(LOG_ACCEL_SMOOTHING_S / dt)), 1)
    kernel = np.ones(width) / width

    def smooth(x):
        x = data[x].to_numpy(float)
        ok = np.isfinite(x)
        filled = np.where(ok, x, 0.0)
        count = np.convolve(ok.astype(float), kernel, mode="same")
        return np.where(count > 0.5, np.convolve(filled, kernel, mode="same") / np.maximum(count, 1e-12), np.nan)

    speed = data["speed"].to_numpy(float)
    edges = speed_band_edges(np.nanmax(speed))
    rows = [{"source": "log", **row} for row in grip_envelope(speed, smooth("lon_acc"), smooth("lat_acc"),
                                                               np.full(speed.size, dt), edges=edges)]
    for name, vehicle in vehicles.items():
        table = solve_qss(track, vehicle).table
        v = table["v"].to_numpy(float)
        weights = track.ds / np.maximum(v, 1.0)
        rows += [{"source": name, **row} for row in grip_envelope(v, table["a_x"].to_numpy(float),
                                                                  table["a_y"].to_numpy(float), weights, edges=edges)]
    return rows


# --------------------------------------------------------------------------- the whole job


def laps_on_grid(laps, track, mask=None) -> list[Measured]:
    """Each lap's measured speed and time-step weights on ``track``'s distance grid.

    ``mask`` (bool per grid point, default all) marks the points that count in the RMSE.
    """
    out = []
    for lap in laps:
        speed, weights = measured_on_grid(lap, track)
        out.append(Measured(lap, speed, weights, np.ones(speed.size, bool) if mask is None else mask))
    return out


def noise_floor_kmh(measured: list[Measured]) -> float:
    """Lap-to-lap scatter of the logged laps: the RMSE no model of one car can beat."""
    if len(measured) < 2:
        return 0.0
    values = []
    for i in range(len(measured)):
        for j in range(i + 1, len(measured)):
            a, b = measured[i], measured[j]
            w = 0.5 * (a.weights + b.weights)
            values.append(KMH * weighted_rmse(a.speed - b.speed, w) / math.sqrt(2.0))
    return float(np.mean(values))


def circuit_noise_kmh(track, vehicle, laps) -> float:
    """The speed RMSE that the noise of a circuit built from the laps' GPS costs.

    That noise is common to every lap, so the lap-to-lap floor cannot see it, and an effect can
    be fitted to it (downforce to curvature ripple on fast arcs).  The circuit is built again
    from each lap alone and the car's QSS lap on it compared, by distance, with its lap on
    ``track`` (the circuit from all n laps): with one lap's circuit noise s, that difference is
    s sqrt(1 - 1/n) and the circuit from all laps carries s / sqrt(n), so the answer is the
    difference over sqrt(n - 1).  The median over the laps, so that one lap whose circuit alone
    goes wrong (10 Hz GPS with 1 m of noise) does not make every effect look like noise.  On a
    synthetic 3-lap log with 1 m of GPS noise it gives 0.6-0.8 of what the circuit from all laps
    costs against the true circuit.  0 with fewer than two laps.
    """
    if len(laps) < 2:
        return 0.0
    grid = np.linspace(0.0, 1.0, max(int(track.length / track.ds), 100), endpoint=False)

    def speed(circuit):
        table = solve_qss(circuit, vehicle).table
        return np.interp(grid, table["s"].to_numpy() / circuit.length, table["v"].to_numpy(), period=1.0)

    reference = speed(track)
    differences = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")    # the circuit's own warnings were said once already
        for lap in laps:
            try:
                alone = track_from_log(lap, track.ds, laps=[lap])
            except LapsimError:
                continue                   # no circuit from this lap alone: it tells nothing
            differences.append(math.sqrt(float(np.mean((speed(alone) - reference) ** 2))))
    if len(differences) < 2:
        return 0.0
    return KMH * float(np.median(differences)) / math.sqrt(len(laps) - 1)


def select_effects(track, vehicle, base: Fit, usable: list[Candidate], training, holdout, floor: float,
                   say=lambda message: None) -> tuple[list[Fit], list[dict], Fit | None]:
    """Forward selection (module docstring, step 3).

    Returns the first round's fits (every candidate alone, best first), the steps (each round's
    best trial, its gain, threshold and whether it was taken) and the final model (None if no
    effect was taken).
    """
    current, chosen, steps, first_round = base, [], [], None
    by_name = {c.effect: c for c in usable}
    while len(chosen) < MAX_EFFECTS:
        at_floor = floor > 0 and current.holdout_kmh <= NOISE_FACTOR * floor
        if at_floor and first_round is not None:
            break
        remaining = [c for c in usable if c.effect not in current.effects]
        if not remaining:
            break
        trials = []
        for candidate in remaining:
            say(f"round {len(chosen) + 1}: fitting {' + '.join([*current.effects, candidate.effect])}")
            trials.append(_fit_model(track, vehicle, chosen, candidate, training, holdout, current.values))
        trials.sort(key=lambda f: f.holdout_kmh)
        if first_round is None:
            first_round = trials
        trial = trials[0]
        new = len(by_name[trial.effect].parameters)
        gain, spread = step_gain(current, trial)
        taken = (not at_floor) and significant(current, trial, new)
        steps.append({
            "step": len(chosen) + 1,
            "effect": trial.effect,
            "new_parameters": new,
            "values": {k: v for k, v in trial.values.items() if k.split(".", 1)[0] == trial.effect},
            "holdout_rmse_before_kmh": current.holdout_kmh,
            "holdout_rmse_after_kmh": trial.holdout_kmh,
            "train_rmse_after_kmh": trial.train_rmse_kmh,
            "gain": gain,
            "gain_spread": spread,
            "threshold": gain_threshold(new),
            "taken": bool(taken),
            "why_not": "" if taken else ("the model is at the noise floor" if at_floor else
                                         f"gain {gain:.3f} below the threshold {gain_threshold(new):.3f} "
                                         f"for {new} parameter(s), or within twice its spread {spread:.3f}"),
        })
        if not taken:
            break
        chosen.append(by_name[trial.effect])
        current = trial
    return first_round or [], steps, (current if chosen else None)


def diagnose(track, vehicle, laps, holdout_laps=None, *, fmu_check: bool = True, variant_fmu=None,
             progress=None, circuit_from_log: bool = False) -> Diagnosis:
    """Diagnose ``vehicle`` against the logged ``laps`` on ``track`` (see the module docstring).

    ``circuit_from_log``: ``track`` was built from these laps' GPS (``track_from_log``); the
    speed error its noise causes (:func:`circuit_noise_kmh`) is added to the lap-to-lap floor.
    """
    if not laps:
        raise LapsimError("diagnose needs at least one logged lap")
    laps = sorted(laps, key=lambda lap: lap.lap_time)
    train_laps = laps[:1]
    held_laps = list(holdout_laps or laps[1:])
    if held_laps:
        training = laps_on_grid(train_laps, track)
        holdout = laps_on_grid(held_laps, track)
    else:  # one lap: fit on two sectors, score on the third, in turn
        training, holdout = _sector_folds(train_laps[0], track)
    floor = noise_floor_kmh(laps_on_grid(laps, track)) if len(laps) > 1 else 0.0
    circuit = circuit_noise_kmh(track, vehicle, laps) if circuit_from_log else 0.0
    total_floor = math.hypot(floor, circuit)     # what no model of the car can beat on this circuit

    say = progress or (lambda message: None)
    say("calibrating the base model")
    base = _fit_candidate(track, vehicle, None, training, holdout)
    pool, skipped = candidates(vehicle)
    usable = []
    for candidate in pool:
        reason = candidate.usable(vehicle, track)
        if reason:
            skipped[candidate.effect] = reason
        else:
            usable.append(candidate)
    first_round, steps, final = select_effects(track, vehicle, base, usable, training, holdout, total_floor, say)

    if final is not None:
        cause = final.effects[0] if len(final.effects) == 1 else list(final.effects)
    elif total_floor > 0 and base.holdout_kmh <= NOISE_FACTOR * total_floor:
        cause = "none"
    elif total_floor == 0 and base.train_rmse_kmh < 2.0:
        cause = "none"
    else:
        cause = "unexplained"

    extended = final.vehicle if final else base.vehicle
    reference = laps_on_grid(train_laps, track)[0]
    before = speeds_on_grid(track, base.vehicle, {})[0]
    after = speeds_on_grid(track, extended, {})[0]
    phases = phase_table(track, reference, before, after)
    held_phases = phase_table(track, holdout[0], before, after) if held_laps else []
    result = Diagnosis(cause, base, first_round, skipped, phases, worst_places(track, reference, before), floor,
                       steps=steps, final=final, holdout_phases=held_phases,
                       reported={c.effect: c.reported for c in usable}, circuit_noise_kmh=circuit)
    result.extended_vehicle = extended
    models = {"base": base.vehicle, **({"extended": extended} if final else {})}
    result.envelope = envelope_comparison(track, train_laps[0], models)
    if fmu_check:
        say("checking with the FMU driver lap")
        try:
            result.fmu_check, result.variant_fmu = _fmu_check(track, base.vehicle, result.extended_vehicle,
                                                             held_laps or train_laps, variant_fmu if final else None)
        except LapsimError as exc:
            say(f"FMU check failed: {exc}")
            result.fmu_check = {"error": f"FMU check failed: {exc}"}
    return result


def _sector_folds(lap, track, folds: int = 3):
    speed, weights = measured_on_grid(lap, track)
    edges = np.linspace(0, speed.size, folds + 1).astype(int)
    training, holdout = [], []
    for k in range(folds):
        left_out = np.zeros(speed.size, bool)
        left_out[edges[k]:edges[k + 1]] = True
        training.append(Measured(lap, speed, weights, ~left_out))
        holdout.append(Measured(lap, speed, weights, left_out))
    return training, holdout


def _fmu_check(track, base_vehicle, extended_vehicle, laps, variant_path) -> tuple[dict, Path | None]:
    """Driver lap through the FMU before (base) and after (extended), against the held-out laps."""
    variant = None
    fmu = None
    if variant_path is not None:
        variant = build_variant_fmu(extended_vehicle, variant_path)
        fmu = CarFmu(variant, check_current=False)
    # a lap more than 1 % from the QSS lap of the same car, or a stuck one, raises: the check
    # failed, and that is what gets reported
    before = checked_fmu_lap(track, base_vehicle)
    after = checked_fmu_lap(track, extended_vehicle, fmu) if extended_vehicle is not base_vehicle else before

    def summary(result):
        metrics = [compare_lap(lap, result).metrics for lap in laps]
        return (float(np.mean([m["speed_rmse_kmh"] for m in metrics])),
                float(np.mean([m["lap_time_error_pct"] for m in metrics])))

    rmse_before, error_before = summary(before)
    rmse_after, error_after = summary(after)
    check = {
        "laps": [lap.number for lap in laps],
        "rmse_before_kmh": rmse_before,
        "rmse_after_kmh": rmse_after,
        "lap_time_error_before_pct": error_before,
        "lap_time_error_after_pct": error_after,
        "fmu_lap_time_before_s": before.lap_time,
        "fmu_lap_time_after_s": after.lap_time,
    }
    return check, variant


# --------------------------------------------------------------------------- the FMU variant

# vehicle -> Modelica modifiers of LapSim.Vehicles.ExtendedCar
def _modifiers(vehicle) -> list[str]:
    values = extended_parameters(vehicle)
    arrays: dict[str, list[float]] = {}
    scalars = []
    for key, value in values.items():
        if "[" in key:
            arrays.setdefault(key.split("[")[0], []).append(value)
        else:
            scalars.append(f"{key} = {value!r}")
    scalars += [f"{name} = {{{', '.join(repr(v) for v in items)}}}" for name, items in arrays.items()]
    return scalars


def build_variant_fmu(vehicle, output) -> Path:
    """ExtendedCar with ``vehicle`` (its effects included) as the FMU's default values."""
    from lapsim.build import build_fmu  # here: the build extra (pymoca, casadi) only for a variant FMU

    with tempfile.TemporaryDirectory(prefix="lapsim-variant-") as work:
        library = Path(work) / LIBRARY_NAME
        shutil.copytree(MODELICA_DIR / LIBRARY_NAME, library)
        effects = ", ".join(f"{e}: {p}" for e, p in vehicle.effects.items()) or "none"
        modifiers = ",\n    ".join(_modifiers(vehicle))
        (library / "Vehicles" / "Diagnosed.mo").write_text(
            "within LapSim.Vehicles;\n"
            f'model Diagnosed "ExtendedCar for {vehicle.name}; effects {effects}"\n'
            f"  extends LapSim.Vehicles.ExtendedCar(\n    {modifiers});\n"
            "end Diagnosed;\n"
        )
        return build_fmu("LapSim.Vehicles.Diagnosed", output=output, library=library)


# --------------------------------------------------------------------------- inputs and report


def track_with_log_elevation(track, lap, smoothing_m: float = 50.0):
    """The track with the lap's logged altitude as its elevation profile, when it has none."""
    if track.elevation is not None or "altitude" not in lap.data:
        return track
    distance = lap.data["distance"].to_numpy(float)
    altitude = lap.data["altitude"].to_numpy(float)
    ok = np.isfinite(distance) & np.isfinite(altitude)
    if ok.sum() < 10:
        return track
    scale = track.length / distance[ok][-1]
    profile = np.interp(track.s, distance[ok] * scale, altitude[ok])
    # GPS altitude is noisy; a centred moving average over smoothing_m, wrapped around the lap
    width = max(int(round(smoothing_m / track.ds)) | 1, 3)
    padded = np.concatenate([profile[-width:], profile, profile[:width]]) if track.closed else np.pad(profile, width, mode="edge")
    smooth = np.convolve(padded, np.ones(width) / width, mode="same")[width:-width]
    smooth -= np.linspace(0.0, smooth[-1] - smooth[0], smooth.size)  # a lap ends where it starts
    return dataclasses.replace(track, elevation=smooth - smooth[0])
