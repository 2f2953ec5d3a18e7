"""Vehicle identification from a log: ``lapsim identify``.

A small team has logs, rarely a dyno sheet or a coast-down test.  This module makes a vehicle
file from a log: it fills in what the log supports and keeps the rest from a base vehicle
(``--base``, else the bundled touring car), and it says where every value came from
(``"log"``, ``"base"``, ``"default"``, or ``"given"`` on the command line) and how uncertain it is.

Method (the numbers are in :mod:`lapsim.identify._fits`)
------------------------------------------------------
Samples: the canonical channels on a uniform time grid; longitudinal acceleration from the
``lon_acc`` channel (kinematic, as GPS loggers and ``lapsim synth`` log it) else the
Savitzky-Golay derivative of speed; grade ``sin(theta)`` from ``d(altitude)/ds`` with the
altitude smoothed over 100 m of distance (zero without an altitude channel).

* **Gears.** ``ln(w / v)`` over steady driven samples (v > 5 m/s, throttle on, ratio not
  changing, small jerk): a histogram smoothed with a 0.4 % Gaussian, its peaks at least 5 %
  apart, each refined to the median of the samples within 1.5 %.  Overall ratio
  ``i = R w / v`` with the base's rolling radius ``R``; gearbox ratio ``i / i_f`` with
  ``--final-drive`` or the base's final drive.  Found clusters are matched, in order, to the
  base's gears by the smallest squared log distance (a circuit often never uses first gear);
  unmatched base gears are kept.  Shift points: the engine speed just before each change to
  the next higher gear under power; ``shift_rpm`` is their median.
* **Full-load torque.**  Full-throttle samples in a gear (throttle >= 98 % of its full level
  for +-0.1 s, the same gear +-0.25 s): the force balance
  ``m (a + g sin theta) = eta T(w) w / v - c2 v^2 - c0 m g`` (``i / R = w / v``, so the
  rolling radius cancels) is a linear least-squares problem in the torque at 3-12 rpm nodes
  (piecewise linear, a light second-difference penalty), ``c2`` and ``c0``; gear diversity
  separates drag from torque.  ``eta`` is the base's driveline efficiency: assumed, not
  identified; the torque is the effective one at the wheels divided by ``eta``, so rotating
  inertia is folded into it.  Without a throttle channel the full load is the 80th
  percentile per rpm bin of the accelerating phases between shifts, with drag and rolling
  resistance from the other fits or the base.  Outside the logged rpm range the base torque
  curve is kept, scaled to meet the identified curve at its ends; at most 16 points.
* **Coast-down** (textbook Ex. 4.1 generalised): every lift-off phase (throttle closed, brake
  released, not shifting, >= 0.5 s) gives ``decel = k2 v^2 + g u0`` by least squares.  In gear
  the engine braking adds to the deceleration (a car log rarely has a clutch-in coast), so a
  coast-down mostly in gear is reported as an upper bound and not combined.  Fewer than 3
  phases, under 4 s in all, or speeds spanning less than 1.3:1: not identifiable.
* **Braking phases**: ``m (a + g sin theta) = -k_b (p - p_rest) - c2 v^2 - c0 m g`` gives the brake
  gain (deceleration per bar) and a third estimate of ``c2``.
* **Drag**: the resolved ``c2`` estimates (standard error < 30 %) are combined by inverse
  variance (scaled by the Birge ratio when they disagree); ``CdA = (c2 - u1 m g) / (1/2 rho)``
  with the base's ``u1`` and ``rho``; ``Cd = CdA / A`` with the base's frontal area.  The
  torque is refitted with the combined ``c2``.
* **Grip**: the tyre's longitudinal acceleration (resistances and grade added back) and the
  lateral acceleration, smoothed over 0.5 s (moving average); the braking and cornering side
  only (forward acceleration is mostly the engine's limit, and full throttle is left out); the
  envelope is the 95 % quantile of ``sqrt(ax^2 + ay^2) / g`` minus the noise bias (``z_0.95``
  times the accelerometer noise left after smoothing).  The same envelope per speed band, and
  per side (lateral, braking, traction: :func:`lapsim.analysis.grip_envelope`, the diagnosis's
  rule); a rise of the envelope with ``v^2`` (weighted fit, slope > 2 sigma and > 5 %) is
  downforce, written as the ``downforce`` effect with the ClA it implies.  The vehicle file's
  mu is the grip the driver *used* where the lap's corner speeds are set: the median over the
  corner apexes (speed minima turning at >= 0.5 g) of ``|a_y| m / (m g + 1/2 rho ClA v^2)``;
  the envelope (the most the car gave anywhere) is reported beside it as ``friction_envelope``.
  A beginner on new slicks corners well under the envelope at most apexes, and a file with the
  envelope's mu laps several per cent too fast.  The braking side's twin: the median over the
  braking zones (tyre deceleration above 0.4 g for 1 s) of the combined grip used at each
  zone's peak; when it is more than 2 sigma below the cornering mu it is written as the
  ``friction_ellipse`` effect's ``mu_braking`` (traction mu = the cornering mu, exponent 2).
* **Brakes**: peak deceleration; ``max_brake_force`` is the largest tyre braking force of the
  log (the car was never braked harder: a lower bound of the brake system), unless the base's
  is smaller.
* Uncertainties: 1 sigma from a block bootstrap over phases (200 replicates, seeded); the torque
  band is the 5-95 % range of the bootstrap.

API
---
``identify_vehicle(data, mass, *, drive=None, base=None, final_drive=None, source="") -> Identification``
(``data``: a ``Log``, a ``Lap`` or a DataFrame of canonical channels) and
``identify_log(path, mass, *, drive=None, base=None, lap="all", final_drive=None)``.
``Identification.vehicle`` is the validated Vehicle, ``.values`` maps each quantity to an
:class:`Estimate`, ``.not_identified`` maps a quantity to the reason, ``.to_dict()`` is the JSON.
The report is :func:`lapsim.identify._report.identification_report_html`.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lapsim.errors import LapsimError, LogError
from lapsim.identify._fits import (
    U0_MAX_SE,
    U0_PLAUSIBLE,
    CoastFit,
    GearFit,
    LongitudinalFit,
    fit_coastdown,
    fit_gears,
    fit_longitudinal,
)
from lapsim.identify._grip import BrakeFit, GripFit, fit_brakes, fit_grip
from lapsim.identify._samples import Samples, prepare_samples
from lapsim.logs import Lap, Log, read_log, select_lap
from lapsim.model import EXAMPLE_VEHICLE, MASS_RANGE_KG, MAX_GEARS, MAX_TABLE_POINTS, Vehicle, load_vehicle
from lapsim.units import G0, KMH, RPM

__all__ = ["Estimate", "Identification", "identify_vehicle", "identify_log", "MIN_MASS_KG", "MAX_MASS_KG"]

MIN_MASS_KG, MAX_MASS_KG = MASS_RANGE_KG   # one rule: the vehicle file's physical range
RESOLVED_REL_SE = 0.3          # a c2 estimate with a larger relative standard error is not used
TABLE_MIN_GAP_RPM = 150.0      # base torque points kept outside the logged range must be this far away


@dataclass
class Estimate:
    """One value of the identified vehicle: where it came from and how sure it is."""

    value: Any
    source: str                  # "log" | "base" | "default" | "given"
    uncertainty: Any = None      # 1 sigma (same unit), a band, or None
    unit: str = ""
    note: str = ""

    def to_dict(self) -> dict:
        return {"value": _plain(self.value), "source": self.source, "uncertainty": _plain(self.uncertainty),
                "unit": self.unit, "note": self.note}


def _plain(x):
    """JSON-ready copy (numpy scalars and arrays to Python, NaN to None)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


