"""Quasi-steady-state (QSS) lap solver on the point-mass G-G envelope (paper Eqs. 1-11).

The car is a point mass driven at the boundary of its G-G diagram (paper section 2.2):

* grip ``F_max = mu F_z``, ``F_z = m g cos(theta) + 1/2 rho ClA v^2`` (Eqs. 1, 4);
* lateral force ``F_y = m v^2 |kappa|`` (Eq. 5) and the friction circle
  ``F_y^2 + F_x^2 <= F_max^2`` (Eqs. 6-7);
* thrust ``F_e = eta T(w_e) i_g i_f / R`` at full load (Eq. 3) in the best gear at each speed;
* resistances ``F_res``: drag ``1/2 rho Cd A v_rel |v_rel|`` (Eq. 9), rolling
  ``(u0 + u1 v^2) F_z`` (Eqs. 10-11), grade ``m g sin(theta)``, cornering drag ``F_y^2 / C_alpha``.

Per point ``s_i`` of the track's uniform grid (step ``ds``), everything in ``q = v^2``:

1. Corner limit.  Holding a speed in a corner needs a longitudinal force ``F_res``, and that
   force shares the friction circle with ``F_y``.  The limit is the largest ``q`` with
   ``F_y(q)^2 + F_res(q)^2 <= F_max(q)^2`` ("drag compensated"), capped at ``q_cap``, the speed
   at the rev limit in top gear.  Without resistances it is exactly the paper's
   ``v_c = sqrt(g mu R)`` (Eq. 8); with downforce only, ``v^2 = mu m g / (m|kappa| - mu 1/2 rho
   ClA)`` (infinite, i.e. ``q_cap``, when the denominator is <= 0).  The circle takes |F_res|
   whatever its sign: braking to hold the speed down a hill uses grip too.  Without downforce,
   cornering drag and wind ``f(q)`` is a quadratic (closed form), otherwise a safeguarded Newton.
   (On a long constant corner the forward pass would settle on this speed by itself; the limit
   matters for where braking ends, i.e. the corner entry speed.)
2. Backward (braking) pass: ``q_i = min(q_lim,i, q_{i+1} + 2 ds d_{i+1})`` with
   ``m d = min(sqrt(F_max^2 - F_y^2), max_brake_force) + F_res`` (explicit, from the known point).
3. Forward (acceleration) pass under that envelope: ``dq/ds = 2 (F_x - F_res) / m_eff`` with
   ``F_x = min(F_e, sqrt(F_max^2 - F_y^2)[, driven-axle limit])``, integrated with the midpoint
   rule (RK2: ``q_m = q_i + ds a(q_i)``, ``q_{i+1} = q_i + 2 ds a(q_m)``) and clipped at the
   envelope.  Clipping the forward pass at the backward envelope gives exactly
   ``min(forward, backward)`` (the step is monotone) without storing both.
4. Closed laps start the forward pass at the slowest point and repeat the lap until the state at
   the start equals the state at the end (the repeat stops where it meets the first lap, usually
   at once), so the speed at ``s = 0`` equals the speed at ``s = L``; the braking pass likewise.
   Open tracks start from ``v_start`` (default: standing start) and end free (or at ``v_end``).
5. Lap time ``sum(ds / v_mid)``, ``v_mid`` the mean of consecutive speeds; ``t`` is cumulative.

The full-load force envelope is tabulated once per call (and memoised per powertrain) on a
uniform grid of ``xi = (v i_f/R)^2`` (8192 nodes, linear interpolation, best gear per node), so
the loop needs no square root and no search, and per-sample final drive / wheel radius / eta /
torque scale only rescale it.  Rules: ``w_e = v i_g i_f / R``; a gear over the rev limit gives
nothing; below the first table speed the torque is the first value (the clutch slips); past the
table end it is held (as ``Vehicle.engine_torque``).  A batch with more than 16 distinct rev
limits evaluates the gears one by one instead.  Gear choice: the gear with the largest wheel
force among those allowed, where every gear but the top one is allowed up to the vehicle's
``shift_speed`` (the driver lapping the FMU shifts there) and top gear up to the rev limit;
``shift_speed`` overridden per sample is validated but the table uses the vehicle's.

Effects (``vehicle.effects``; every parameter overridable per sample as ``"<effect>.<param>"``;
an effect is off unless it is in ``vehicle.effects`` or one of its parameters is in ``params``,
then its other parameters default to neutral values):

downforce        ``cl_a_m2``: extra ``F_z``; more grip and more rolling resistance.  A negative
                 value (lift) also caps the speed where the tyres would unload.
cornering_drag   ``cornering_stiffness_n_per_rad``: extra resistance ``F_y^2 / C_alpha``.
grade            ``elevation_scale``: ``theta = atan(scale * track.grade())``.
rotating_inertia ``engine_inertia_kg_m2``, ``wheel_inertia_kg_m2`` (all wheels together):
                 ``m_eff = m + (I_w + I_e (i_g i_f)^2) / R^2`` in the gear in use (the
                 textbook's Eq. 4.17), in acceleration only.
power_loss       ``torque_scale`` multiplies the engine torque.
wind             ``speed_m_s``, ``direction_deg``: drag on ``v + u_w cos(heading - direction)``,
                 heading from ``track.heading()``, direction in the same convention (angle from
                 the x axis, counter-clockwise, given in degrees); equal angles are a headwind.
traction_limit   ``cg_height_m`` with ``vehicle.chassis``: the driven axle pushes at most
                 ``mu F_z,driven`` with longitudinal load transfer (textbook Eqs. 4.7-4.8, 4.21):
                 FWD ``F_zf = F_z x_f - m h (a + g sin(theta)) / L``, RWD
                 ``F_zr = F_z (1 - x_f) + m h (a + g sin(theta)) / L`` (aero load shared like the
                 static weight); the implicit acceleration is solved in closed form.  AWD: none.
shift_time       ``shift_time_s``: at every upshift in the forward pass the engine force is off
                 over the next ``v t_s`` metres (a coast of ``t_s``).  The engaged gear only
                 goes down where the braking envelope holds the car, so a coast that drops the
                 speed below the shift point does not hunt between two gears.

Kernels: a batch of N parameter sets runs one loop over the track points, each step vectorised
over N (float64, columns in chunks of 2500, the batch split over two processes when it is large
and the machine has two cores); up to 24 samples run a plain-float loop one by one.  Both share
the set-up, the corner limits, the force table and the lap-time sum, and evaluate the same
expressions in the same order (tests/test_qss.py checks that they agree).  A work array of
n_points x 2500 floats is kept per thread between calls (first touch of fresh memory is slow);
``release_buffers()`` drops it.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from lapsim import powertrain
from lapsim.errors import LapsimError, TrackError, VehicleError
from lapsim.model import EFFECT_LIMITS, EFFECT_PARAMETERS  # one table of effects and their bounds

__all__ = ["LapResult", "BatchResult", "solve_qss", "qss_batch", "release_buffers",
           "EFFECT_PARAMETERS", "FLOAT_FIELDS"]


# --------------------------------------------------------------------------- results


@dataclass
class LapResult:
    """One simulated lap (also produced by ``lapsim.solvers.fmu._driver`` for the FMU lap)."""

    lap_time: float            # s
    table: pd.DataFrame        # t, s, v, a_x, a_y, gear, engine_speed, throttle, brake_force (SI)
    method: str = "qss"        # "qss" | "fmu"

    def by_distance(self, ds: float = 1.0) -> pd.DataFrame:
        """The table on a uniform distance grid (the QSS table already is one)."""
        return _resample(self.table, "s", ds)

    def by_time(self, dt: float = 0.05) -> pd.DataFrame:
        """The table on a uniform time grid (the FMU table already is one)."""
        return _resample(self.table, "t", dt)


def _resample(table: pd.DataFrame, key: str, step: float) -> pd.DataFrame:
    """Linear interpolation of every column on a uniform grid of ``key``; gear is held."""
    if not (np.isfinite(step) and step > 0):
        raise LapsimError(f"resampling step must be > 0 (got {step!r})")
    x = table[key].to_numpy(float)
    grid = np.arange(x[0], x[-1] + 0.5 * step, step)
    out = {}
    for column in table.columns:
        values = table[column].to_numpy(float)
        if column == "gear":
            out[column] = values[np.clip(np.searchsorted(x, grid, side="right") - 1, 0, x.size - 1)]
        else:
            out[column] = np.interp(grid, x, values)
    out[key] = grid
    return pd.DataFrame(out)[list(table.columns)]


@dataclass
class BatchResult:
    """Lap times of N parameter sets, and their speed traces if asked for."""

    lap_time: np.ndarray               # (N,) s
    speed: np.ndarray | None = None    # (N, n_points) m/s, or None


# --------------------------------------------------------------------------- parameters

#: Float fields of ``Vehicle`` that ``params`` may override.
FLOAT_FIELDS = (
    "mass", "drag_coefficient", "frontal_area", "air_density", "friction_coefficient",
    "wheel_radius", "rolling_resistance_u0", "rolling_resistance_u1", "driveline_efficiency",
    "final_drive_ratio", "rev_limit", "shift_speed", "max_brake_force", "gravity",
)
_POSITIVE = ("mass", "frontal_area", "air_density", "friction_coefficient", "wheel_radius",
             "final_drive_ratio", "rev_limit", "shift_speed", "max_brake_force", "gravity")
_NON_NEGATIVE = ("drag_coefficient", "rolling_resistance_u0", "rolling_resistance_u1")

# Value of a parameter when its effect is on but the parameter is not given.
_NEUTRAL = {
    "downforce.cl_a_m2": 0.0,
    "cornering_drag.cornering_stiffness_n_per_rad": math.inf,
    "grade.elevation_scale": 1.0,
    "rotating_inertia.engine_inertia_kg_m2": 0.0,
    "rotating_inertia.wheel_inertia_kg_m2": 0.0,
    "wind.speed_m_s": 0.0,
    "wind.direction_deg": 0.0,
    "shift_time.shift_time_s": 0.0,
    "power_loss.torque_scale": 1.0,
}
_TABLE_NODES = 8192        # force-table nodes per rev-limit group
_TABLE_GROUPS_MAX = 16     # more distinct rev limits than this: per-gear evaluation instead
_Q_FLOOR = 1e-4            # (0.01 m/s)^2: a speed floor so that an impossible hill cannot divide by 0
_SCALAR_MAX_N = 24         # up to this many samples, run the plain-float kernel once per sample
_CHUNK = 2500            # samples per vectorised chunk (work array n x 2500 float64)
_PARALLEL_MIN_N = 1000     # from this many samples, split the batch over two processes
_MAX_LAPS = 12             # closed-lap passes stop when periodic, at the latest after this many


def _fail(key: str, problem: str) -> VehicleError:
    return VehicleError(f"qss parameter {key!r} {problem}")


def _resolve(vehicle, params: Mapping | None) -> tuple[int, dict[str, np.ndarray], set[str]]:
    """Every per-sample value as an (N,) float array, validated; plus the effects that are on."""
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise VehicleError(f"qss params must be a mapping of name -> values (got {type(params).__name__})")
    arrays: dict[str, np.ndarray] = {}
    n = None
    first = None
    for key, raw in params.items():
        if not isinstance(key, str):
            raise VehicleError(f"qss parameter names must be strings (got {key!r})")
        if "." in key:
            effect, param = key.split(".", 1)
            if effect not in EFFECT_PARAMETERS or param not in EFFECT_PARAMETERS[effect]:
                raise _fail(key, "is not an effect parameter (known: "
                            + ", ".join(f"{e}.{p}" for e, ps in EFFECT_PARAMETERS.items() for p in ps) + ")")
        elif key not in FLOAT_FIELDS:
            raise _fail(key, f"is not a float field of Vehicle (known: {', '.join(FLOAT_FIELDS)})")
        try:
            arr = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            raise _fail(key, f"must be numbers (got {type(raw).__name__})") from None
        if arr.ndim > 1:
            raise _fail(key, f"must be a scalar or a 1-D array (got shape {arr.shape})")
        if arr.ndim == 1:
            if arr.size == 0:
                raise _fail(key, "is an empty array")
            if n is None:
                n, first = arr.size, key
            elif arr.size != n:
                raise _fail(key, f"has {arr.size} values but {first!r} has {n}: all arrays must have the same length")
        arrays[key] = arr
    n = 1 if n is None else n

    values: dict[str, np.ndarray] = {}
    for name in FLOAT_FIELDS:
        if name in arrays:
            values[name] = np.broadcast_to(arrays[name], (n,)).astype(float)
        else:
            values[name] = np.full(n, float(getattr(vehicle, name)))

    effects_in = getattr(vehicle, "effects", None) or {}
    on: set[str] = set()
    for effect, names in EFFECT_PARAMETERS.items():
        given = effect in effects_in
        if given or any(f"{effect}.{p}" in arrays for p in names):
            on.add(effect)
            for p in names:
                key = f"{effect}.{p}"
                if key in arrays:
                    values[key] = np.broadcast_to(arrays[key], (n,)).astype(float)
                elif given and p in effects_in[effect]:
                    values[key] = np.full(n, float(effects_in[effect][p]))
                elif key == "traction_limit.cg_height_m" and getattr(vehicle, "chassis", None) is not None:
                    values[key] = np.full(n, float(vehicle.chassis.cg_height))
                elif key in _NEUTRAL:
                    values[key] = np.full(n, _NEUTRAL[key])
                else:
                    raise _fail(key, "is missing")
    unknown = set(effects_in) - set(EFFECT_PARAMETERS)
    if unknown:
        raise VehicleError(f"qss: vehicle effect {sorted(unknown)[0]!r} is not a known effect "
                           f"(known: {', '.join(EFFECT_PARAMETERS)})")

    # Validation, on the values actually used (vehicle values included: a stand-in may be unchecked).
    for key, arr in values.items():
        if key == "cornering_drag.cornering_stiffness_n_per_rad":
            bad = np.isnan(arr) | (arr == -np.inf)
        else:
            bad = ~np.isfinite(arr)
        if bad.any():
            raise _fail(key, f"must be finite (got {arr[bad][0]!r} at sample {int(np.argmax(bad))})")
    for key in _POSITIVE:
        _check(values, key, "> 0", values[key] > 0)
    for key in _NON_NEGATIVE:
        _check(values, key, ">= 0", values[key] >= 0)
    eta = values["driveline_efficiency"]
    _check(values, "driveline_efficiency", "in (0, 1]", (eta > 0) & (eta <= 1))
    for key, (text, test) in EFFECT_LIMITS.items():  # everything must also be finite
        if key in values:
            _check(values, key, text, test(values[key]))
    w0 = float(vehicle.engine_speed_table[0])
    _check(values, "rev_limit", f"above the first table speed {w0!r} rad/s", values["rev_limit"] > w0)
    _check(values, "shift_speed", "above the first table speed and <= rev_limit",
           (values["shift_speed"] > w0) & (values["shift_speed"] <= values["rev_limit"]))
    if "traction_limit" in on and getattr(vehicle, "chassis", None) is None:
        raise VehicleError("qss: effect 'traction_limit' needs vehicle.chassis (wheelbase and weight distribution)")
    drive = getattr(vehicle, "drive", "FWD")
    if drive not in ("FWD", "RWD", "AWD"):
        raise VehicleError(f"qss: vehicle.drive must be FWD, RWD or AWD (got {drive!r})")
    return n, values, on


def _check(values, key, text, ok) -> None:
    if not np.all(ok):
        i = int(np.argmin(ok))
        raise _fail(key, f"must be {text} (got {values[key][i]!r} at sample {i})")


def _track_arrays(track) -> dict:
    """Validated grid, curvature, grade and heading of ``track``."""
    try:
        s = np.asarray(track.s, dtype=float)
        kappa = np.asarray(track.curvature, dtype=float)
    except (TypeError, ValueError, AttributeError) as exc:
        raise TrackError(f"qss: track needs numeric s and curvature arrays ({exc})") from None
    name = getattr(track, "name", "") or "<track>"
    if s.ndim != 1 or s.size < 3:
        raise TrackError(f"track {name!r}: needs at least 3 grid points (got {s.size})")
    if kappa.shape != s.shape:
        raise TrackError(f"track {name!r}: curvature has {kappa.size} points but s has {s.size}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(kappa))):
        raise TrackError(f"track {name!r}: s and curvature must be finite")
    ds = float(track.ds)
    steps = np.diff(s)
    if not ds > 0 or np.max(np.abs(steps - ds)) > 1e-6 * max(ds, 1.0):
        raise TrackError(f"track {name!r}: s must be a uniform grid (ds = {ds!r}, steps {steps.min():g}..{steps.max():g})")
    closed = bool(getattr(track, "closed", True))
    return {"s": s, "kappa": kappa, "ds": ds, "closed": closed, "name": name, "track": track}


def _grade_of(tr) -> np.ndarray:
    if "grade" not in tr:
        g = np.asarray(tr["track"].grade(), dtype=float)
        if g.shape != tr["s"].shape or not np.all(np.isfinite(g)):
            raise TrackError(f"track {tr['name']!r}: grade() must give {tr['s'].size} finite values")
        tr["grade"] = g
    return tr["grade"]


def _heading_of(tr) -> np.ndarray:
    if "heading" not in tr:
        h = np.asarray(tr["track"].heading(), dtype=float)
        if h.shape != tr["s"].shape or not np.all(np.isfinite(h)):
            raise TrackError(f"track {tr['name']!r}: heading() must give {tr['s'].size} finite values")
        tr["heading"] = h
    return tr["heading"]


# --------------------------------------------------------------------------- force table


def _force_table(vehicle, rev: float, band: float) -> dict:
    """Full-load wheel-force envelope G(xi) [N m, per unit of i_f/R], xi = (v i_f/R)^2, best gear.

    ``F_engine(v) = (i_f / R) * G((v i_f / R)^2)`` before eta and torque_scale.  Nodes are
    ``xi_j = j * dxi`` with node m-3 exactly at the top-gear rev limit (the speed cap, so the
    last cell used is free of the cut); the last two nodes lie past it (zero force).  Other rev
    cuts fall inside a cell and are smoothed over it (well under 0.1 m/s).
    """
    gears = np.asarray(vehicle.gear_ratios, dtype=float)
    w_tab = np.asarray(vehicle.engine_speed_table, dtype=float)
    t_tab = np.asarray(vehicle.engine_torque_table, dtype=float)
    xi_top = (rev / gears[-1]) ** 2
    m = _TABLE_NODES
    dxi = xi_top / (m - 3)                        # node m-3 is the rev limit in top gear, q_cap
    u = np.sqrt(np.arange(m) * dxi)               # gearbox output speed, rad/s
    # the powertrain's rule: limiter ramp, gears below top up to the upshift speed
    torque, allowed = powertrain.gear_torques(u, gears, w_tab, t_tab, rev, float(vehicle.shift_speed), band)
    force = np.where(allowed, torque, 0.0).T      # (gears, nodes)
    best = np.argmax(force, axis=0)
    g = force[best, np.arange(m)]
    best[g <= 0] = len(gears) - 1                 # over the rev limit everywhere: top gear
    slope = np.empty(m)
    slope[:-1] = np.diff(g)
    slope[-1] = 0.0
    return {"G": g, "S": slope, "gear": best.astype(np.intp), "dxi": dxi, "xi_top": xi_top,
            "rev": rev, "gears": gears, "w_tab": w_tab, "t_tab": t_tab}


_TABLE_CACHE: dict = {}


def _force_table_cached(vehicle, rev: float, band: float) -> dict:
    """_force_table, memoised on the powertrain (tables are immutable once built)."""
    key = (tuple(vehicle.gear_ratios), tuple(vehicle.engine_speed_table),
           tuple(vehicle.engine_torque_table), float(rev), float(vehicle.shift_speed), band)
    tab = _TABLE_CACHE.get(key)
    if tab is None:
        if len(_TABLE_CACHE) >= 64:
            _TABLE_CACHE.clear()
        tab = _force_table(vehicle, rev, band)
        for k in ("G", "S", "gear"):
            tab[k].setflags(write=False)
        tab["lists"] = (tab["G"].tolist(), tab["S"].tolist(), tab["gear"].tolist())
        _TABLE_CACHE[key] = tab
    return tab


# --------------------------------------------------------------------------- corner limit


def _corner_limit(mk, z0, fg, wind, p, q_cap, newton: bool):
    """Largest q = v^2 with F_y^2 + F_res^2 <= F_max^2 (capped at q_cap); any broadcastable shapes.

    mk = m |kappa|, z0 = m g cos(theta), fg = m g sin(theta), wind = airspeed offset or None;
    p holds mu, u0, u1, cd = 1/2 rho Cd A, cz = 1/2 rho ClA, inv_ca = 1 / C_alpha.
    """
    mu, u0, u1, cd = p["mu"], p["u0"], p["u1"], p["cd"]
    shape = np.broadcast_shapes(np.shape(mk), np.shape(z0), np.shape(fg), np.shape(q_cap),
                                *(np.shape(p[k]) for k in ("mu", "u0", "u1", "cd", "cz", "inv_ca")),
                                () if wind is None else np.shape(wind))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if not newton:
            # f(q) = (mk^2 + r1^2) q^2 + 2 r0 r1 q + r0^2 - F^2, r0 = fg + u0 z0, r1 = u1 z0 + cd.
            fmax = mu * z0
            r0 = fg + u0 * z0
            r1 = u1 * z0 + cd
            dd = (fmax - r0) * (fmax + r0)
            b = r0 * r1
            root = np.sqrt(b * b + (mk * mk + r1 * r1) * dd)
            q = dd / (b + root)
            q = np.where(dd > 0, q, _Q_FLOOR)
            q = np.where(np.isnan(q), np.inf, q)         # 0/0: no curvature and no resistance
            return np.broadcast_to(np.minimum(q, q_cap), shape).copy()
        cz, inv_ca = p["cz"], p["inv_ca"]
        den = mk - mu * cz
        q_pure = np.where(den > 0, mu * z0 / den, np.inf)
        q = np.broadcast_to(np.minimum(q_pure, q_cap), shape).copy()
        args = [np.broadcast_to(np.asarray(a, dtype=float), shape)
                for a in (mk, z0, fg, mu, u0, u1, cd, cz, inv_ca, q_cap)]
        args.append(None if wind is None else np.broadcast_to(np.asarray(wind, dtype=float), shape))
        f0, _ = _f_and_slope(q, *args)
        act = np.flatnonzero((f0 > 0).ravel())
        if act.size == 0:
            return q
        qf = q.ravel()
        sub = [None if a is None else a.ravel()[act] for a in args]
        qa = qf[act].copy()
        fa0, _ = _f_and_slope(np.zeros_like(qa), *sub)
        hi = qa.copy()
        lo = np.zeros_like(qa)
        dead = fa0 >= 0           # cannot even stand still (grade steeper than the grip)
        idx = np.arange(act.size)
        for _ in range(200):
            fa, dfa = _f_and_slope(qa, *[None if a is None else a[idx] for a in sub])
            hi = np.where(fa > 0, qa, hi)
            lo = np.where(fa <= 0, qa, lo)
            step = fa / dfa
            qn = qa - step
            bad = ~((qn > lo) & (qn < hi))
            qn = np.where(bad, 0.5 * (lo + hi), qn)
            done = (np.abs(qn - qa) <= 1e-13 * qa) | (fa == 0) | (hi - lo <= 1e-13 * hi)
            qf_idx = act[idx]
            qf[qf_idx] = qn
            keep = ~done
            if not keep.any():
                break
            idx, qa, lo, hi = idx[keep], qn[keep], lo[keep], hi[keep]
        if dead.any():
            qf[act[dead]] = _Q_FLOOR
        return qf.reshape(shape)


def _f_and_slope(q, mk, z0, fg, mu, u0, u1, cd, cz, inv_ca, q_cap, wind):
    """f(q) = F_y^2 + F_res^2 - F_max^2 and df/dq (for the corner-limit Newton)."""
    fy = mk * q
    fz = z0 + cz * q
    fmax = mu * fz
    if wind is None:
        fd = cd * q
        dfd = cd
    else:
        v = np.sqrt(np.maximum(q, 1e-12))
        vr = v + wind
        fd = cd * vr * np.abs(vr)
        dfd = cd * np.abs(vr) / v
    fres = fd + (u0 + u1 * q) * fz + fg + inv_ca * fy * fy
    dres = dfd + u1 * fz + (u0 + u1 * q) * cz + 2.0 * inv_ca * fy * mk
    f = fy * fy + fres * fres - fmax * fmax
    df = 2.0 * (fy * mk + fres * dres - fmax * mu * cz)
    return f, df


# --------------------------------------------------------------------------- set-up


class _Setup:
    """Everything the kernels need for one set of samples (floats where the batch is uniform)."""

    def __init__(self, tr, vehicle, values: dict, on: set, idx: np.ndarray | None = None):
        self.tr = tr
        self.vehicle = vehicle
        self.on = on
        n = tr["s"].size
        self.n = n
        self.ds = tr["ds"]
        self.closed = tr["closed"]
        self.absk = np.abs(tr["kappa"])

        def val(key):
            a = values[key] if idx is None else values[key][idx]
            if a.size and np.all(a == a[0]):
                return float(a[0])
            return a

        self.size = int(values["mass"].size if idx is None else idx.size)
        m = val("mass")
        g = val("gravity")
        self.m = m
        self.g = g
        self.mg = m * g
        self.mu = val("friction_coefficient")
        self.u0 = val("rolling_resistance_u0")
        self.u1 = val("rolling_resistance_u1")
        rho = val("air_density")
        self.cd = 0.5 * rho * val("drag_coefficient") * val("frontal_area")
        self.cz = 0.5 * rho * val("downforce.cl_a_m2") if "downforce" in on else 0.0
        if "downforce" in on and np.all(np.asarray(self.cz) == 0):
            self.cz = 0.0
        self.down = not (isinstance(self.cz, float) and self.cz == 0.0)
        if "cornering_drag" in on:
            self.inv_ca = 1.0 / val("cornering_drag.cornering_stiffness_n_per_rad")
        else:
            self.inv_ca = 0.0
        self.cdrag = not (isinstance(self.inv_ca, float) and self.inv_ca == 0.0)
        self.fbmax = val("max_brake_force")
        eta = val("driveline_efficiency")
        self.eta = eta
        radius = val("wheel_radius")
        i_f = val("final_drive_ratio")
        self.radius = radius
        self.i_f = i_f
        ifr = i_f / radius
        ts = val("power_loss.torque_scale") if "power_loss" in on else 1.0
        self.force_scale = eta * ts * ifr            # F_engine = force_scale * G(xi)
        self.k2 = 2.0 * self.ds / m                  # 2 ds / m

        # Engine-force table(s): one per distinct rev limit.
        rev_all = values["rev_limit"] if idx is None else values["rev_limit"][idx]
        revs, group = np.unique(rev_all, return_inverse=True)
        self.per_gear = revs.size > _TABLE_GROUPS_MAX
        gears = np.asarray(vehicle.gear_ratios, dtype=float)
        self.gears = gears
        self.gr2 = gears * gears
        self.band = powertrain.limiter_band()
        if not self.per_gear:
            tabs = [_force_table_cached(vehicle, float(r), self.band) for r in revs]
            mnodes = _TABLE_NODES
            self.G = np.concatenate([t["G"] for t in tabs])
            self.S = np.concatenate([t["S"] for t in tabs])
            self.gear_tab = np.concatenate([t["gear"] for t in tabs])
            dxi = np.array([t["dxi"] for t in tabs])[group]
            off = (group * mnodes).astype(np.intp)
            self.offset = int(off[0]) if revs.size == 1 else off
            xs = ifr * ifr / dxi
            self.xscale = float(xs[0]) if np.all(xs == xs[0]) else xs
            if revs.size == 1:
                self.Gl, self.Sl, self.gear_l = tabs[0]["lists"]
        else:
            # The powertrain's rule evaluated per gear and sample (no table).
            self.rev_all = rev_all
            self.ifr = ifr
        self.rev = val("rev_limit")
        # Top-speed bound: the rev limit in top gear (and lift-off, if the car has lift).
        q_cap = (self.rev / (gears[-1] * ifr)) ** 2
        if self.down:
            with np.errstate(divide="ignore"):
                lift = np.where(np.asarray(self.cz) < 0, 0.95 * self.mg / np.abs(self.cz), np.inf)
            q_cap = np.minimum(q_cap, lift)
            if np.ndim(q_cap) == 0:
                q_cap = float(q_cap)
        self.q_cap = q_cap

        # Grade.
        self.grade_on = False
        if "grade" in on:
            scale = val("grade.elevation_scale")
            gr = _grade_of(tr)
            if np.any(gr != 0) and np.any(np.asarray(scale) != 0):
                self.grade_on = True
                self.grade = gr
                self.scale = scale
                if isinstance(scale, float):
                    t = gr * scale
                    c = 1.0 / np.sqrt(1.0 + t * t)
                    self.cos_p = c
                    self.sin_p = t * c
        # Wind.
        self.wind_on = False
        if "wind" in on:
            uw = val("wind.speed_m_s")
            if np.any(np.asarray(uw) != 0):
                self.wind_on = True
                d = np.radians(np.asarray(val("wind.direction_deg"), dtype=float))
                wc = uw * np.cos(d)
                wsn = uw * np.sin(d)
                self.wc = float(wc) if np.ndim(wc) == 0 else wc
                self.ws = float(wsn) if np.ndim(wsn) == 0 else wsn
                h = _heading_of(tr)
                self.ch = np.cos(h)
                self.sh = np.sin(h)
                self.uw_abs = np.abs(uw)
        # Rotating inertia: m_eff = A + B i_g^2.
        self.rot = False
        if "rotating_inertia" in on:
            ie = val("rotating_inertia.engine_inertia_kg_m2")
            iw = val("rotating_inertia.wheel_inertia_kg_m2")
            if np.any(np.asarray(ie) != 0) or np.any(np.asarray(iw) != 0):
                self.rot = True
                self.meff_a = m + iw / (radius * radius)
                self.meff_b = ie * ifr * ifr  # textbook Eq. 4.17: no efficiency on the inertia term
        # Traction limit.
        self.tl = False
        if "traction_limit" in on and vehicle.drive != "AWD":
            self.tl = True
            ch = vehicle.chassis
            xf = float(ch.front_weight_fraction)
            self.tl_sign = 1.0 if vehicle.drive == "FWD" else -1.0
            self.tl_frac = xf if vehicle.drive == "FWD" else 1.0 - xf
            self.tl_hl = m * val("traction_limit.cg_height_m") / float(ch.wheelbase)
        # Shift time.
        self.shift = False
        if "shift_time" in on:
            st = val("shift_time.shift_time_s")
            if np.any(np.asarray(st) > 0):
                self.shift = True
                self.shift_t = st
        self.fast = not (self.down or self.cdrag or self.grade_on or self.wind_on)
        self.plain = self.fast and not (self.rot or self.tl or self.shift)
        self.r0 = self.u0 * self.mg                  # F_res = r1 q + r0 in the fast case
        self.r1 = self.cd + self.u1 * self.mg
        self.fmax2 = (self.mu * self.mg) * (self.mu * self.mg)

    # -- per-point quantities that do not depend on speed -------------------------------
    def point_terms(self, i):
        """(z0, fg) = (m g cos theta, m g sin theta) at point i (floats or arrays)."""
        if not self.grade_on:
            return self.mg, 0.0
        if isinstance(self.scale, float):
            return self.mg * float(self.cos_p[i]), self.mg * float(self.sin_p[i])
        t = self.grade[i] * self.scale
        c = 1.0 / np.sqrt(1.0 + t * t)
        return self.mg * c, self.mg * (t * c)

    def limit_params(self):
        return {"mu": self.mu, "u0": self.u0, "u1": self.u1, "cd": self.cd, "cz": self.cz,
                "inv_ca": self.inv_ca}

    def newton(self) -> bool:
        return self.down or self.cdrag or self.wind_on

    def corner_limits_points(self):
        """q_lim at every point for a single sample (vectorised over the points)."""
        mk = self.m * self.absk
        if self.grade_on:
            z0 = self.mg * self.cos_p
            fg = self.mg * self.sin_p
        else:
            z0, fg = self.mg, 0.0
        wind = self.wc * self.ch + self.ws * self.sh if self.wind_on else None
        return _corner_limit(mk, z0, fg, wind, self.limit_params(), self.q_cap, self.newton())

    def straight_threshold(self) -> float:
        """|kappa| at or below which every sample's corner limit is q_cap (conservative)."""
        qc = np.asarray(self.q_cap, dtype=float)
        vc = np.sqrt(qc)
        mg = np.asarray(self.mg, dtype=float)
        if self.grade_on:
            t = self.grade * (np.max(np.abs(self.scale)))
            tmax = float(np.max(np.abs(t)))
            cmin = 1.0 / math.sqrt(1.0 + tmax * tmax)
            smax = tmax * cmin
        else:
            cmin, smax = 1.0, 0.0
        cz = np.asarray(self.cz, dtype=float)
        vr = vc + (self.uw_abs if self.wind_on else 0.0)
        fz_hi = mg + np.maximum(cz, 0) * qc
        r0 = self.cd * vr * vr + (self.u0 + self.u1 * qc) * fz_hi + mg * smax
        fmin = self.mu * (mg * cmin + np.minimum(cz, 0) * qc)
        dd = fmin * fmin - r0 * r0
        inv = np.asarray(self.inv_ca, dtype=float)
        a = inv * inv
        b = 1.0 + 2.0 * r0 * inv
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(a > 0, 2.0 * dd / (b + np.sqrt(b * b + 4.0 * a * dd)), dd / b)
        y = np.where(dd > 0, y, 0.0)
        k = np.sqrt(y) / (np.asarray(self.m) * qc)
        return 0.99 * float(np.min(k))


