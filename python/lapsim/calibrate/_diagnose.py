"""Diagnosis: what the simulation gets wrong, which effect explains it, and the gain.

1. Calibrate the base model on the training lap: friction coefficient and drag coefficient
   by least squares on the time-weighted speed residual (the estimation issue's cost).
   The driveline efficiency stays as given: it scales the thrust exactly like a wrong
   torque curve (``power_loss``), so fitting both would make that effect unfindable.
2. Break the residual down by phase (braking, apex, traction, straight) and by place.
3. For every candidate effect (the effect names of ``lapsim.model._vehicle``), fit its parameter
   together with the two base parameters, and score it on held-out data: the other laps
   of the log (or of ``--holdout-log``), or, with a single lap, the sectors left out of
   the fit (cross-validation by sector).
4. Name the cause: the candidate with the lowest held-out error, if its gain over the base
   model is significant: at least ``MIN_GAIN`` of the base error, and larger than the
   spread of the gain across the held-out laps. A bigger model must earn its parameter.
   ``none`` when the base model is already at the noise floor (the lap-to-lap scatter of
   the measured laps themselves), ``unexplained`` when it is not and no candidate helps.
5. Write the extended vehicle file, build the matching FMU variant (ExtendedCar with the
   fitted values as its defaults), and rerun the FMU driver lap: speed RMSE and lap time
   error before -> after on the held-out laps.

The fits use the quasi-steady solver (milliseconds per lap, and a whole finite-difference
Jacobian is one vectorised ``qss_batch`` call); the FMU runs only for the final check.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lapsim.analysis import compare_lap, measured_on_grid, weighted_rmse
from lapsim.calibrate import _lsq as lsq
from lapsim.errors import LapsimError
from lapsim.solvers.qss import qss_batch
from lapsim.units import KMH

BASE_PARAMETERS = ("friction_coefficient", "drag_coefficient")
MIN_GAIN = 0.25  # a candidate must cut the held-out RMSE by at least this fraction
NOISE_FACTOR = 1.6  # base held-out RMSE within this factor of the noise floor: nothing to explain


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


CANDIDATES = (
    Candidate("downforce", (Parameter("downforce.cl_a_m2", 0.3, 0.0, 8.0),), "cl_a_m2"),
    Candidate("cornering_drag", (Parameter("cornering_drag.cornering_stiffness_n_per_rad", 3e5, 5e3, 1e8, log=True),),
              "cornering_stiffness_n_per_rad"),
    Candidate("grade", (Parameter("grade.elevation_scale", 0.5, 0.0, 3.0),), "elevation_scale"),
    Candidate("traction_limit", (Parameter("traction_limit.cg_height_m", 0.4, 0.02, 2.5),), "cg_height_m"),
    Candidate("rotating_inertia", (Parameter("rotating_inertia.engine_inertia_kg_m2", 0.05, 0.0, 3.0),),
              "engine_inertia_kg_m2"),
    Candidate("wind", (Parameter("wind.speed_m_s", 2.0, 0.0, 30.0), Parameter("wind.direction_deg", 0.0, -360.0, 360.0)),
              "speed_m_s"),
    Candidate("shift_time", (Parameter("shift_time.shift_time_s", 0.1, 0.0, 1.5),), "shift_time_s"),
    Candidate("power_loss", (Parameter("power_loss.torque_scale", 0.95, 0.3, 1.5),), "torque_scale"),
)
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
    effect: str
    values: dict[str, float]
    uncertainty: dict[str, float]
    train_rmse_kmh: float
    holdout_rmse_kmh: list[float]
    vehicle: object
    note: str = ""

    @property
    def holdout_kmh(self) -> float:
        return float(np.mean(self.holdout_rmse_kmh))


@dataclass
class Diagnosis:
    cause: str
    base: Fit
    candidates: list[Fit]
    skipped: dict[str, str]
    phases: list[dict]
    worst_places: list[dict]
    noise_floor_kmh: float
    fmu_check: dict = field(default_factory=dict)
    extended_vehicle: object = None
    variant_fmu: Path | None = None

    @property
    def best(self) -> Fit | None:
        return next((c for c in self.candidates if c.effect == self.cause), None)

    def to_json(self) -> dict:
        best = self.best
        reported = next((c.reported for c in CANDIDATES if best is not None and c.effect == best.effect), None)
        key = f"{self.cause}.{reported}" if reported else None
        out = {
            "cause": self.cause,
            "parameter": key,
            "value": best.values.get(key) if best else None,
            "uncertainty": best.uncertainty.get(key) if best else None,
            "rmse_before_kmh": self.fmu_check.get("rmse_before_kmh"),
            "rmse_after_kmh": self.fmu_check.get("rmse_after_kmh"),
            "lap_time_error_before_pct": self.fmu_check.get("lap_time_error_before_pct"),
            "lap_time_error_after_pct": self.fmu_check.get("lap_time_error_after_pct"),
            "qss_holdout_rmse_before_kmh": self.base.holdout_kmh,
            "qss_holdout_rmse_after_kmh": best.holdout_kmh if best else self.base.holdout_kmh,
            "noise_floor_kmh": self.noise_floor_kmh,
            "base_calibration": {"values": self.base.values, "uncertainty": self.base.uncertainty},
            "candidates": [
                {
                    "effect": c.effect,
                    "values": c.values,
                    "uncertainty": c.uncertainty,
                    "train_rmse_kmh": c.train_rmse_kmh,
                    "holdout_rmse_kmh": c.holdout_kmh,
                    "gain": 1.0 - c.holdout_kmh / self.base.holdout_kmh if self.base.holdout_kmh > 0 else 0.0,
                    "significant": significant(self.base, c),
                    "note": c.note,
                }
                for c in self.candidates
            ],
            "skipped": self.skipped,
            "phases": self.phases,
            "worst_places": self.worst_places,
            "fmu_check": self.fmu_check,
            "variant_fmu": str(self.variant_fmu) if self.variant_fmu else None,
        }
        return out


# --------------------------------------------------------------------------- fitting


def _speeds(track, vehicle, params: dict[str, np.ndarray]) -> np.ndarray:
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

    Returns the fitted values by key, their 1-sigma uncertainties and the vehicle with them.
    """
    x0 = np.array([p.to_fit(p.start) for p in parameters])
    lower = np.array([p.to_fit(p.low) for p in parameters])
    upper = np.array([p.to_fit(p.high) for p in parameters])
    steps = np.maximum(1e-3 * np.abs(upper - lower), 1e-6)

    def batch(xs):  # (k, p) fit-space rows -> (k, n) stacked residual rows
        return _residuals(_speeds(track, vehicle, {p.key: p.from_fit(xs[:, i]) for i, p in enumerate(parameters)}),
                          training)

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
    changes, effects = {}, {k: dict(v) for k, v in vehicle.effects.items()}
    for key, value in values.items():
        if "." in key:
            effect, name = key.split(".", 1)
            effects.setdefault(effect, {})[name] = value
        else:
            changes[key] = value
    if "rotating_inertia" in effects:
        effects["rotating_inertia"].setdefault("wheel_inertia_kg_m2", 0.0)
    if "wind" in effects:
        effects["wind"].setdefault("direction_deg", 0.0)
    return vehicle.with_params(**changes, effects=effects)