@dataclass
class Identification:
    vehicle: Vehicle
    base: Vehicle
    base_source: str                         # "base" | "default"
    base_name: str
    values: dict[str, Estimate]
    not_identified: dict[str, str]
    notes: list[str]
    samples: Samples
    gears: GearFit
    longitudinal: LongitudinalFit
    coast: CoastFit
    brakes: BrakeFit
    grip: GripFit
    drag_estimates: list[dict] = field(default_factory=list)
    gear_numbers: list[int] = field(default_factory=list)   # base gear number (1-based) of each cluster
    source: str = ""
    data_label: str = ""

    def to_dict(self) -> dict:
        g, lf, c, b, gr = self.gears, self.longitudinal, self.coast, self.brakes, self.grip
        out: dict[str, Any] = {
            "log": self.source, "data": self.data_label, "base": self.base_name, "base_source": self.base_source,
            "vehicle_name": self.vehicle.name,
            "values": {k: e.to_dict() for k, e in self.values.items()},
            "not_identified": dict(self.not_identified),
            "notes": list(self.notes),
        }
        out["gears"] = {
            "identified": g.identified, "reason": g.reason,
            "clusters": [{"gear": n, "engine_per_road_speed_rad_per_m": float(cx),
                          "overall_ratio": float(cx * self.base.wheel_radius), "relative_se": float(se),
                          "relative_spread": float(sp), "samples": int(ct), "phases": int(ph)}
                         for n, cx, se, sp, ct, ph in zip(self.gear_numbers, g.centres, g.rel_se, g.rel_spread,
                                                          g.counts, g.phases)],
            "upshifts": [dict(u, from_gear=self._gear_no(u["from_gear"]), to_gear=self._gear_no(u["to_gear"]))
                         for u in g.upshifts],
            "upshift_rpm_median": {f"{self._gear_no(int(k.split('->')[0]))}->{self._gear_no(int(k.split('->')[1]))}": v
                                   for k, v in g.upshift_rpm.items()},
            "max_rpm_logged": g.max_rpm,
        }
        out["torque"] = {
            "identified": lf.identified, "reason": lf.reason, "mode": lf.mode,
            "rpm": (lf.nodes / RPM).tolist(), "torque_nm": lf.torque.tolist(),
            "band_5_nm": lf.band_low.tolist(), "band_95_nm": lf.band_high.tolist(),
            "se_nm": lf.torque_se.tolist(), "samples_per_node": lf.support.tolist(),
            "samples": lf.n_samples, "phases": lf.n_phases, "notes": lf.notes,
            "c2_n_s2_m2": lf.c2, "c2_se": lf.c2_se, "c2_estimated": lf.c2_estimated,
            "u0": lf.c0, "u0_se": lf.c0_se, "u0_estimated": lf.c0_estimated,
        }
        out["coastdown"] = {
            "identified": c.identified, "reason": c.reason, "k2_per_m": c.k2, "k2_se": c.k2_se,
            "cda_m2": next((d["cda_m2"] for d in self.drag_estimates if d["method"].startswith("coast")), None),
            "cda_se_m2": next((d["cda_se_m2"] for d in self.drag_estimates if d["method"].startswith("coast")), None),
            "upper_bound_only": next((d.get("upper_bound_only") for d in self.drag_estimates
                                      if d["method"].startswith("coast")), None),
            "u0": c.u0, "u0_se": c.u0_se, "samples": c.n_samples, "phases": c.n_phases,
            "duration_s": c.duration_s,
            "speed_range_kmh": [KMH * x for x in c.speed_range] if c.speed_range else None,
            "in_gear_fraction": c.in_gear_fraction, "notes": c.notes,
        }
        out["brakes"] = {
            "peak_deceleration_m_s2": b.peak_decel, "peak_tyre_brake_force_n": b.peak_tyre_force,
            "gain_n_per_bar": b.gain * 1e5 if b.gain is not None else None,
            "gain_se_n_per_bar": b.gain_se * 1e5 if b.gain_se is not None else None,
            "resting_pressure_bar": b.offset / 1e5 if b.offset is not None else None, "c2_n_s2_m2": b.c2, "c2_se": b.c2_se, "samples": b.n_samples,
            "phases": b.n_phases, "reason": b.reason,
        }
        out["grip"] = {
            "identified": gr.identified, "reason": gr.reason, "mu": gr.mu, "mu_se": gr.mu_se,
            "quantile": gr.quantile, "accelerometer_noise_g": gr.noise_g, "noise_bias_removed_g": gr.noise_bias_g,
            "bands": gr.bands.to_dict(orient="records") if gr.bands is not None else [],
            "slope_g_per_m2_s2": gr.slope_per_v2, "slope_se": gr.slope_se, "intercept_g": gr.intercept_g,
            "downforce_indicated": gr.downforce_indicated, "cl_a_m2_if_downforce": gr.cl_a_m2, "notes": gr.notes,
            "by_side": gr.sides.to_dict(orient="records") if gr.sides is not None else [],
            "apex_mu": gr.apex_mu, "apex_mu_se": gr.apex_mu_se,
            "apexes": gr.apexes.to_dict(orient="records") if gr.apexes is not None else [],
            "braking_mu": gr.braking_mu, "braking_mu_se": gr.braking_mu_se,
            "braking_zones": gr.braking_zones.to_dict(orient="records") if gr.braking_zones is not None else [],
        }
        out["drag_estimates"] = self.drag_estimates
        return _plain(out)

    def _gear_no(self, cluster_1based: int) -> int:
        k = cluster_1based - 1
        return self.gear_numbers[k] if 0 <= k < len(self.gear_numbers) else cluster_1based