# --------------------------------------------------------------------------- scalar kernel
#
# The plain-float kernel (one sample) and the vectorised kernel (a chunk of samples) evaluate
# the same expressions in the same order, so they agree to rounding; tests/test_qss.py checks it.
# "fast" = no downforce, grade, wind or cornering drag: F_z = m g and F_res = r1 q + r0.
# "plain" = fast and no rotating inertia, traction limit or shift time.


def _backward_plain(V, MK, n, i_from, q, check, fmax2, r1, r0, k2, fbmax, floor):
    """Backward pass of the plain case (F_z = m g, F_res = r1 q + r0): the hot loop of one lap."""
    sqrt = math.sqrt
    for i in range(i_from, -1, -1):
        lim = V[i]
        if q >= lim:
            # braking only adds speed going backwards (fb + F_res >= 0): clipped without computing
            if check:
                return True
            q = lim
            continue
        j = i + 1
        if j == n:
            j = 0
        fy = MK[j] * q
        av2 = fmax2 - fy * fy
        fb = sqrt(av2) if av2 > 0.0 else 0.0
        if fb > fbmax:
            fb = fbmax
        qn = q + k2 * (fb + (r1 * q + r0))
        if qn < floor:
            qn = floor
        if qn < lim:
            V[i] = qn
            q = qn
        else:
            if check:
                return True
            q = lim
    return False