def _fit_candidate(track, vehicle, candidate: Candidate | None, training, holdout) -> Fit:
    base = [Parameter(name, float(getattr(vehicle, name)), _BASE[name].low, _BASE[name].high)
            for name in BASE_PARAMETERS]
    extra = list(candidate.parameters) if candidate else []
    starts = [extra] if not candidate or candidate.effect != "wind" else [
        [extra[0], Parameter(extra[1].key, d, extra[1].low, extra[1].high)] for d in (0.0, 90.0, 180.0, 270.0)]
    best = None
    for start in starts:
        values, uncertainty = fit(track, vehicle, base + start, training)
        fitted = _apply(vehicle, values)
        speed = _speeds(track, fitted, {})[0]
        train = float(np.sqrt(np.mean([weighted_rmse_kmh(speed, m) ** 2 for m in training])))
        if best is None or train < best.train_rmse_kmh:
            held = [weighted_rmse_kmh(speed, m) for m in holdout]
            best = Fit(candidate.effect if candidate else "base", values, uncertainty, train, held, fitted)
    if candidate and candidate.effect == "wind":
        best.values["wind.direction_deg"] = float((best.values["wind.direction_deg"] + 180.0) % 360.0 - 180.0)
    return best


def significant(base: Fit, candidate: Fit) -> bool:
    """Gain of at least MIN_GAIN, and larger than its spread across the held-out laps."""
    if base.holdout_kmh <= 0:
        return False
    gains = 1.0 - np.array(candidate.holdout_rmse_kmh) / np.array(base.holdout_rmse_kmh)
    spread = float(np.std(gains)) if gains.size > 1 else 0.0
    return bool(gains.mean() >= MIN_GAIN and gains.mean() > 2.0 * spread)