# ============================================================================= helpers
def _check_mass(mass) -> float:
    try:
        m = float(mass)
    except (TypeError, ValueError):
        raise LapsimError(f"mass must be a number of kg (got {mass!r})") from None
    if not (math.isfinite(m) and MIN_MASS_KG <= m <= MAX_MASS_KG):
        raise LapsimError(f"mass {mass!r} kg is impossible for a car with its driver "
                          f"(expected {MIN_MASS_KG:g} to {MAX_MASS_KG:g} kg)")
    return m


def _data_frame(data) -> tuple[pd.DataFrame, str]:
    if isinstance(data, Log):
        return data.channels, data.name
    if isinstance(data, Lap):
        return data.data, Path(data.source).name if data.source else f"lap {data.number}"
    if isinstance(data, pd.DataFrame):
        return data, "<data>"
    raise LapsimError(f"identify: expected a Log, a Lap or a DataFrame, got {type(data).__name__}")


def _match_gears(observed: np.ndarray, base: np.ndarray) -> list[int]:
    """0-based base gear index of every observed ratio (both lowest gear first), order kept."""
    n_obs, n_base = observed.size, base.size
    if n_obs >= n_base:
        return list(range(n_obs))
    best, best_cost = None, math.inf
    lo, lb = np.log(observed), np.log(base)
    for combo in itertools.combinations(range(n_base), n_obs):
        cost = float(np.sum((lo - lb[list(combo)]) ** 2))
        if cost < best_cost:
            best, best_cost = list(combo), cost
    return best


def _fill_gears(identified: dict[int, float], base: tuple[float, ...], n: int) -> tuple[list[float], list[str]]:
    """Gearbox ratios 1..n: identified where known, base elsewhere, made strictly decreasing."""
    ratios, sources = [], []
    for k in range(n):
        if k in identified:
            ratios.append(identified[k])
            sources.append("log")
        else:
            ratios.append(base[k] if k < len(base) else math.nan)
            sources.append("base")
    # a kept base gear that breaks the order is replaced by the neighbouring step of the log
    known = sorted(identified)
    steps = [identified[b] / identified[a] for a, b in zip(known[:-1], known[1:]) if b == a + 1]
    step = float(np.exp(np.mean(np.log(steps)))) if steps else 0.8
    for k in range(n):
        if sources[k] == "log":
            continue
        lower = next((ratios[j] for j in range(k - 1, -1, -1) if sources[j] == "log"), None)
        upper = next((ratios[j] for j in range(k + 1, n) if sources[j] == "log"), None)
        r = ratios[k]
        if (lower is not None and not r < lower) or (upper is not None and not r > upper) or not math.isfinite(r):
            if lower is not None and upper is not None:
                r = math.sqrt(lower * upper)
            elif upper is not None:
                r = upper / step
            else:
                r = lower * step
            sources[k] = "base (adjusted to keep the gears in order)"
        ratios[k] = r
    return ratios, sources