def _forward_plain(V, MK, G, S, n, i_to, off, i_from, q, check, fmax2, r1, r0, k2, hk2,
                   fscale, xscale, floor, qcap):
    """Forward pass of the plain case, midpoint (RK2) steps in q; True if it met the stored lap."""
    sqrt = math.sqrt
    drop = k2 * (r1 * qcap + r0)    # the largest speed-squared loss of one step (F_x >= 0)
    for i in range(i_from, i_to):
        j = i + 1
        if j == n:
            j = 0
        lim = V[j]
        if q - drop >= lim:
            # braking zone: the step ends above the ceiling whatever the engine does
            if check:
                return True
            q = lim
            continue
        mk = MK[i]
        # stage 1 at q
        fy = mk * q
        av2 = fmax2 - fy * fy
        x = q * xscale
        jx = int(x)
        jo = jx + off
        ft = fscale * (G[jo] + (x - jx) * S[jo])
        if ft * ft < av2:
            fx = ft
        else:
            avail = sqrt(av2) if av2 > 0.0 else 0.0
            fx = ft if ft < avail else avail
        qm = q + hk2 * (fx - (r1 * q + r0))
        if qm < floor:
            qm = floor
        elif qm > qcap:
            qm = qcap
        # stage 2 at the midpoint
        fy = mk * qm
        av2 = fmax2 - fy * fy
        x = qm * xscale
        jx = int(x)
        jo = jx + off
        ft = fscale * (G[jo] + (x - jx) * S[jo])
        if ft * ft < av2:
            fx = ft
        else:
            avail = sqrt(av2) if av2 > 0.0 else 0.0
            fx = ft if ft < avail else avail
        qn = q + k2 * (fx - (r1 * qm + r0))
        if qn < floor:
            qn = floor
        if qn < lim:
            V[j] = qn
            q = qn
        else:
            if check:
                return True
            q = lim
    return False