# --------------------------------------------------------------------------- residual breakdown


def _phases(track, measured: Measured, speed: np.ndarray) -> tuple[list[dict], list[dict]]:
    """Residual by driving phase and the worst 100 m windows."""
    v = measured.speed
    accel = v * np.gradient(v, track.ds)
    curved = np.abs(track.curvature) > 1.0 / 300.0
    minima = np.zeros(v.size, dtype=bool)
    window = max(int(round(15.0 / track.ds)), 1)
    for i in np.flatnonzero((v <= np.roll(v, 1)) & (v <= np.roll(v, -1)) & curved):
        minima[max(i - window, 0): i + window + 1] = True
    braking = accel < -2.0
    labels = np.where(minima, "apex", np.where(braking, "braking", np.where(curved, "traction", "straight")))
    error = (speed - v) * KMH
    phases = []
    for name in ("braking", "apex", "traction", "straight"):
        rows = labels == name
        if rows.any():
            w = measured.weights[rows]
            phases.append({
                "phase": name,
                "share_of_time": float(w.sum() / measured.weights.sum()),
                "mean_error_kmh": float(np.sum(w * error[rows]) / w.sum()),
                "rmse_kmh": weighted_rmse(error[rows], w),
            })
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
    return phases, windows[:5]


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


def diagnose(track, vehicle, laps, holdout_laps=None, *, fmu_check: bool = True, variant_fmu=None,
             progress=None) -> Diagnosis:
    """Diagnose ``vehicle`` against the logged ``laps`` on ``track`` (see the module docstring)."""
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

    say = progress or (lambda message: None)
    say("calibrating the base model")
    base = _fit_candidate(track, vehicle, None, training, holdout)
    fits, skipped = [], {}
    for candidate in CANDIDATES:
        reason = candidate.usable(vehicle, track)
        if reason:
            skipped[candidate.effect] = reason
            continue
        say(f"fitting {candidate.effect}")
        fits.append(_fit_candidate(track, base.vehicle, candidate, training, holdout))
    fits.sort(key=lambda f: f.holdout_kmh)

    winners = [f for f in fits if significant(base, f)]
    if winners:
        cause = winners[0].effect
    elif floor > 0 and base.holdout_kmh <= NOISE_FACTOR * floor:
        cause = "none"
    elif floor == 0 and not winners:
        cause = "none" if base.train_rmse_kmh < 2.0 else "unexplained"
    else:
        cause = "unexplained"

    reference = laps_on_grid(train_laps, track)[0]
    phases, worst = _phases(track, reference, _speeds(track, base.vehicle, {})[0])
    result = Diagnosis(cause, base, fits, skipped, phases, worst, floor)
    best = result.best
    result.extended_vehicle = best.vehicle if best else base.vehicle
    if fmu_check:
        say("checking with the FMU driver lap")
        result.fmu_check, result.variant_fmu = _fmu_check(track, base.vehicle, result.extended_vehicle,
                                                         held_laps or train_laps, variant_fmu if best else None)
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
    from lapsim.solvers.fmu import drive_lap
    from lapsim.solvers.fmu import CarFmu

    variant = None
    fmu = None
    if variant_path is not None:
        variant = build_variant_fmu(extended_vehicle, variant_path)
        fmu = CarFmu(variant, check_current=False)
    before = drive_lap(track, base_vehicle)
    after = drive_lap(track, extended_vehicle, fmu) if extended_vehicle is not base_vehicle else before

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
    from lapsim.solvers.fmu import extended_parameters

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
    from lapsim.build import build_fmu
    from lapsim.build import LIBRARY_NAME, MODELICA_DIR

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
    import dataclasses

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