def _torque_table(lf: LongitudinalFit, base: Vehicle) -> tuple[list[float], list[float], list[str]]:
    """Identified nodes plus the base curve outside them, scaled to meet them; at most 16 points."""
    nodes, torque = list(lf.nodes), list(lf.torque)
    bw, bt = np.asarray(base.engine_speed_table), np.asarray(base.engine_torque_table)
    gap = TABLE_MIN_GAP_RPM * RPM
    low_scale = torque[0] / float(base.engine_torque(nodes[0]))
    high_scale = torque[-1] / float(base.engine_torque(nodes[-1]))
    below = [(w, t * low_scale) for w, t in zip(bw, bt) if w < nodes[0] - gap]
    above = [(w, t * high_scale) for w, t in zip(bw, bt) if w > nodes[-1] + gap]
    room = MAX_TABLE_POINTS - len(nodes)
    if len(below) + len(above) > room:
        # keep the outermost base points and thin the rest evenly, in proportion to each side
        n_below = min(len(below), max(1 if below else 0, round(room * len(below) / (len(below) + len(above)))))
        n_above = min(len(above), room - n_below)
        n_below = room - n_above
        below = [below[i] for i in np.unique(np.round(np.linspace(0, len(below) - 1, n_below)).astype(int))] \
            if n_below > 0 else []
        above = [above[i] for i in np.unique(np.round(np.linspace(len(above) - 1, 0, n_above)).astype(int))] \
            if n_above > 0 else []
    speeds = [w for w, _ in below] + nodes + [w for w, _ in above]
    torques = [t for _, t in below] + torque + [t for _, t in above]
    sources = ["base (scaled)"] * len(below) + ["log"] * len(nodes) + ["base (scaled)"] * len(above)
    torques = [max(0.0, float(t)) for t in torques]
    return [float(w) for w in speeds], torques, sources


def _combine(estimates: list[dict]) -> tuple[float, float, float]:
    """Inverse-variance mean, its standard error (times the Birge ratio if > 1), and that ratio."""
    x = np.array([e["value"] for e in estimates])
    se = np.array([e["se"] for e in estimates])
    w = 1.0 / se ** 2
    mean = float(np.sum(w * x) / np.sum(w))
    err = float(1.0 / math.sqrt(np.sum(w)))
    birge = 1.0
    if x.size > 1:
        chi2 = float(np.sum(w * (x - mean) ** 2))
        birge = math.sqrt(chi2 / (x.size - 1))
    return mean, err * max(1.0, birge), birge


# ============================================================================= the steps
@dataclass
class _Draft:
    """What :func:`identify_vehicle` collects on its way: the values with their sources, what is not
    identified and why, the notes, and the changes to make to the base vehicle."""

    base: Vehicle
    base_source: str                         # "base" | "default"
    values: dict[str, Estimate] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    changes: dict[str, Any] = field(default_factory=dict)

    def keep(self, key, value, unit="", note=""):
        """The base vehicle's value, kept."""
        self.values[key] = Estimate(value, self.base_source, None, unit, note)


def _check_inputs(frame: pd.DataFrame, source: str, drive: str | None, final_drive: float | None) -> None:
    for col in ("time", "speed"):
        if col not in frame:
            raise LogError(f"{source}: no {col!r} channel (identify needs time and speed; "
                           f"file has: {', '.join(map(str, frame.columns))})")
    if len(frame) < 20:
        raise LogError(f"{source}: only {len(frame)} samples, too few to identify anything")
    if drive is not None and drive not in ("FWD", "RWD", "AWD"):
        raise LapsimError(f"drive must be FWD, RWD or AWD (got {drive!r})")
    if final_drive is not None and not (math.isfinite(final_drive) and final_drive > 0):
        raise LapsimError(f"final drive must be a positive number (got {final_drive!r})")


def _given_and_assumed(d: _Draft, s: Samples, mass: float, drive: str | None, final_drive: float | None,
                       fd: float) -> None:
    """The values given on the command line or kept from the base, and the notes on the samples."""
    values, notes, keep, base, base_source = d.values, d.notes, d.keep, d.base, d.base_source
    values["mass_kg"] = Estimate(mass, "given", None, "kg", "vehicle with driver, from the command line")
    values["drive"] = Estimate(drive or base.drive, "given" if drive else base_source)
    notes.append(f"longitudinal acceleration from the {s.accel_source}; "
                 + ("grade from d(altitude)/ds, altitude smoothed over 100 m" if s.has_grade
                    else "no altitude channel: the road is taken as level"))
    if s.throttle is None:
        notes.append("no throttle channel: full load is found from positive acceleration between shifts, "
                     "and lift-off (coast-down) phases cannot be found")
    rho, area, u1 = base.air_density, base.frontal_area, base.rolling_resistance_u1
    eta = base.driveline_efficiency
    R = base.wheel_radius
    keep("driveline_efficiency", eta, "", "assumed (a log cannot separate it from the engine torque): the "
         "torque curve is the wheel torque divided by this value")
    keep("rolling_radius_m", R, "m", "not identifiable from GPS speed and rpm alone")
    keep("air_density_kg_m3", rho, "kg/m^3")
    keep("frontal_area_m2", area, "m^2", "Cd = CdA / frontal area")
    keep("rolling_resistance_u1_s2_m2", u1, "s^2/m^2", "not separable from drag (both grow with v^2)")
    values["final_drive_ratio"] = Estimate(fd, "given" if final_drive is not None else base_source, None, "",
                                           "splits the overall ratios into gearbox x final drive")