def _run_scalar(su: _Setup, v_start=None, v_end=None, gears_out: list | None = None) -> list:
    """Speed squared at every point for one sample (plain floats in the loop).

    With shift_time on, ``gears_out`` (if given) receives the engaged gear index at every point.
    """
    n, ds, closed = su.n, su.ds, su.closed
    V = su.corner_limits_points().tolist()
    MK = (float(su.m) * su.absk).tolist()
    m, mu, u0, u1, cd, cz, inv_ca = (float(x) for x in (su.m, su.mu, su.u0, su.u1, su.cd, su.cz, su.inv_ca))
    down, cdrag, grade_on, wind_on = su.down, su.cdrag, su.grade_on, su.wind_on
    fast, plain = su.fast, su.plain
    r0, r1, fmax2 = float(su.r0), float(su.r1), float(su.fmax2)
    k2, fbmax, fscale, xscale = float(su.k2), float(su.fbmax), float(su.force_scale), float(su.xscale)
    off = int(su.offset)
    G, S, GEAR = su.Gl, su.Sl, su.gear_l
    mg = float(su.mg)
    Z0 = (mg * su.cos_p).tolist() if grade_on else None
    FG = (mg * su.sin_p).tolist() if grade_on else None
    WO = (su.wc * su.ch + su.ws * su.sh).tolist() if wind_on else None
    sqrt = math.sqrt
    floor = _Q_FLOOR

    def resist(i, q, fy2):
        """(fz, fres) at point i, general case."""
        z0 = Z0[i] if grade_on else mg
        fz = z0 + cz * q if down else z0
        if wind_on:
            vr = sqrt(q) + WO[i]
            fd = cd * (vr * abs(vr))
        else:
            fd = cd * q
        fres = fd + (u0 + u1 * q) * fz
        if grade_on:
            fres = fres + FG[i]
        if cdrag:
            fres = fres + inv_ca * fy2
        return fz, fres

    # ---- backward pass: steps i = i_from .. 0, from point j = i + 1 (mod n) to point i
    def backward(i_from, q, check):
        if fast:
            return _backward_plain(V, MK, n, i_from, q, check, fmax2, r1, r0, k2, fbmax, floor)
        for i in range(i_from, -1, -1):
            j = i + 1
            if j == n:
                j = 0
            fy = MK[j] * q
            fy2 = fy * fy
            if fast:
                av2 = fmax2 - fy2
                fres = r1 * q + r0
            else:
                fz, fres = resist(j, q, fy2)
                fmax = mu * fz
                av2 = fmax * fmax - fy2
            fb = sqrt(av2) if av2 > 0.0 else 0.0
            if fb > fbmax:
                fb = fbmax
            qn = q + k2 * (fb + fres)
            if qn < floor:
                qn = floor
            lim = V[i]
            if qn < lim:
                V[i] = qn
                q = qn
            else:
                if check:
                    return True
                q = lim
        return False

    if closed:
        backward(n - 1, V[0], False)
        for _ in range(_MAX_LAPS - 1):
            start = V[0]
            if backward(n - 1, V[0], True) or abs(V[0] - start) <= 1e-12 * start:
                break
    else:
        if v_end is not None:
            V[n - 1] = min(V[n - 1], v_end * v_end)
        backward(n - 2, V[n - 1], False)

    # ---- forward pass: steps i -> j = i + 1 (mod n) from i_from
    rot, tl, shift = su.rot, su.tl, su.shift
    if rot:
        ma, mb = float(su.meff_a), float(su.meff_b)
        gr2 = su.gr2.tolist()
        K2G = [(2.0 * ds) / (ma + mb * g2) for g2 in gr2]
    if tl:
        tsg, tfr, thl = su.tl_sign, su.tl_frac, float(su.tl_hl)
    if shift:
        st = float(su.shift_t)
    inv_ds = 1.0 / ds
    REM = [0.0] * n if shift else None
    GP = [0] * n if shift else None
    CL = [True] * n if shift else None
    CEIL = list(V) if shift else None       # the braking envelope, kept apart from the laps

    QCAP = float(su.q_cap)
    hk2 = 0.5 * k2

    def forward_plain(i_from, i_to, q, check, state):
        return _forward_plain(V, MK, G, S, n, i_to, off, i_from, q, check, fmax2, r1, r0, k2, hk2,
                              fscale, xscale, floor, QCAP), state

    def drive(i, q, cf):
        """(F_x - F_res, 2 ds / m_eff, gear index) at point i and speed q (general case)."""
        fy = MK[i] * q
        fy2 = fy * fy
        if fast:
            fz = mg
            av2 = fmax2 - fy2
            fres = r1 * q + r0
        else:
            fz, fres = resist(i, q, fy2)
            fmax = mu * fz
            av2 = fmax * fmax - fy2
        x = q * xscale
        jx = int(x)
        jo = jx + off
        ft = fscale * (G[jo] + (x - jx) * S[jo])
        gi = GEAR[jo]
        if shift:
            ft = ft * (1.0 - cf)
        avail = sqrt(av2) if av2 > 0.0 else 0.0
        fx = ft if ft < avail else avail
        if rot:
            kk = K2G[gi]
            meff = ma + mb * gr2[gi]
        else:
            kk = k2
            meff = m
        if tl:
            den = 1.0 + tsg * mu * thl / meff
            if den > 0.0:
                gsin = FG[i] / m if grade_on else 0.0
                ftl = mu * (tfr * fz + tsg * thl * (fres / meff - gsin)) / den
                if ftl < fx:
                    fx = ftl
        return fx - fres, kk, gi

    def forward_general(i_from, i_to, q, check, state):
        # shift state: engaged gear, coast distance left, whether the last step met the ceiling.
        # The engaged gear only goes down on the ceiling (braking / lifting): coasting through
        # a shift must not hunt between two gears.
        gprev, rem, clipped = state if shift else (0, 0.0, True)
        cf = 0.0
        for i in range(i_from, i_to):
            j = i + 1
            if j == n:
                j = 0
            if shift:
                gi = GEAR[int(q * xscale) + off]
                if gi > gprev:
                    rem = sqrt(q) * st
                    gprev = gi
                elif clipped:
                    gprev = gi
                cf = rem * inv_ds
                if cf > 1.0:
                    cf = 1.0
                rem = rem - ds
                if rem < 0.0:
                    rem = 0.0
            f1, kk, _ = drive(i, q, cf)
            qm = q + 0.5 * kk * f1
            if qm < floor:
                qm = floor
            elif qm > QCAP:
                qm = QCAP
            f2, kk, _ = drive(i, qm, cf)
            qn = q + kk * f2
            if qn < floor:
                qn = floor
            if shift:
                # the engaged gear depends on whether the braking envelope stopped the step, so
                # compare with the envelope itself (CEIL), not with the previous lap's values
                lim = CEIL[j]
                clipped = qn >= lim
                if clipped:
                    qn = lim
                if check and qn == V[j] and REM[j] == rem and GP[j] == gprev and CL[j] == clipped:
                    return True, (gprev, rem, clipped)
                V[j] = qn
                q = qn
                REM[j] = rem
                GP[j] = gprev
                CL[j] = clipped
                continue
            lim = V[j]
            if qn < lim:
                V[j] = qn
                q = qn
            else:
                if check:
                    return True, state
                q = lim
        return False, ((gprev, rem, clipped) if shift else state)

    forward = forward_plain if plain else forward_general

    def gear_at(q):
        return GEAR[int(q * xscale) + off]

    if closed:
        # start at the slowest point: the car is on its limit there, so the second lap that
        # makes the start speed consistent usually stops after a step or two
        i0 = min(range(n), key=V.__getitem__)
        q_s, st_s = V[i0], ((gear_at(V[i0]), 0.0, True) if shift else None)
        for lap in range(_MAX_LAPS):
            done, st_e = forward(i0, n, q_s, lap > 0, st_s)
            if not done:
                done, st_e = forward(0, i0, V[0], lap > 0, st_e)
            if done or (abs(V[i0] - q_s) <= 1e-12 * q_s and st_e == st_s):
                break
            q_s, st_s = V[i0], st_e
    else:
        q0 = min(V[0], 0.0 if v_start is None else v_start * v_start)
        V[0] = q0
        forward(0, n - 1, q0, False, (gear_at(q0), 0.0, True) if shift else None)
    if gears_out is not None and shift:
        gears_out.extend(GP)
    return V


