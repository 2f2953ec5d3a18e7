"""Circuit fingerprint: what a circuit demands of a car, from one simulated or logged lap.

Terms
-----
A *lap trace* is the lap on the track's distance grid (``track.s``, step ``ds``): the speed,
the time of every step to the next point, and per step a phase:

braking
    simulated: the QSS step needs a brake force (``LapResult.table.brake_force > 0``);
    logged: the brake pressure is above ``BRAKE_ON_PA`` (5 bar), or without a brake channel
    the longitudinal acceleration is below ``-BRAKING_DECEL_G`` (0.3 g).
full throttle
    not braking and the throttle at least ``FULL_THROTTLE`` (95 %) (simulated: the QSS step is
    the full-load step, throttle 1).
part throttle
    neither braking nor full throttle: the driver (or the QSS at a corner-limited speed) holds
    the speed.  Braking, full and part throttle are shares of the lap *time* and add up to 1.
cornering
    the lateral acceleration ``v^2 |kappa|`` (lap speed, track curvature) is at least
    ``CORNERING_SHARE`` (one half) of the lap's peak (its 99th percentile, so that one spike of
    curvature does not set it).  It overlaps the others (trail braking, full throttle out of
    a corner); also a share of the lap time.

Corners are those of :func:`lapsim.analysis.find_corners` on the lap's speed and the track
curvature (a speed minimum at least 8 km/h deep, radius below 400 m nearby), classed by apex
speed: slow below ``SLOW_KMH`` (100 km/h), fast above ``FAST_KMH`` (160 km/h), medium between.
A curve taken flat out has no speed minimum and is not a corner here: it shows in the
cornering share.
A *braking event* is the deceleration of one corner, from its braking point to its apex
(corners module); its severity is the speed it loses, its peak deceleration (the speed trace
differentiated over 10 m: ``(v(s+5 m)^2 - v(s-5 m)^2) / (2 * 10 m)``) and the kinetic energy it
takes per kilogram, ``(v_entry^2 - v_apex^2) / 2``.

Top speed is the lap's highest speed; the time above 90 % of it is the time of the steps whose
mean speed is at or above ``0.9 v_top``.

Sensitivity (the paper's design of experiments, normalized): a two-level full factorial over
``mu`` (friction_coefficient), ``CdA`` (drag_coefficient at the car's frontal area), ``mass``
and ``power`` (the ``power_loss.torque_scale`` effect: the full-load torque, so the power, at
every engine speed), each at ``p0 exp(+-h)``, ``h = SENSITIVITY_STEP`` (0.05), 16 QSS laps in one
``qss_batch`` call.  The normalized main effect

    e_p = (mean ln T | p high - mean ln T | p low) / (2 h)   ~  d ln T / d ln p

is the lap time's elasticity: -0.5 means 1 % more of p takes 0.5 % off the lap.  Also given in
seconds per percent, ``e_p T / 100``.  It always comes from simulation (a logged lap has the
vehicle's model lap on the same track for it).

Similarity of two circuits: the RMS over the features in ``FEATURES`` of the difference
divided by the feature's scale (phase shares and elasticities: 0.05; corners and braking
events per km: 0.25 /km).  "Known" circuits are the circuits bundled with lapsim
(``KNOWN_CIRCUITS``) and every circuit given to ``lapsim circuit --compare``, each fingerprinted
with the same vehicle; the closest known circuit is the one at the smallest distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lapsim.errors import LapsimError
from lapsim.model import EXAMPLE_TRACK
from lapsim.solvers.qss import qss_batch, solve_qss
from lapsim.units import G0, KMH

from ._compare import measured_on_grid
from ._corners import find_corners, trace_measures

SLOW_KMH = 100.0            # corner classes by apex speed
FAST_KMH = 160.0
FULL_THROTTLE = 0.95        # throttle fraction counted as full throttle
BRAKE_ON_PA = 5e5           # brake pressure counted as braking (5 bar)
BRAKING_DECEL_G = 0.3       # ... without a brake channel: deceleration counted as braking
TOP_SPEED_SHARE = 0.9
CORNERING_SHARE = 0.5       # cornering: lateral acceleration >= this share of the lap's peak
DECEL_BASELINE_M = 10.0
SENSITIVITY_STEP = 0.05     # ln-step of the factorial levels: p0 exp(+-0.05), about +-5 %
SENSITIVITY_FACTORS = {"mu": "friction_coefficient", "CdA": "drag_coefficient", "mass": "mass",
                       "power": "power_loss.torque_scale"}
FEATURES = (("phases", "full_throttle_share", 0.05), ("phases", "braking_share", 0.05),
            ("phases", "part_throttle_share", 0.05), ("phases", "cornering_share", 0.05), ("corners_by_speed_class", "slow_per_km", 0.25),
            ("corners_by_speed_class", "medium_per_km", 0.25), ("corners_by_speed_class", "fast_per_km", 0.25),
            ("braking", "events_per_km", 0.25), ("top_speed", "share_above_90pct", 0.05),
            ("sensitivity", "mu", 0.05), ("sensitivity", "CdA", 0.05), ("sensitivity", "mass", 0.05),
            ("sensitivity", "power", 0.05))


def known_circuits() -> list[Path]:
    """The circuit files bundled with lapsim (the first "known" circuits)."""
    return [Path(EXAMPLE_TRACK)]


@dataclass
class LapTrace:
    """One lap on the track grid: speed [m/s] at the points, and per step (point i to i+1) its
    time [s] and phase flags."""

    distance: np.ndarray
    speed: np.ndarray
    step_time: np.ndarray
    braking: np.ndarray
    full_throttle: np.ndarray
    lap_time: float
    source: str                  # "simulated" | "logged"


def simulated_trace(track, result) -> LapTrace:
    """The LapTrace of a QSS LapResult on ``track`` (one row per track point)."""
    table = result.table
    v = table["v"].to_numpy(float)
    t = table["t"].to_numpy(float)
    if v.size != np.asarray(track.s).size:
        raise LapsimError("circuit: the simulated table is not on the track's grid")
    end = float(result.lap_time) if track.closed else t[-1]
    step = np.diff(np.append(t, end))
    braking = table["brake_force"].to_numpy(float) > 0
    full = ~braking & (table["throttle"].to_numpy(float) >= FULL_THROTTLE)
    return LapTrace(np.asarray(track.s, float), v, step, braking, full, float(result.lap_time), "simulated")


def logged_trace(lap, track) -> LapTrace:
    """The LapTrace of a logged lap on ``track`` (its distance scaled to the track, 3 % at most)."""
    data = lap.data
    if "throttle" not in data:
        raise LapsimError(f"circuit: lap {lap.number} has no throttle channel for the full-throttle share "
                          f"(lap has: {', '.join(map(str, data.columns))})")
    if "brake" not in data and "lon_acc" not in data:
        raise LapsimError(f"circuit: lap {lap.number} has neither a brake nor a lon_acc channel for the braking share")
    speed, weight = measured_on_grid(lap, track)
    d = data["distance"].to_numpy(float)
    scale = float(d[-1]) / float(track.length)
    s = np.asarray(track.s, float) * scale
    # phases on the log's own samples, carried to the grid by distance (nearest sample)
    throttle = np.nan_to_num(data["throttle"].to_numpy(float), nan=0.0)
    if "brake" in data:
        braking_raw = np.nan_to_num(data["brake"].to_numpy(float), nan=0.0) > BRAKE_ON_PA
    else:
        braking_raw = np.nan_to_num(data["lon_acc"].to_numpy(float), nan=0.0) < -BRAKING_DECEL_G * G0
    order = np.clip(np.searchsorted(d, s), 0, d.size - 1)
    braking = braking_raw[order]
    full = ~braking & (throttle[order] >= FULL_THROTTLE)
    # step times from the logged speed (the grid weights are ds / v), scaled to the lap time
    step = weight * float(lap.lap_time) / float(weight.sum())
    return LapTrace(np.asarray(track.s, float), speed, step, braking, full, float(lap.lap_time), "logged")


def _decel(v: np.ndarray, ds: float, closed: bool) -> np.ndarray:
    """Deceleration [m/s^2, positive when slowing] from the speed over a DECEL_BASELINE_M baseline."""
    h = max(1, int(round(0.5 * DECEL_BASELINE_M / ds)))
    q = v * v
    if closed:
        ahead, behind = np.roll(q, -h), np.roll(q, h)
    else:
        idx = np.arange(q.size)
        ahead, behind = q[np.minimum(idx + h, q.size - 1)], q[np.maximum(idx - h, 0)]
    return -(ahead - behind) / (2.0 * 2 * h * ds)


def lap_time_sensitivity(track, vehicle, *, step: float = SENSITIVITY_STEP) -> dict:
    """Elasticities d ln T / d ln p of the QSS lap time for mu, CdA, mass, power (module doc)."""
    from lapsim.calibrate import coded_design  # lazy: calibrate builds on analysis

    if not (math.isfinite(step) and 0 < step < 1):
        raise LapsimError(f"circuit: the sensitivity step must be in (0, 1) (got {step!r})")
    base = {"friction_coefficient": vehicle.friction_coefficient, "drag_coefficient": vehicle.drag_coefficient,
            "mass": vehicle.mass,
            "power_loss.torque_scale": float(vehicle.effects.get("power_loss", {}).get("torque_scale", 1.0))}
    coded = coded_design(len(SENSITIVITY_FACTORS), "factorial")
    params = {key: base[key] * np.exp(step * coded[:, j]) for j, key in enumerate(SENSITIVITY_FACTORS.values())}
    times = qss_batch(track, vehicle, params).lap_time
    if not np.isfinite(times).all():
        raise LapsimError("circuit: a sensitivity lap has no finite lap time")
    log_t = np.log(times)
    t0 = float(np.exp(log_t.mean()))
    elasticity = {name: float((log_t[coded[:, j] > 0].mean() - log_t[coded[:, j] < 0].mean()) / (2.0 * step))
                  for j, name in enumerate(SENSITIVITY_FACTORS)}
    return {**elasticity,
            "seconds_per_percent": {k: e * t0 / 100.0 for k, e in elasticity.items()},
            "design": f"2^{len(SENSITIVITY_FACTORS)} full factorial, levels p0 exp(+-{step:g}), "
                      f"{coded.shape[0]} QSS laps",
            "parameters": dict(SENSITIVITY_FACTORS)}


def fingerprint(trace: LapTrace, track, vehicle, *, name: str = "", sensitivity: bool = True) -> dict:
    """The fingerprint of one lap trace on ``track`` (module doc), JSON-ready."""
    ds = float(track.ds)
    closed = bool(track.closed)
    v = trace.speed
    total = float(trace.step_time.sum())
    braking_share = float(trace.step_time[trace.braking].sum() / total)
    full_share = float(trace.step_time[trace.full_throttle].sum() / total)
    length_km = float(track.length) / 1000.0

    lateral = v * v * np.abs(np.asarray(track.curvature, float))
    cornering = lateral >= CORNERING_SHARE * float(np.percentile(lateral, 99))
    zones = find_corners(trace.distance, v, np.asarray(track.curvature, float), closed=closed)
    time_at = np.concatenate([[0.0], np.cumsum(trace.step_time)])[:v.size]
    measures = trace_measures(zones, trace.distance, v, time_at, total)
    apex_kmh = KMH * measures["apex_speed"].to_numpy()
    decel = _decel(v, ds, closed)
    events = []
    for row in measures.itertuples():
        i0 = int(round(row.braking_point_m / ds)) % v.size
        i1 = int(round(row.apex_m / ds)) % v.size
        span = np.arange(i0, i1 + 1) if i1 >= i0 else np.concatenate([np.arange(i0, v.size), np.arange(0, i1 + 1)])
        events.append({"braking_point_m": float(row.braking_point_m), "apex_m": float(row.apex_m),
                       "entry_speed_kmh": KMH * row.entry_speed, "apex_speed_kmh": KMH * row.apex_speed,
                       "drop_kmh": KMH * (row.entry_speed - row.apex_speed),
                       "peak_decel_g": float(decel[span].max() / G0),
                       "distance_m": float(span.size - 1) * ds,
                       "energy_j_per_kg": 0.5 * (row.entry_speed ** 2 - row.apex_speed ** 2)})
    drops = np.array([e["drop_kmh"] for e in events])
    peaks = np.array([e["peak_decel_g"] for e in events])
    v_mid = 0.5 * (v + (np.roll(v, -1) if closed else np.append(v[1:], v[-1])))
    top = float(v.max())
    above = float(trace.step_time[v_mid >= TOP_SPEED_SHARE * top].sum())
    slow = int((apex_kmh < SLOW_KMH).sum())
    fast = int((apex_kmh > FAST_KMH).sum())
    medium = int(apex_kmh.size - slow - fast)
    doc = {
        "circuit": name or str(getattr(track, "name", "")), "source": trace.source,
        "vehicle": getattr(vehicle, "name", ""), "length_m": float(track.length), "lap_time_s": trace.lap_time,
        "phases": {"full_throttle_share": full_share, "braking_share": braking_share,
                   "part_throttle_share": 1.0 - full_share - braking_share,
                   "cornering_share": float(trace.step_time[cornering].sum() / total)},
        "braking": {"events": len(events), "events_per_km": len(events) / length_km,
                    "mean_drop_kmh": float(drops.mean()) if drops.size else 0.0,
                    "max_drop_kmh": float(drops.max()) if drops.size else 0.0,
                    "mean_peak_decel_g": float(peaks.mean()) if peaks.size else 0.0,
                    "max_peak_decel_g": float(peaks.max()) if peaks.size else 0.0,
                    "energy_j_per_kg": float(sum(e["energy_j_per_kg"] for e in events)),
                    "list": events},
        "corners_by_speed_class": {"slow": slow, "medium": medium, "fast": fast,
                                   "slow_per_km": slow / length_km, "medium_per_km": medium / length_km,
                                   "fast_per_km": fast / length_km, "slow_below_kmh": SLOW_KMH,
                                   "fast_above_kmh": FAST_KMH, "apex_speeds_kmh": [float(a) for a in apex_kmh]},
        "top_speed": {"kmh": KMH * top, "time_above_90pct_s": above, "share_above_90pct": above / total},
    }
    if sensitivity:
        doc["sensitivity"] = lap_time_sensitivity(track, vehicle)
    return doc


def fingerprint_distance(a: Mapping, b: Mapping) -> float:
    """RMS of the scaled feature differences of two fingerprints (module doc); NaN if none is shared."""
    terms = []
    for group, key, scale in FEATURES:
        if group in a and group in b and key in a[group] and key in b[group]:
            terms.append(((float(a[group][key]) - float(b[group][key])) / scale) ** 2)
    return float(math.sqrt(sum(terms) / len(terms))) if terms else float("nan")


def _as_simulated(fp: Mapping) -> Mapping:
    """The simulated fingerprint of a circuit (a logged one carries it under "simulated")."""
    if "simulated" not in fp:
        return fp
    return {**fp["simulated"], "sensitivity": fp.get("sensitivity", {})}


def closest_known(target: Mapping, known: Sequence[Mapping]) -> dict:
    """The known fingerprint nearest to ``target``, and every distance, nearest first.

    Compared on the simulated laps of every circuit (same vehicle): a logged lap's phases
    reflect a driver and a car that the model only approximates, the model's do not.
    """
    target = _as_simulated(target)
    ranking = sorted(({"circuit": k["circuit"], "distance": fingerprint_distance(target, _as_simulated(k))}
                      for k in known), key=lambda r: r["distance"])
    if not ranking:
        return {"circuit": None, "distance": None, "ranking": []}
    return {"circuit": ranking[0]["circuit"], "distance": ranking[0]["distance"], "ranking": ranking}


def side_by_side(fingerprints: Sequence[Mapping]) -> list[tuple[str, list]]:
    """Rows (label, values per circuit) for printing fingerprints next to each other."""
    rows = [("circuit", [f["circuit"] for f in fingerprints]), ("source", [f["source"] for f in fingerprints]),
            ("length_m", [f["length_m"] for f in fingerprints]), ("lap_time_s", [f["lap_time_s"] for f in fingerprints]),
            ("top_speed_kmh", [f["top_speed"]["kmh"] for f in fingerprints])]
    for group, key, _ in FEATURES:
        rows.append((f"{group}.{key}" if group != "sensitivity" else f"elasticity.{key}",
                     [f.get(group, {}).get(key, float("nan")) for f in fingerprints]))
    rows.append(("braking.events", [f["braking"]["events"] for f in fingerprints]))
    rows.append(("braking.max_peak_decel_g", [f["braking"]["max_peak_decel_g"] for f in fingerprints]))
    return rows


def circuit_fingerprint(track, vehicle, *, lap=None, name: str = "") -> dict:
    """Fingerprint of ``track`` from ``vehicle``'s QSS lap, or from the logged ``lap`` when given.

    The sensitivity comes from QSS laps either way; a logged fingerprint also carries the
    simulated one under ``"simulated"`` (circuits are matched on simulated laps, see
    :func:`closest_known`).
    """
    simulated = fingerprint(simulated_trace(track, solve_qss(track, vehicle)), track, vehicle, name=name)
    if lap is None:
        return simulated
    logged = fingerprint(logged_trace(lap, track), track, vehicle, name=name, sensitivity=False)
    logged["sensitivity"] = simulated["sensitivity"]
    logged["simulated"] = {k: v for k, v in simulated.items() if k != "sensitivity"}
    return logged