def _identify_gears(d: _Draft, gears: GearFit, fd: float) -> list[int]:
    """Gear ratios, shift and rev limit from the gear fit; returns the base gear number of each cluster."""
    values, missing, notes, changes, keep = d.values, d.missing, d.notes, d.changes, d.keep
    base, base_source = d.base, d.base_source
    R = base.wheel_radius
    gear_numbers: list[int] = []
    if gears.identified:
        overall = gears.centres * R
        idx = _match_gears(overall, np.asarray(base.gear_ratios) * fd)
        n = max(len(base.gear_ratios), max(idx) + 1) if gears.n < len(base.gear_ratios) else gears.n
        n = min(n, MAX_GEARS)
        ratios, gsrc = _fill_gears({k: overall[j] / fd for j, k in enumerate(idx)}, base.gear_ratios, n)
        gear_numbers = [k + 1 for k in idx]
        changes["gear_ratios"] = tuple(ratios)
        unc = [float(gears.rel_se[idx.index(k)] * ratios[k]) if k in idx else None for k in range(n)]
        values["gear_ratios"] = Estimate(ratios, "log" if all(x == "log" for x in gsrc) else "log+base", unc, "",
                                         "per gear: " + ", ".join(f"{k + 1}: {src}" for k, src in enumerate(gsrc)))
        values["overall_ratios"] = Estimate([float(x) for x in overall], "log",
                                            [float(x * se) for x, se in zip(overall, gears.rel_se)], "",
                                            f"gears {', '.join(map(str, gear_numbers))}: engine / wheel speed, "
                                            f"R w / v with R = {R:g} m")
        if gears.n < len(base.gear_ratios):
            unused = [k + 1 for k in range(len(base.gear_ratios)) if k not in idx]
            missing["gear_ratios (gears " + ", ".join(map(str, unused)) + ")"] = (
                "not used under power in the log; kept from the " + base_source + " vehicle")
        if gears.n > len(base.gear_ratios):
            notes.append(f"the log shows {gears.n} gears, the base vehicle has {len(base.gear_ratios)}")
        # shifts
        ups = [u["rpm"] for u in gears.upshifts]
        if ups:
            shift = float(np.median(ups))
            rev_log = gears.max_rpm or shift
            rev = max(base.rev_limit / RPM, rev_log, shift)
            changes["shift_speed"] = shift * RPM
            changes["rev_limit"] = rev * RPM
            values["shift_rpm"] = Estimate(shift, "log", float(1.2533 * np.std(ups) / math.sqrt(len(ups)))
                                           if len(ups) > 1 else None, "rpm",
                                           f"median of {len(ups)} upshifts")
            values["rev_limit_rpm"] = Estimate(rev, "log" if rev > base.rev_limit / RPM else base_source, None,
                                               "rpm", f"highest engine speed logged {rev_log:.0f} rpm "
                                               "(99.8 % quantile): a lower bound")
        else:
            missing["shift_rpm"] = "no upshift under power found in the log"
            keep("shift_rpm", base.shift_speed / RPM, "rpm")
            keep("rev_limit_rpm", base.rev_limit / RPM, "rpm")
    else:
        missing["gear_ratios"] = gears.reason
        missing["shift_rpm"] = gears.reason
        keep("gear_ratios", list(base.gear_ratios))
        keep("shift_rpm", base.shift_speed / RPM, "rpm")
        keep("rev_limit_rpm", base.rev_limit / RPM, "rpm")
    return gear_numbers


def _identify_rolling_resistance(d: _Draft, lf: LongitudinalFit, coast: CoastFit, coast_combinable: bool,
                                 c0_base: float) -> tuple[float | None, float, float | None]:
    """u0 from the full-load phases and the coast-down: (identified u0 or None, final u0, its se)."""
    values, missing, notes, changes, keep, base_source = d.values, d.missing, d.notes, d.changes, d.keep, d.base_source
    c0 = lf.c0 if lf.identified and lf.c0_estimated else None
    c0_se = lf.c0_se if c0 is not None else None
    c0_src = "full-load phases"
    if coast.identified:
        if coast_combinable and coast.u0_se and coast.u0_se < U0_MAX_SE:
            if c0 is None:
                c0, c0_se, c0_src = coast.u0, coast.u0_se, "coast-down"
            else:
                c0, c0_se, _ = _combine([{"value": c0, "se": c0_se}, {"value": coast.u0, "se": coast.u0_se}])
                c0_src = "full-load phases and coast-down"
    if c0 is not None and not (U0_PLAUSIBLE[0] <= c0 <= U0_PLAUSIBLE[1]):
        notes.append(f"rolling resistance u0 from the {c0_src} is implausible ({c0:.4f}): kept from the base")
        c0 = None
    if c0 is None:
        c0_final, c0_final_se = c0_base, None
        keep("rolling_resistance_u0", c0_base, "", "not identifiable from the log (a constant force is not "
             "resolved next to the torque and the drag): kept")
        why = [lf.c0_reason if lf.identified else f"no full-load fit ({lf.reason})"]
        if not coast.identified:
            why.append("coast-down: " + coast.reason)
        elif not coast_combinable:
            why.append(f"coast-down in gear (engine braking): u0 {coast.u0:.4f} is an upper bound")
        else:
            why.append(f"coast-down: u0 {coast.u0:.4f} +- {coast.u0_se or float('nan'):.4f}, not resolved")
        missing["rolling_resistance_u0"] = ("; ".join(w for w in why if w) +
                                            f"; kept from the {base_source} vehicle ({c0_base:g})")
    else:
        c0_final, c0_final_se = c0, c0_se
        changes["rolling_resistance_u0"] = c0
        values["rolling_resistance_u0"] = Estimate(c0, "log", c0_se, "", f"from the {c0_src}; only "
                                                   "plausible, it is the weakest value of the fit")
    return c0, c0_final, c0_final_se