# --------------------------------------------------------------------------- vector kernel

_LOCAL = threading.local()      # one work array per thread: qss_batch may run in threads


def _buffer(n: int, c: int) -> np.ndarray:
    """An (n, c) work array, reused between chunks and calls (fresh pages are slow to touch)."""
    need = n * c
    data = getattr(_LOCAL, "data", None)
    if data is None or data.size < need:
        _LOCAL.data = None
        try:  # transparent huge pages make the first touch of a large array much cheaper
            import mmap
            buf = mmap.mmap(-1, need * 8, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
            if hasattr(mmap, "MADV_HUGEPAGE"):
                buf.madvise(mmap.MADV_HUGEPAGE)
            data = np.frombuffer(buf, dtype=np.float64)
        except (ImportError, OSError, ValueError, AttributeError):
            data = None
        _LOCAL.data = np.empty(need) if data is None else data
    return _LOCAL.data[:need].reshape(n, c)


def release_buffers() -> None:
    """Drop this thread's reusable work array (kept between calls: first touch of memory is slow)."""
    _LOCAL.data = None


if hasattr(os, "register_at_fork"):  # a forked worker allocates its own (no copy-on-write)
    os.register_at_fork(after_in_child=release_buffers)


def _run_vector(su: _Setup, v_start=None, v_end=None, out: np.ndarray | None = None) -> np.ndarray:
    """Speed squared (n, C) for a chunk of C samples: loop over points, numpy over samples."""
    n, ds, closed, C = su.n, su.ds, su.closed, su.size
    absk = su.absk.tolist()
    m, mu, u0, u1, cd, cz, inv_ca, mg = su.m, su.mu, su.u0, su.u1, su.cd, su.cz, su.inv_ca, su.mg
    down, cdrag, grade_on, wind_on = su.down, su.cdrag, su.grade_on, su.wind_on
    fast, plain = su.fast, su.plain
    r0, r1, fmax2 = su.r0, su.r1, su.fmax2
    k2, fbmax, fscale, xscale = su.k2, su.fbmax, su.force_scale, getattr(su, "xscale", None)
    q_cap = np.broadcast_to(np.asarray(su.q_cap, dtype=float), (C,))

    # ---- corner limits: q_cap on the straights, computed in blocks of points in the corners
    V = _buffer(n, C) if out is None else out
    V[:] = q_cap
    rows = np.flatnonzero(su.absk > su.straight_threshold())
    lp = {k: (np.asarray(v)[None, :] if np.ndim(v) else v) for k, v in su.limit_params().items()}
    qc = q_cap[None, :]
    newton = su.newton()
    block = max(1, 65536 // C)

    def row_vec(a):
        return np.asarray(a)[None, :] if np.ndim(a) else a

    for b0 in range(0, rows.size, block):
        r = rows[b0:b0 + block]
        mk = row_vec(m) * su.absk[r][:, None]
        if grade_on:
            if isinstance(su.scale, float):
                c = su.cos_p[r][:, None]
                t = su.sin_p[r][:, None]
            else:
                tt = su.grade[r][:, None] * su.scale[None, :]
                c = 1.0 / np.sqrt(1.0 + tt * tt)
                t = tt * c
            z0, fg = row_vec(mg) * c, row_vec(mg) * t
        else:
            z0, fg = row_vec(mg), 0.0
        wind = None
        if wind_on:
            wind = row_vec(su.wc) * su.ch[r][:, None] + row_vec(su.ws) * su.sh[r][:, None]
        V[r] = _corner_limit(mk, z0, fg, wind, lp, qc, newton)

    if wind_on:
        CH, SH = su.ch.tolist(), su.sh.tolist()
        wc, ws = su.wc, su.ws
    floor = _Q_FLOOR
    sqrt, minimum, maximum, multiply, add = np.sqrt, np.minimum, np.maximum, np.multiply, np.add

    def resist(i, q, fy2):
        z0, fg = su.point_terms(i)
        fz = z0 + cz * q if down else z0
        if wind_on:
            vr = sqrt(q) + (wc * CH[i] + ws * SH[i])
            fd = cd * (vr * np.abs(vr))
        else:
            fd = cd * q
        fres = fd + (u0 + u1 * q) * fz
        if grade_on:
            fres = fres + fg
        if cdrag:
            fres = fres + inv_ca * fy2
        return fz, fg, fres

    t1 = np.empty(C)
    t2 = np.empty(C)
    t3 = np.empty(C)
    bmask = np.empty(C, dtype=bool)

    # ---- backward pass
    def backward(i_from, q, check):
        for i in range(i_from, -1, -1):
            j = i + 1
            if j == n:
                j = 0
            if fast:
                row = V[i]
                if np.greater_equal(q, row, out=bmask).all():
                    # every sample clipped: braking only adds speed going backwards
                    if check:
                        return True
                    q = row
                    continue
                fy = multiply(q, m * absk[j], out=t1)
                fy2 = multiply(fy, fy, out=t1)
                av2 = np.subtract(fmax2, fy2, out=t1)
                fres = add(multiply(r1, q, out=t2), r0, out=t2)
            else:
                fy = (m * absk[j]) * q
                fy2 = fy * fy
                fz, _, fres = resist(j, q, fy2)
                fmax = mu * fz
                av2 = fmax * fmax - fy2
            fb = minimum(sqrt(maximum(av2, 0.0, out=t1), out=t1), fbmax, out=t1)
            qn = add(q, multiply(k2, add(fb, fres, out=t1), out=t1), out=t1)
            maximum(qn, floor, out=qn)
            row = V[i]
            if check and (qn >= row).all():
                return True
            minimum(qn, row, out=row)
            q = row
        return False

    if closed:
        backward(n - 1, V[0].copy(), False)
        for _ in range(_MAX_LAPS - 1):
            start = V[0].copy()
            if backward(n - 1, V[0].copy(), True) or np.all(np.abs(V[0] - start) <= 1e-12 * start):
                break
    else:
        if v_end is not None:
            np.minimum(V[n - 1], v_end * v_end, out=V[n - 1])
        backward(n - 2, V[n - 1].copy(), False)

    # ---- forward pass
    rot, tl, shift = su.rot, su.tl, su.shift
    per_gear = su.per_gear
    if not per_gear:
        G, S, GEAR, off = su.G, su.S, su.gear_tab, su.offset
        no_off = isinstance(off, int) and off == 0
    else:
        veh = su.vehicle
        pt_args = (veh.gear_ratios, veh.engine_speed_table, veh.engine_torque_table, su.rev_all,
                   float(veh.shift_speed), su.band)
    gr2 = su.gr2
    ngear = gr2.size
    if rot:
        ma, mb = su.meff_a, su.meff_b
    if tl:
        tsg, tfr, thl = su.tl_sign, su.tl_frac, su.tl_hl
    if shift:
        st = su.shift_t
        REM = np.zeros((n, C))
        GP = np.zeros((n, C), dtype=np.int8)
        CL = np.ones((n, C), dtype=bool)
        CEIL = V.copy()                              # the braking envelope, kept apart from the laps
    inv_ds = 1.0 / ds
    jbuf = np.empty(C, dtype=np.intp)

    def engine(q, need_gear):
        """(ft, gear index) at q: table force times force_scale."""
        if not per_gear:
            x = multiply(q, xscale, out=t3)
            jx = jbuf
            np.copyto(jx, x, casting="unsafe")        # truncation = floor for x >= 0
            jo = jx if no_off else jx + off
            ft = G.take(jo)
            np.subtract(x, jx, out=t3)
            ft += multiply(t3, S.take(jo), out=t3)
            ft = multiply(fscale, ft, out=ft)
            gi = GEAR.take(jo) if need_gear else None
            return ft, gi
        torque, allowed = powertrain.gear_torques(sqrt(q) * su.ifr, *pt_args)
        torque = np.where(allowed, torque, -1.0)
        gi = np.argmax(torque, axis=1)
        best = np.maximum(torque[np.arange(C), gi], 0.0)
        gi[torque.max(axis=1) < 0] = ngear - 1
        return fscale * best, gi

    q_cap_f = su.q_cap
    hk2 = 0.5 * k2
    fbuf = np.empty(C)
    qbuf = np.empty(C)

    def drive_plain(i, q, out):
        """F_x - F_res at point i and speed q into out (plain case)."""
        fy = multiply(q, m * absk[i], out=t1)
        av2 = np.subtract(fmax2, multiply(fy, fy, out=t1), out=t1)
        fres = add(multiply(r1, q, out=t2), r0, out=t2)
        ft, _ = engine(q, False)
        fx = minimum(ft, sqrt(maximum(av2, 0.0, out=t1), out=t1), out=t1)
        return np.subtract(fx, fres, out=out)

    drop = k2 * (r1 * q_cap + r0)            # the largest speed-squared loss of one step (F_x >= 0)
    drop0 = float(drop[0])

    def forward_plain(i_from, i_to, q, check, state):
        for i in range(i_from, i_to):
            j = i + 1
            if j == n:
                j = 0
            row = V[j]
            if q[0] - drop0 >= row[0] and np.greater_equal(np.subtract(q, drop, out=t1), row, out=bmask).all():
                # braking zone of every sample: the step ends above the ceiling whatever the engine does
                if check:
                    return True, state
                q = row
                continue
            f1 = drive_plain(i, q, fbuf)
            qm = add(q, multiply(hk2, f1, out=f1), out=qbuf)
            minimum(maximum(qm, floor, out=qm), q_cap_f, out=qm)
            f2 = drive_plain(i, qm, fbuf)
            qn = add(q, multiply(k2, f2, out=f2), out=f2)
            maximum(qn, floor, out=qn)
            if check and (qn >= row).all():
                return True, state
            minimum(qn, row, out=row)
            q = row
        return False, state

    def drive(i, q, cf):
        """(F_x - F_res, 2 ds / m_eff) at point i and speed q (general case)."""
        fy = (m * absk[i]) * q
        fy2 = fy * fy
        if fast:
            fz, fg = mg, 0.0
            av2 = fmax2 - fy2
            fres = r1 * q + r0
        else:
            fz, fg, fres = resist(i, q, fy2)
            fmax = mu * fz
            av2 = fmax * fmax - fy2
        ft, gi = engine(q, True)
        if shift:
            ft = ft * (1.0 - cf)
        fx = minimum(ft, sqrt(maximum(av2, 0.0)))
        if rot:
            meff = ma + mb * gr2.take(gi)
            kk = (2.0 * ds) / meff
        else:
            kk = k2
            meff = m
        if tl:
            den = 1.0 + tsg * mu * thl / meff
            gsin = fg / m if grade_on else 0.0
            with np.errstate(divide="ignore", invalid="ignore"):
                ftl = np.where(den > 0.0, mu * (tfr * fz + tsg * thl * (fres / meff - gsin)) / den, np.inf)
            fx = minimum(fx, ftl)
        return fx - fres, kk

    def forward_general(i_from, i_to, q, check, state):
        if shift:
            gprev, rem, clipped = state
        cf = 0.0
        for i in range(i_from, i_to):
            j = i + 1
            if j == n:
                j = 0
            if shift:
                gi = engine(q, True)[1]
                up = gi > gprev
                rem = np.where(up, sqrt(q) * st, rem)
                gprev = np.where(up | clipped, gi, gprev)
                cf = minimum(rem * inv_ds, 1.0)
                rem = maximum(rem - ds, 0.0)
            f1, kk = drive(i, q, cf)
            qm = minimum(maximum(q + 0.5 * kk * f1, floor), q_cap_f)
            f2, kk = drive(i, qm, cf)
            qn = maximum(q + kk * f2, floor)
            row = V[j]
            if shift:
                ceil = CEIL[j]                       # see _run_scalar: compare with the envelope
                clipped = qn >= ceil
                qn = minimum(qn, ceil)
                if check and np.array_equal(qn, row) and np.array_equal(REM[j], rem) \
                        and np.array_equal(GP[j], gprev) and np.array_equal(CL[j], clipped):
                    return True, (gprev, rem, clipped)
                row[:] = qn
                REM[j] = rem
                GP[j] = gprev
                CL[j] = clipped
            else:
                if check and (qn >= row).all():
                    return True, state
                minimum(qn, row, out=row)
            q = row
        return False, ((gprev, rem, clipped) if shift else state)

    forward = forward_plain if plain else forward_general

    def start_state(q0):
        return (engine(q0, True)[1].copy(), np.zeros(C), np.ones(C, dtype=bool)) if shift else None

    def same_state(x, y):
        return x is None or all(np.array_equal(u, w) for u, w in zip(x, y))

    if closed:
        i0 = int(np.argmin(V[:, 0]))          # the slowest point of the first sample (see _run_scalar)
        q_s = V[i0].copy()
        st_s = start_state(q_s)
        for lap in range(_MAX_LAPS):
            done, st_e = forward(i0, n, q_s, lap > 0, st_s)
            if not done:
                done, st_e = forward(0, i0, V[0], lap > 0, st_e)
            if done or (np.all(np.abs(V[i0] - q_s) <= 1e-12 * q_s) and same_state(st_s, st_e)):
                break
            q_s, st_s = V[i0].copy(), st_e
    else:
        np.minimum(V[0], 0.0 if v_start is None else v_start * v_start, out=V[0])
        q0 = V[0].copy()
        forward(0, n - 1, q0, False, start_state(q0))
    return V


# --------------------------------------------------------------------------- lap time, table


def _lap_times(V: np.ndarray, ds: float, closed: bool) -> np.ndarray:
    """sum(ds / v_mid) down axis 0 of q = v^2 (1-D: one lap; 2-D: one lap per column)."""
    two_ds = 2.0 * ds
    n = V.shape[0]
    if V.ndim == 1:
        v = np.sqrt(V)
        total = float((two_ds / (v[:-1] + v[1:])).sum())
        if closed:
            total += two_ds / (v[-1] + v[0])
        return total
    # a few rows at a time, into reused buffers (large temporaries are slow to allocate)
    rows = max(2, 32768 // V.shape[1])
    total = np.zeros(V.shape[1])
    buf_v = np.empty((rows + 1, V.shape[1]))
    buf_s = np.empty((rows, V.shape[1]))
    for a in range(0, n - 1, rows):
        b = min(n, a + rows + 1)
        k = b - a
        v = np.sqrt(V[a:b], out=buf_v[:k])
        seg = np.add(v[:-1], v[1:], out=buf_s[:k - 1])
        np.divide(two_ds, seg, out=seg)
        total += seg.sum(axis=0)
    if closed:
        total += two_ds / (np.sqrt(V[-1]) + np.sqrt(V[0]))
    return total


def _forces(su: _Setup, idx: np.ndarray, q: np.ndarray) -> dict:
    """Longitudinal forces of one sample at points idx and speeds q (vectorised over points)."""
    x = q * su.xscale
    jx = x.astype(np.intp)
    jo = jx + int(su.offset)
    ft = su.force_scale * (su.G[jo] + (x - jx) * su.S[jo])
    gi = su.gear_tab[jo]
    m = float(su.m)
    fy = (m * su.absk[idx]) * q
    if su.grade_on:
        z0, fg = su.mg * su.cos_p[idx], su.mg * su.sin_p[idx]
    else:
        z0, fg = su.mg, 0.0
    fz = z0 + su.cz * q
    if su.wind_on:
        vr = np.sqrt(q) + (su.wc * su.ch[idx] + su.ws * su.sh[idx])
        fd = su.cd * (vr * np.abs(vr))
    else:
        fd = su.cd * q
    fres = fd + (su.u0 + su.u1 * q) * fz + fg + su.inv_ca * fy * fy
    fmax = su.mu * fz
    drive = np.minimum(ft, np.sqrt(np.maximum(fmax * fmax - fy * fy, 0.0)))
    meff = su.meff_a + su.meff_b * su.gr2[gi] if su.rot else np.full_like(q, m)
    if su.tl:
        den = 1.0 + su.tl_sign * su.mu * su.tl_hl / meff
        with np.errstate(divide="ignore", invalid="ignore"):
            ftl = np.where(den > 0, su.mu * (su.tl_frac * fz + su.tl_sign * su.tl_hl * (fres / meff - fg / m)) / den,
                           np.inf)
        drive = np.minimum(drive, ftl)
    return {"drive": drive, "fres": fres, "meff": meff, "gear": gi}


def _table(su: _Setup, q: np.ndarray, engaged: list | None = None) -> pd.DataFrame:
    """Per-point report: t, s, v, a_x, a_y, gear, engine_speed, throttle, brake_force.

    a_x, throttle and brake_force describe the step from each point to the next: a step that
    matches the full-throttle (midpoint) step is throttle 1; a step that needs more deceleration
    than the resistances give is braking (force as in the backward pass); anything else is part
    throttle, the fraction of the available drive force used.
    """
    n, ds = su.n, su.ds
    v = np.sqrt(q)
    t = np.concatenate([[0.0], np.cumsum(2.0 * ds / (v[:-1] + v[1:]))])
    pts = np.arange(n)
    nxt = np.roll(pts, -1)
    q_next = q[nxt]
    if not su.closed:
        q_next[-1] = q[-1]
    ax = (q_next - q) / (2.0 * ds)
    m = float(su.m)
    q_cap = float(su.q_cap)
    # the full-throttle midpoint step, replayed
    f1 = _forces(su, pts, q)
    qm = np.clip(q + 0.5 * (2.0 * ds / f1["meff"]) * (f1["drive"] - f1["fres"]), _Q_FLOOR, q_cap)
    f2 = _forces(su, pts, qm)
    q_wot = np.maximum(q + (2.0 * ds / f2["meff"]) * (f2["drive"] - f2["fres"]), _Q_FLOOR)
    wot = q_next >= q_wot * (1.0 - 1e-9)
    # braking, as in the backward pass (from the next point)
    fb = _forces(su, nxt, q_next)
    brake = -(m * ax + fb["fres"])
    braking = ~wot & (brake > 1e-9 * float(su.mg))
    mid = _forces(su, pts, 0.5 * (q + q_next))
    with np.errstate(divide="ignore", invalid="ignore"):
        part = np.clip((mid["meff"] * ax + mid["fres"]) / mid["drive"], 0.0, 1.0)
    throttle = np.where(wot, 1.0, np.where(braking, 0.0, np.nan_to_num(part, nan=0.0)))
    brake_force = np.where(braking, brake, 0.0)
    if not su.closed:
        throttle[-1], brake_force[-1] = throttle[-2], brake_force[-2]
    # the gear engaged: the powertrain's rule evaluated exactly at v (the table's node gear
    # may sit one cell off a shift point)
    ifr = float(su.i_f) / float(su.radius)
    veh = su.vehicle
    torque, allowed = powertrain.gear_torques(v * ifr, su.gears, veh.engine_speed_table, veh.engine_torque_table,
                                              float(su.rev), float(veh.shift_speed), su.band)
    torque = np.where(allowed, torque, -1.0)
    gi = np.argmax(torque, axis=1)
    gi[torque.max(axis=1) < 0] = su.gears.size - 1
    if engaged is not None:          # shift_time: the gear the kernel had engaged (no hunting)
        eng = np.asarray(engaged, dtype=np.intp)
        if not su.closed:
            eng[0] = gi[0]
        gi = np.maximum(eng, gi)
    ratio = su.gears[gi] * float(su.i_f) / float(su.radius)
    engine_speed = np.maximum(v * ratio, float(su.vehicle.engine_speed_table[0]))
    return pd.DataFrame({
        "t": t, "s": su.tr["s"], "v": v, "a_x": ax, "a_y": q * su.tr["kappa"], "gear": gi + 1,
        "engine_speed": engine_speed, "throttle": throttle, "brake_force": brake_force,
    })


# --------------------------------------------------------------------------- batch driver


def _single(tr, vehicle, values, on, i, v_start, v_end, gears: list | None = None):
    """One sample with the plain-float kernel: (setup, q at every point, lap time)."""
    su = _Setup(tr, vehicle, values, on, np.array([i]))
    V = np.asarray(_run_scalar(su, v_start, v_end, gears))
    return su, V, float(_lap_times(V, tr["ds"], tr["closed"]))


def _part(tr, vehicle, values, on, idx, return_speed, v_start, v_end):
    """Lap times (and speeds) of samples idx; runs in this process or in a worker."""
    times = np.empty(idx.size)
    speed = np.empty((idx.size, tr["s"].size)) if return_speed else None
    if idx.size <= _SCALAR_MAX_N:
        for k, i in enumerate(idx):
            _, V, times[k] = _single(tr, vehicle, values, on, i, v_start, v_end)
            if return_speed:
                speed[k] = np.sqrt(V)
        return times, speed
    nchunks = -(-idx.size // _CHUNK)
    for part in np.array_split(np.arange(idx.size), nchunks):
        su = _Setup(tr, vehicle, values, on, idx[part])
        V = _run_vector(su, v_start, v_end)
        times[part] = _lap_times(V, tr["ds"], tr["closed"])
        if return_speed:
            speed[part] = np.sqrt(V).T
    return times, speed


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _prepare(track, vehicle, params, v_start, v_end):
    """Validated track arrays and per-sample values (shared by qss_batch and solve_qss)."""
    tr = _track_arrays(track)
    n_samples, values, on = _resolve(vehicle, params)
    for name, value in (("v_start", v_start), ("v_end", v_end)):
        if value is not None:
            if tr["closed"]:
                raise TrackError(f"qss: {name} applies to open tracks only (track {tr['name']!r} is closed)")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0:
                raise LapsimError(f"qss: {name} must be a finite speed >= 0 m/s (got {value!r})")
    # Evaluate track-derived arrays here, so that workers get plain arrays.
    if "grade" in on:
        _grade_of(tr)
    if "wind" in on:
        _heading_of(tr)
    tr = {k: v for k, v in tr.items() if k != "track"}
    tr["track"] = None
    return tr, n_samples, values, on


def _run(track, vehicle, params, return_speed, workers, v_start, v_end):
    tr, n_samples, values, on = _prepare(track, vehicle, params, v_start, v_end)
    idx = np.arange(n_samples)
    if workers is None:
        # forking a process that runs other threads can deadlock: then stay in this process
        alone = threading.active_count() == 1
        workers = min(2, _cpu_count()) if n_samples >= _PARALLEL_MIN_N and alone else 1
    workers = max(1, min(int(workers), max(1, n_samples // max(1, _SCALAR_MAX_N))))
    if workers == 1:
        return _part(tr, vehicle, values, on, idx, return_speed, v_start, v_end), tr, values, on
    pieces = np.array_split(idx, workers)
    results = [None] * workers
    try:
        import concurrent.futures as cf
        import multiprocessing as mp
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
        with cf.ProcessPoolExecutor(max_workers=workers - 1, mp_context=ctx) as pool:
            futures = [pool.submit(_part, tr, vehicle, values, on, p, return_speed, v_start, v_end)
                       for p in pieces[1:]]
            results[0] = _part(tr, vehicle, values, on, pieces[0], return_speed, v_start, v_end)
            for k, fut in enumerate(futures, start=1):
                results[k] = fut.result()
    except (OSError, RuntimeError, AssertionError, ImportError) as exc:  # no processes here: do it all ourselves
        if isinstance(exc, LapsimError):
            raise
        for k, p in enumerate(pieces):
            if results[k] is None:
                results[k] = _part(tr, vehicle, values, on, p, return_speed, v_start, v_end)
    times = np.concatenate([r[0] for r in results])
    speed = np.concatenate([r[1] for r in results]) if return_speed else None
    return (times, speed), tr, values, on


def qss_batch(track, vehicle, params: Mapping | None = None, *, return_speed: bool = False,
              workers: int | None = None, v_start: float | None = None,
              v_end: float | None = None) -> BatchResult:
    """Lap times of N parameter sets on ``track`` (one vectorised QSS solve).

    ``params`` maps any float field of ``Vehicle`` or ``"<effect>.<param>"`` to a scalar or an
    (N,) array (all arrays the same length); missing keys take the vehicle's value.  With
    ``return_speed`` the speed traces (N, n_points) are returned too, otherwise no (N, n_points)
    array outlives a chunk.  ``workers``: processes to use (default: 2 for large batches when
    the machine has 2 cores).  ``v_start``/``v_end`` [m/s]: boundary speeds of an open track
    (default: standing start, free end).
    """
    (times, speed), *_ = _run(track, vehicle, params, return_speed, workers, v_start, v_end)
    return BatchResult(lap_time=times, speed=speed)


def solve_qss(track, vehicle, *, v_start: float | None = None, v_end: float | None = None) -> LapResult:
    """One QSS lap: ``qss_batch`` with N = 1 (same set-up and kernel) plus the per-point table."""
    tr, _, values, on = _prepare(track, vehicle, None, v_start, v_end)
    gears: list = []
    su, V, lap_time = _single(tr, vehicle, values, on, 0, v_start, v_end, gears)
    return LapResult(lap_time=lap_time, table=_table(su, V, gears or None), method="qss")