def _identify_drag(d: _Draft, lf: LongitudinalFit, brakes: BrakeFit, coast: CoastFit, coast_combinable: bool,
                   mass: float, c2_roll: float, c2_base: float) -> tuple[list[dict], float]:
    """CdA from the resolved c2 estimates combined: (every estimate, the final c2)."""
    values, missing, notes, changes, keep = d.values, d.missing, d.notes, d.changes, d.keep
    base, base_source = d.base, d.base_source
    rho, area, u1 = base.air_density, base.frontal_area, base.rolling_resistance_u1
    drag: list[dict] = []
    if lf.identified and lf.c2_estimated and lf.c2_se:
        drag.append({"method": "full-load phases (joint with the torque curve)", "value": lf.c2, "se": lf.c2_se})
    if brakes.c2 is not None and brakes.c2_se:
        drag.append({"method": "braking phases (with the brake pressure)", "value": brakes.c2, "se": brakes.c2_se})
    if coast.identified and coast.k2_se:
        drag.append({"method": "coast-down (lift-off phases)", "value": coast.k2 * mass, "se": coast.k2_se * mass,
                     "upper_bound_only": not coast_combinable})
    for e in drag:
        e["cda_m2"] = (e["value"] - c2_roll) / (0.5 * rho)
        e["cda_se_m2"] = e["se"] / (0.5 * rho)
        e["resolved"] = bool(e["value"] > 0 and e["se"] < RESOLVED_REL_SE * e["value"]
                             and not e.get("upper_bound_only"))
    usable = [e for e in drag if e["resolved"]]
    if usable:
        c2, c2_se, birge = _combine(usable)
        if birge > 2.0:
            notes.append("the drag estimates disagree (Birge ratio {:.1f}): {}; the combined value's "
                         "uncertainty is scaled up".format(birge, "; ".join(
                             f"{e['method']} CdA {e['cda_m2']:.3f} +- {e['cda_se_m2']:.3f}" for e in usable)))
        cda = (c2 - c2_roll) / (0.5 * rho)
        cda_se = c2_se / (0.5 * rho)
        if cda <= 0:
            notes.append(f"the identified CdA {cda:.3f} m^2 is not positive: drag kept from the base")
            usable = []
    if usable:
        values["cda_m2"] = Estimate(cda, "log", cda_se, "m^2", "from " + " and ".join(e["method"] for e in usable)
                                    + f"; u1 = {u1:g} s^2/m^2 of the base taken off")
        values["drag_coefficient"] = Estimate(cda / area, "log", cda_se / area, "",
                                              f"CdA / frontal area ({area:g} m^2, base)")
        changes["drag_coefficient"] = cda / area
        c2_final = c2
    else:
        why = "; ".join(f"{e['method']}: {e['value']:.3g} +- {e['se']:.2g} N s^2/m^2" for e in drag) or \
            "no full-load, braking or coast-down phase resolves it"
        missing["cda_m2"] = f"not identifiable ({why}); kept from the {base_source} vehicle"
        keep("cda_m2", base.drag_coefficient * area, "m^2")
        keep("drag_coefficient", base.drag_coefficient)
        c2_final = c2_base
    return drag, c2_final


def _identify_torque(d: _Draft, lf: LongitudinalFit) -> None:
    """The torque table, peak torque and power from the (refitted) full-load fit."""
    values, missing, changes, keep, base = d.values, d.missing, d.changes, d.keep, d.base
    eta = base.driveline_efficiency
    if lf.identified:
        speeds, torques, tsrc = _torque_table(lf, base)
        changes["engine_speed_table"] = tuple(speeds)
        changes["engine_torque_table"] = tuple(torques)
        k = int(np.argmax(lf.torque))
        values["engine_torque_nm"] = Estimate(
            [float(t) for t in torques], "log+base",
            {"rpm": [float(w / RPM) for w in lf.nodes], "band_5": lf.band_low.tolist(), "band_95": lf.band_high.tolist()},
            "N m", f"log at {len(lf.nodes)} nodes {lf.nodes[0] / RPM:.0f}-{lf.nodes[-1] / RPM:.0f} rpm "
                   f"({lf.mode}); outside them the base curve scaled to meet them")
        values["engine_speed_rpm"] = Estimate([float(w / RPM) for w in speeds], "log+base", None, "rpm",
                                              ", ".join(tsrc))
        values["peak_torque_nm"] = Estimate(float(lf.torque[k]), "log", float(lf.torque_se[k]), "N m",
                                            f"at {lf.nodes[k] / RPM:.0f} rpm, driveline efficiency {eta:g} assumed")
        power = lf.torque * lf.nodes
        kp = int(np.argmax(power))
        values["peak_power_kw"] = Estimate(float(power[kp] / 1e3), "log", float(lf.torque_se[kp] * lf.nodes[kp] / 1e3),
                                           "kW", f"at {lf.nodes[kp] / RPM:.0f} rpm (within the logged range)")
    else:
        missing["engine_torque_nm"] = lf.reason
        keep("engine_torque_nm", list(base.engine_torque_table), "N m")
        keep("engine_speed_rpm", [w / RPM for w in base.engine_speed_table], "rpm")


def _identify_grip(d: _Draft, grip: GripFit) -> None:
    """The friction coefficient (grip used at the apexes), the envelope and any downforce."""
    values, missing, notes, changes, keep, base = d.values, d.missing, d.notes, d.changes, d.keep, d.base
    if grip.identified:
        envelope_note = (f"{100 * grip.quantile:.0f} % quantile of the combined tyre acceleration on the "
                         f"braking / cornering side, noise bias {grip.noise_bias_g:.3f} g removed")
        values["friction_envelope"] = Estimate(grip.mu, "log", grip.mu_se, "", envelope_note + ": the most the car "
                                               "gave; the vehicle file takes the grip used at the apexes")
        if grip.apex_mu is not None:
            mu, mu_se = grip.apex_mu, grip.apex_mu_se
            note = (f"median grip used at {len(grip.apexes)} corner apexes (|a_y| over the load, downforce "
                    f"taken off): the mu that gives the driver's corner speeds; the envelope is {grip.mu:.3f}")
        else:
            mu, mu_se, note = grip.mu, grip.mu_se, envelope_note
        changes["friction_coefficient"] = mu
        values["friction_coefficient"] = Estimate(mu, "log", mu_se, "", note)
        notes.extend(grip.notes)
        effects = {k: dict(v) for k, v in base.effects.items()}
        if grip.downforce_indicated:
            effects["downforce"] = {"cl_a_m2": grip.cl_a_m2}
            changes["effects"] = effects
            values["downforce.cl_a_m2"] = Estimate(grip.cl_a_m2, "log", None, "m^2",
                                                   "from the rise of the grip envelope with v^2 (written as the "
                                                   "downforce effect)")
        _identify_braking_grip(d, grip, mu, mu_se, effects)
    else:
        missing["friction_coefficient"] = grip.reason
        keep("friction_coefficient", base.friction_coefficient)


def _identify_braking_grip(d: _Draft, grip: GripFit, mu: float, mu_se: float | None, effects: dict) -> None:
    """A braking grip clearly below the cornering grip is written as the ``friction_ellipse`` effect.

    Clearly: the two medians more than twice their combined 1-sigma apart. The traction side
    keeps the lateral mu (the neutral value): on the throttle the log shows the engine's limit
    more than the tyres', and the ellipse's exponent keeps 2, which the envelope's quantiles do
    not resolve.
    """
    if grip.braking_mu is None:
        return
    sigma = math.hypot(grip.braking_mu_se or 0.0, mu_se or 0.0)
    zones = len(grip.braking_zones)
    if mu - grip.braking_mu <= 2.0 * sigma:
        d.notes.append(f"grip used in braking {grip.braking_mu:.3f} +- {grip.braking_mu_se:.3f} (median over {zones} "
                       f"braking zones) is within 2 sigma of the cornering grip {mu:.3f}: the friction circle is kept")
        return
    effects["friction_ellipse"] = {"mu_braking": grip.braking_mu, "mu_traction": mu, "exponent": 2.0}
    d.changes["effects"] = effects
    d.values["friction_ellipse.mu_braking"] = Estimate(
        grip.braking_mu, "log", grip.braking_mu_se, "",
        f"median grip used at the peak of {zones} braking zones (combined acceleration over the load), "
        f"below the cornering grip {mu:.3f}: written as the friction_ellipse effect (traction mu = the "
        "cornering mu, exponent 2)")


def _identify_brakes(d: _Draft, brakes: BrakeFit, mass: float) -> None:
    """Peak deceleration, the brake force bound and the brake gain."""
    values, missing, changes, base = d.values, d.missing, d.changes, d.base
    if brakes.peak_decel is not None:
        values["peak_deceleration_g"] = Estimate(brakes.peak_decel / G0, "log", None, "g",
                                                 "kinematic deceleration with grade, smoothed over 0.25 s")
        peak = brakes.peak_tyre_force
        if peak > base.max_brake_force:
            note = "the log brakes harder than the base allows"
        else:
            note = (f"the largest tyre braking force in the log (base {base.max_brake_force:.0f} N): "
                    "the car was never braked harder, a lower bound of the brakes")
        changes["max_brake_force"] = peak
        values["max_brake_force_n"] = Estimate(peak, "log", None, "N", note)
    if brakes.identified_gain:
        values["brake_gain_m_s2_per_bar"] = Estimate(brakes.gain * 1e5 / mass, "log",
                                                     brakes.gain_se * 1e5 / mass if brakes.gain_se else None,
                                                     "m/s^2 per bar", f"deceleration per bar of brake pressure "
                                                     f"above the resting reading {brakes.offset / 1e5:.2f} bar, from {brakes.n_phases} "
                                                     "braking phases")
    else:
        missing["brake_gain_m_s2_per_bar"] = brakes.reason or "no brake pressure channel"


# ============================================================================= main entry
def identify_vehicle(data, mass, *, drive: str | None = None, base: Vehicle | None = None,
                     final_drive: float | None = None, source: str = "", data_label: str = "all") -> Identification:
    """Identify a vehicle from logged channels; see the module docstring."""
    mass = _check_mass(mass)
    frame, name = _data_frame(data)
    source = source or name
    _check_inputs(frame, source, drive, final_drive)
    base_source = "base" if base is not None else "default"
    base = base if base is not None else load_vehicle(EXAMPLE_VEHICLE)
    base_name = base.name
    g = base.gravity
    d = _Draft(base, base_source)

    s = prepare_samples(frame)
    if not s.valid.any() or np.nanmax(s.v) < 5.0:
        raise LogError(f"{source}: the car never moves faster than 5 m/s: nothing to identify")
    fd = float(final_drive) if final_drive is not None else base.final_drive_ratio
    _given_and_assumed(d, s, mass, drive, final_drive, fd)
    rho, u1, eta = base.air_density, base.rolling_resistance_u1, base.driveline_efficiency
    cla_base = float(base.effects.get("downforce", {}).get("cl_a_m2", 0.0))
    # c2 and c0 of the base, the starting point: the rolling term that grows with v^2 belongs to c2
    c2_roll = u1 * mass * g + base.rolling_resistance_u0 * 0.5 * rho * cla_base
    c2_base = 0.5 * rho * base.drag_coefficient * base.frontal_area + c2_roll
    c0_base = base.rolling_resistance_u0

    gears = fit_gears(s, max_gears=MAX_GEARS)
    d.changes.update({"mass": mass, "drive": drive or base.drive, "final_drive_ratio": fd})
    gear_numbers = _identify_gears(d, gears, fd)

    # torque, drag, rolling resistance
    lf = fit_longitudinal(s, gears, mass=mass, eta=eta, gravity=g, c2_given=c2_base, c0_given=c0_base)
    coast = fit_coastdown(s, gears if gears.identified else None, gravity=g)
    coast_combinable = coast.identified and not (coast.in_gear_fraction is not None and coast.in_gear_fraction > 0.5)
    c0, c0_final, c0_final_se = _identify_rolling_resistance(d, lf, coast, coast_combinable, c0_base)
    brakes = fit_brakes(s, mass=mass, gravity=g, c2=c2_base, c0=c0_final, estimate_c2=True)
    drag, c2_final = _identify_drag(d, lf, brakes, coast, coast_combinable, mass, c2_roll, c2_base)
    if not coast.identified:
        d.missing["coastdown"] = coast.reason
    # refit the torque with the final drag and rolling resistance
    if lf.identified:
        lf = fit_longitudinal(s, gears, mass=mass, eta=eta, gravity=g, c2_given=c2_final, c0_given=c0_final,
                              c2_fixed=True, c0_fixed=True)
        lf.c0, lf.c0_estimated, lf.c0_se = c0_final, c0 is not None, c0_final_se
    _identify_torque(d, lf)

    # grip and brakes
    grip = fit_grip(s, mass=mass, gravity=g, c2=c2_final, c0=c0_final, rho=rho)
    _identify_grip(d, grip)
    brakes = fit_brakes(s, mass=mass, gravity=g, c2=c2_final, c0=c0_final, estimate_c2=True)
    _identify_brakes(d, brakes, mass)
    if lf.identified and lf.notes:
        d.notes.extend(n for n in lf.notes if n not in d.notes)
    d.notes.extend(coast.notes)

    label = f"identified from {source}" + (f" ({data_label})" if data_label and data_label != "all" else "")
    d.changes["name"] = f"{base.name}, {label}"
    vehicle = base.with_params(**d.changes)
    return Identification(vehicle=vehicle, base=base, base_source=base_source, base_name=base_name, values=d.values,
                          not_identified=d.missing, notes=d.notes, samples=s, gears=gears, longitudinal=lf,
                          coast=coast, brakes=brakes, grip=grip, drag_estimates=drag, gear_numbers=gear_numbers,
                          source=source, data_label=data_label)


def identify_log(path, mass, *, drive: str | None = None,
                 base: str | os.PathLike | Vehicle | None = None, lap: Any = "all",
                 final_drive: float | None = None) -> Identification:
    """Read a log (a path, or a Log already read) and identify the vehicle from the whole session
    (``lap="all"``), the fastest lap or lap N."""
    mass = _check_mass(mass)
    base_vehicle = load_vehicle(base) if isinstance(base, (str, os.PathLike)) else base
    log = path if isinstance(path, Log) else read_log(path)
    log.require("time", "speed")
    if isinstance(lap, str) and lap.strip().lower() == "all":
        data, label = log, "all"
    else:
        chosen = select_lap(log, lap)
        data, label = chosen, f"lap {chosen.number}"
    return identify_vehicle(data, mass, drive=drive, base=base_vehicle, final_drive=final_drive,
                            source=log.name, data_label=label)
