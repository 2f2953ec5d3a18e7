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
2. Forward (acceleration) pass under the corner limits: ``dq/ds = 2 (F_x - F_res) / m_eff``
   with ``F_x = min(F_e, sqrt(F_max^2 - F_y^2)[, driven-axle limit])``, integrated with the
   midpoint rule (RK2: ``q_m = q_i + ds a(s_i, q_i)``, ``q_{i+1} = q_i + 2 ds a(s_i + ds/2,
   q_m)``, the track terms of the half step the mean of its two points) and clipped at the
   limits.  Where ``q_m`` lies over the middle's corner limit the second stage is taken at that
   limit and the overshoot added back (the car reached its limit within the step; see
   ``_kernel._clipped_step``).
3. Backward (braking) pass: ``q_i = min(q_i, q_{i+1} + 2 ds d)`` with ``m d = min(sqrt(F_max^2 -
   F_y^2), max_brake_force) + F_res`` evaluated at the middle of the step (explicit midpoint
   rule, its stage iterated once more: second order in ``ds``).  It starts where the forward
   pass was clipped and ends where it meets the forward pass; the forward pass then runs again
   over the stretches it lowered until it meets the stored lap (with shift_time, whose engaged
   gear depends on where the car is held, until the shift state is the stored one too).  This
   is ``min(forward, backward)``, the lap of the older order (braking envelope first, then the
   forward pass clipped at it), without integrating the braking curve over every straight.
4. Closed laps start the forward pass at the slowest corner limit and repeat the lap until the
   state at the start equals the state at the end (the repeat stops where it meets the first
   lap, usually at once), so the speed at ``s = 0`` equals the speed at ``s = L``; the braking
   pass starts there too and goes round until it meets the lap.
   Open tracks start from ``v_start`` (default: standing start) and end free (or at ``v_end``).
5. Lap time ``sum(ds / v_mid)``, ``v_mid`` the mean of consecutive speeds; ``t`` is cumulative.

The full-load force envelope comes from ``lapsim.model``'s powertrain rule (the rule the FMU driver uses),
tabulated (memoised per powertrain, LRU) on a uniform grid of ``xi = (v i_f/R)^2`` (8192 nodes, linear interpolation, best gear per node), so
the loop needs no square root and no search, and per-sample final drive / wheel radius / eta /
torque scale only rescale it.  Rules: ``w_e = v i_g i_f / R``; a gear over the rev limit gives
nothing; below the first table speed the torque is the first value (the clutch slips); past the
table end it is held (as ``Vehicle.engine_torque``); the FMU Engine's limiter ramps the torque
to zero over its band below the rev limit.  A batch with more than 16 distinct rev limits
uses per-gear tables and applies the caps and the ramp per sample.  Gear choice: the gear
with the largest wheel force among those allowed, where every gear but the top one is allowed
up to the upshift speed ``min(shift_speed, rev_limit - band)`` (the driver lapping the FMU
shifts there) and top gear up to the rev limit; ``shift_speed`` overridden per sample is
validated but the table uses the vehicle's.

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
friction_ellipse ``mu_braking``, ``mu_traction``, ``exponent``: the friction circle becomes the
                 ellipse ``(F_x / (mu_x F_z))^n + (F_y / (mu F_z))^n = 1`` (``lapsim.model``'s
                 grip rule), ``mu = friction_coefficient`` the lateral grip, ``mu_x`` the
                 braking mu in the braking pass and the traction mu in the acceleration pass,
                 at the apex (the resistances need drive) and in the traction limit.  Not
                 given: the lateral mu, exponent 2 (the circle).

Kernel: ``lapsim.solvers.qss._kernel``, compiled with numba (cached on disk): the corner limits, the
braking and the acceleration passes and the lap-time sum, one sample at a time with every
effect inside; ``qss_batch`` runs the same function over the samples with ``prange`` (numba's
threads; one thread with ``workers=1``).  The set-up (validation and per-sample values in
``_params``, the force table here) is plain Python, once per call.  ``solve_qss`` builds its
per-point table only when ``LapResult.table`` is first read; ``qss_batch`` never builds one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np
import pandas as pd

from . import _kernel
from ._params import resolve_params  # per-sample values, validated
from lapsim.model import DOWNSHIFT_MARGIN, gear_torques, limiter_band, upshift_speed  # the powertrain rule
from lapsim.model import longitudinal_grip  # the grip rule (the kernel has its numba copy)
from lapsim.errors import LapsimError, TrackError

__all__ = ["LapResult", "BatchResult", "solve_qss", "qss_batch"]


# --------------------------------------------------------------------------- results


class LapResult:
    """One simulated lap (also produced by ``lapsim.solvers.fmu._driver`` for the FMU lap).

    ``table``: t, s, v, a_x, a_y, gear, engine_speed, throttle, brake_force (SI), one row per
    point (QSS) or control step (FMU).  Give it, or a ``builder`` that makes it when first
    asked for (the QSS lap: most callers only want the lap time).
    """

    def __init__(self, lap_time: float, table: pd.DataFrame | None = None, method: str = "qss", *,
                 builder=None):
        if (table is None) == (builder is None):
            raise LapsimError("LapResult needs exactly one of table and builder")
        self.lap_time = lap_time
        self.method = method            # "qss" | "fmu"
        self._table = table
        self._builder = builder

    @property
    def table(self) -> pd.DataFrame:
        if self._table is None:
            self._table = self._builder()
            self._builder = None
        return self._table

    def __repr__(self) -> str:
        return f"LapResult(lap_time={self.lap_time!r}, method={self.method!r})"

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


# --------------------------------------------------------------------------- constants

_TABLE_NODES = 8192        # force-table nodes per rev-limit group
_TABLE_GROUPS_MAX = 16     # more distinct rev limits than this: per-gear evaluation instead
_Q_FLOOR = _kernel.Q_FLOOR  # the kernel's speed floor (the table replays its steps)
_PARALLEL_MIN_N = 64       # from this many samples, run the batch on all of numba's threads


# --------------------------------------------------------------------------- track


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
    mid = getattr(track, "curvature_mid", None)
    if mid is None:
        absk_mid = _halves(np.abs(kappa), closed)
    else:
        absk_mid = np.abs(np.asarray(mid, dtype=float))
        if absk_mid.shape != s.shape or not np.all(np.isfinite(absk_mid)):
            raise TrackError(f"track {name!r}: curvature_mid must be {s.size} finite values")
    return {"s": s, "kappa": kappa, "absk_mid": absk_mid, "ds": ds, "closed": closed, "name": name,
            "track": track}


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


@functools.lru_cache(maxsize=32)
def _force_table(gears: tuple, w_tab: tuple, t_tab: tuple, rev: float, shift: float, band: float) -> tuple:
    """Full-load wheel-force envelope G(xi) [N m, per unit of i_f/R], xi = (v i_f/R)^2, best gear.

    ``F_engine(v) = (i_f / R) * G((v i_f / R)^2)`` before eta and torque_scale, from the
    powertrain's rule (limiter ramp, gears below top up to the upshift speed).  Nodes are
    ``xi_j = j * dxi`` with node m-3 exactly at the top-gear rev limit (the speed cap); the last
    two nodes lie past it (zero force).  Shift points fall inside a cell and are smoothed over
    it (well under 0.1 m/s).  Returns read-only (G, slope, gear index, dxi); a pure function of
    the powertrain, memoised (LRU) because building it costs more than a lap.
    """
    gears = np.asarray(gears, dtype=float)
    xi_top = (rev / gears[-1]) ** 2
    m = _TABLE_NODES
    dxi = xi_top / (m - 3)                        # node m-3 is the rev limit in top gear, q_cap
    u = np.sqrt(np.arange(m) * dxi)               # gearbox output speed, rad/s
    torque, allowed = gear_torques(u, gears, w_tab, t_tab, rev, shift, band)
    force = np.where(allowed, torque, 0.0).T      # (gears, nodes)
    best = np.argmax(force, axis=0)
    g = force[best, np.arange(m)]
    best[g <= 0] = len(gears) - 1                 # over the rev limit everywhere: top gear
    slope = np.empty(m)
    slope[:-1] = np.diff(g)
    slope[-1] = 0.0
    best = best.astype(np.intp)
    for a in (g, slope, best):
        a.setflags(write=False)
    return g, slope, best, dxi


@functools.lru_cache(maxsize=8)
def _force_table_per_gear(gears: tuple, w_tab: tuple, t_tab: tuple, rev_max: float) -> tuple:
    """Per-gear full-load torque tables H[g](xi) without the cut (for batches with many rev
    limits; the kernel applies the powertrain's caps and limiter per sample): (H, slope, dxi)."""
    gears_a = np.asarray(gears, dtype=float)
    m = _TABLE_NODES
    dxi = (rev_max / gears_a[-1]) ** 2 * 1.0001 / (m - 3)
    u = np.sqrt(np.arange(m) * dxi)
    torque, _ = gear_torques(u, gears_a, w_tab, t_tab, math.inf, math.inf, 1.0)
    h = np.ascontiguousarray(torque.T)
    hs = np.zeros_like(h)
    hs[:, :-1] = np.diff(h, axis=1)
    for a in (h, hs):
        a.setflags(write=False)
    return h, hs, dxi


# --------------------------------------------------------------------------- set-up


def _picker(values: dict, idx: np.ndarray | None):
    """``val(key)``: the values of ``key`` for the samples ``idx`` (all when None), as a float
    when they are all equal (the kernels then take the uniform-batch path)."""

    def val(key):
        a = values[key] if idx is None else values[key][idx]
        if a.size and np.all(a == a[0]):
            return float(a[0])
        return a

    return val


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
        self.absk_h = tr["absk_mid"]          # |curvature| in the middle of each step
        val = _picker(values, idx)
        self.size = int(values["mass"].size if idx is None else idx.size)
        self._set_forces(val, on)
        ifr = self._set_engine(val, values, idx, vehicle, on)
        self._set_track_effects(val, tr, on)
        self._set_drive_effects(val, vehicle, on, ifr)

    def _set_forces(self, val, on: set) -> None:
        """Mass, grip, rolling resistance, drag, downforce, cornering drag, brakes and the friction
        ellipse's mu: the coefficients of the forces at the tyres."""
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
        # Friction ellipse: the braking and traction mu (the lateral mu without it).
        self.ellipse = "friction_ellipse" in on
        if self.ellipse:
            self.mu_b = val("friction_ellipse.mu_braking")
            self.mu_t = val("friction_ellipse.mu_traction")
            self.ell_n = val("friction_ellipse.exponent")
        else:
            self.mu_b = self.mu_t = self.mu
            self.ell_n = 2.0

    def _set_engine(self, val, values: dict, idx, vehicle, on: set):
        """The engine force: its per-sample scale, the full-load force table(s) and the top-speed
        bound ``q_cap``.  Returns ``i_f / R``."""
        eta = val("driveline_efficiency")
        radius = val("wheel_radius")
        i_f = val("final_drive_ratio")
        self.radius = radius
        self.i_f = i_f
        ifr = i_f / radius
        ts = val("power_loss.torque_scale") if "power_loss" in on else 1.0
        self.force_scale = eta * ts * ifr            # F_engine = force_scale * G(xi)

        # Engine-force table(s): one per distinct rev limit.
        rev_all = values["rev_limit"] if idx is None else values["rev_limit"][idx]
        revs, group = np.unique(rev_all, return_inverse=True)
        self.per_gear = revs.size > _TABLE_GROUPS_MAX
        gears = np.asarray(vehicle.gear_ratios, dtype=float)
        self.gears = gears
        self.gr2 = gears * gears
        self.band = limiter_band()
        key = (tuple(vehicle.gear_ratios), tuple(vehicle.engine_speed_table), tuple(vehicle.engine_torque_table))
        if not self.per_gear:
            tabs = [_force_table(*key, float(r), float(vehicle.shift_speed), self.band) for r in revs]
            mnodes = _TABLE_NODES
            self.G = tabs[0][0] if revs.size == 1 else np.concatenate([t[0] for t in tabs])
            self.S = tabs[0][1] if revs.size == 1 else np.concatenate([t[1] for t in tabs])
            self.gear_tab = tabs[0][2] if revs.size == 1 else np.concatenate([t[2] for t in tabs])
            dxi = np.array([t[3] for t in tabs])[group]
            off = (group * mnodes).astype(np.intp)
            self.offset = int(off[0]) if revs.size == 1 else off
            xs = ifr * ifr / dxi
            self.xscale = float(xs[0]) if np.all(xs == xs[0]) else xs
        else:
            self.H, self.HS, hdxi = _force_table_per_gear(*key, float(revs.max()))
            self.xscale = ifr * ifr / hdxi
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
        return ifr

    def _set_track_effects(self, val, tr, on: set) -> None:
        """The effects that come with the track: grade and wind (heading)."""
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
                # in the middle of each step: the midpoint stages' (once, not per sample)
                self.ch_h, self.sh_h = _halves(self.ch, self.closed), _halves(self.sh, self.closed)

    def _set_drive_effects(self, val, vehicle, on: set, ifr) -> None:
        """The effects on the driven car: rotating inertia, traction limit and shift time."""
        m, radius = self.m, self.radius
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



# --------------------------------------------------------------------------- lap time, table


def _halves(x: np.ndarray, closed: bool) -> np.ndarray:
    """Mean of each point and the next: the track terms of the kernel's midpoint stages."""
    nxt = np.roll(x, -1)
    if not closed:
        nxt[-1] = x[-1]
    return 0.5 * (x + nxt)


def _forces(su: _Setup, idx: np.ndarray, q: np.ndarray, half: bool = False) -> dict:
    """Longitudinal forces of one sample at points idx and speeds q (vectorised over points);
    ``half``: with the track terms of the middle of the steps idx -> idx + 1."""
    x = q * su.xscale
    jx = x.astype(np.intp)
    jo = jx + int(su.offset)
    ft = su.force_scale * (su.G[jo] + (x - jx) * su.S[jo])
    gi = su.gear_tab[jo]
    m = float(su.m)
    terms = (lambda a: _halves(a, su.closed)[idx]) if half else (lambda a: a[idx])
    fy = (m * (su.absk_h[idx] if half else su.absk[idx])) * q
    if su.grade_on:
        z0, fg = su.mg * terms(su.cos_p), su.mg * terms(su.sin_p)
    else:
        z0, fg = su.mg, 0.0
    fz = z0 + su.cz * q
    if su.wind_on:
        ch, sh = (su.ch_h[idx], su.sh_h[idx]) if half else (su.ch[idx], su.sh[idx])
        vr = np.sqrt(q) + (su.wc * ch + su.ws * sh)
        fd = su.cd * (vr * np.abs(vr))
    else:
        fd = su.cd * q
    fres = fd + (su.u0 + su.u1 * q) * fz + fg + su.inv_ca * fy * fy
    drive = np.minimum(ft, longitudinal_grip(fz, fy, su.mu, su.mu_t, su.ell_n))
    meff = su.meff_a + su.meff_b * su.gr2[gi] if su.rot else np.full_like(q, m)
    if su.tl:
        den = 1.0 + su.tl_sign * su.mu_t * su.tl_hl / meff
        with np.errstate(divide="ignore", invalid="ignore"):
            ftl = np.where(den > 0, su.mu_t * (su.tl_frac * fz + su.tl_sign * su.tl_hl * (fres / meff - fg / m)) / den,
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
    f2 = _forces(su, pts, qm, half=True)
    q_wot = np.maximum(q + (2.0 * ds / f2["meff"]) * (f2["drive"] - f2["fres"]), _Q_FLOOR)
    wot = q_next >= q_wot * (1.0 - 1e-9)
    # braking, as in the backward pass (from the next point)
    fb = _forces(su, nxt, q_next)
    brake = -(m * ax + fb["fres"])
    braking = ~wot & (brake > 1e-9 * float(su.mg))
    mid = _forces(su, pts, 0.5 * (q + q_next), half=True)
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
    torque, allowed = gear_torques(v * ifr, su.gears, veh.engine_speed_table, veh.engine_torque_table,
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


# --------------------------------------------------------------------------- kernel calls


def _kernel_inputs(su: _Setup) -> tuple:
    """The set-up as the compiled kernel takes it: per-sample rows, flags and the track arrays."""
    k = _kernel
    N = su.size
    P = np.zeros((N, k.N_PARAMS))

    def put(col, value):
        P[:, col] = np.broadcast_to(np.asarray(value, dtype=float), (N,))

    put(k.M, su.m)
    put(k.MU, su.mu)
    put(k.U0, su.u0)
    put(k.U1, su.u1)
    put(k.CD, su.cd)
    put(k.CZ, su.cz)
    put(k.INV_CA, su.inv_ca)
    put(k.FBMAX, su.fbmax)
    put(k.FSCALE, su.force_scale)
    put(k.QCAP, su.q_cap)
    put(k.MG, su.mg)
    put(k.MU_B, su.mu_b)
    put(k.MU_T, su.mu_t)
    put(k.ELL_N, su.ell_n)
    n = su.n
    empty = np.zeros(1)
    flags = np.zeros(k.N_FLAGS, dtype=np.bool_)
    flags[k.F_GRADE], flags[k.F_WIND], flags[k.F_DOWN] = su.grade_on, su.wind_on, su.down
    flags[k.F_CDRAG], flags[k.F_ROT], flags[k.F_TL], flags[k.F_SHIFT] = su.cdrag, su.rot, su.tl, su.shift
    flags[k.F_PER_GEAR] = su.per_gear
    flags[k.F_ELLIPSE] = su.ellipse
    flags[k.F_NEWTON] = su.down or su.cdrag or su.wind_on or su.ellipse
    if su.per_gear:
        put(k.XSCALE, su.xscale)
        put(k.IFR2, su.ifr * su.ifr)
        put(k.REV2_TOP, su.rev_all ** 2)
        put(k.CAP2_LOW, upshift_speed(float(su.vehicle.shift_speed), su.rev_all, su.band) ** 2)
        G, S, GEAR = empty, empty, np.zeros(1, dtype=np.intp)
        H, HS = su.H, su.HS
    else:
        put(k.XSCALE, su.xscale)
        put(k.OFFSET, su.offset)
        G, S, GEAR = su.G, su.S, su.gear_tab
        H, HS = np.zeros((1, 1)), np.zeros((1, 1))
    if su.rot:
        put(k.MA, su.meff_a)
        put(k.MB, su.meff_b)
    if su.tl:
        put(k.TL_SIGN, su.tl_sign)
        put(k.TL_FRAC, su.tl_frac)
        put(k.TL_HL, su.tl_hl)
    if su.shift:
        put(k.SHIFT_T, su.shift_t)
        # the powertrain rule's downshift hysteresis, as an engine speed squared
        put(k.IFR2, su.ifr * su.ifr)
        rev = su.rev_all if su.per_gear else su.rev
        put(k.DOWN2, ((1.0 - DOWNSHIFT_MARGIN) * upshift_speed(float(su.vehicle.shift_speed), rev, su.band)) ** 2)
    grade = empty
    if su.grade_on:
        put(k.GSCALE, su.scale)
        grade = np.ascontiguousarray(su.grade, dtype=float)
    CH = SH = CHh = SHh = empty
    if su.wind_on:
        put(k.WC, su.wc)
        put(k.WS, su.ws)
        CH, SH, CHh, SHh = su.ch, su.sh, su.ch_h, su.sh_h
    assert su.absk.size == n
    # no effect on: the kernels' own compiled copy, without the effects' branches (_forces.effect_on)
    if not flags.any():
        flags = None
    return P, flags, (su.absk, su.absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, float(su.band), su.gr2,
                      float(su.ds), bool(su.closed))


def _boundaries(v_start, v_end) -> tuple[float, float]:
    """(v_start^2, v_end^2) as the kernel takes them: standing start 0, free end -1."""
    return (0.0 if v_start is None else float(v_start) ** 2), (-1.0 if v_end is None else float(v_end) ** 2)


def _prepare(track, vehicle, params, v_start, v_end):
    """Validated track arrays and per-sample values (shared by qss_batch and solve_qss)."""
    tr = _track_arrays(track)
    n_samples, values, on = resolve_params(vehicle, params)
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
    su = _Setup(tr, vehicle, values, on)
    P, flags, arrays = _kernel_inputs(su)
    v_start2, v_end2 = _boundaries(v_start, v_end)
    times = np.empty(n_samples)
    speed = np.empty((n_samples, su.n) if return_speed else (0, 0))
    if workers is not None and not (isinstance(workers, int) and workers >= 1):
        raise LapsimError(f"qss: workers must be an integer >= 1 (got {workers!r})")
    threads = numba.get_num_threads() if workers is None else min(workers, numba.config.NUMBA_NUM_THREADS)
    if threads == 1 or n_samples < _PARALLEL_MIN_N:
        _kernel.batch_serial(P, flags, *arrays, v_start2, v_end2, times, speed, return_speed)
    else:
        previous = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            _kernel.batch(P, flags, *arrays, v_start2, v_end2, times, speed, return_speed, threads)
        finally:
            numba.set_num_threads(previous)
    return times, (speed if return_speed else None)


def qss_batch(track, vehicle, params: Mapping | None = None, *, return_speed: bool = False,
              workers: int | None = None, v_start: float | None = None,
              v_end: float | None = None) -> BatchResult:
    """Lap times of N parameter sets on ``track`` (the compiled kernel over the samples).

    ``params`` maps any float field of ``Vehicle`` or ``"<effect>.<param>"`` to a scalar or an
    (N,) array (all arrays the same length); missing keys take the vehicle's value.  With
    ``return_speed`` the speed traces (N, n_points) are returned too.  ``workers``: threads to
    use (default: numba's, one per core; 1 inside worker processes).  ``v_start``/``v_end``
    [m/s]: boundary speeds of an open track (default: standing start, free end).  No per-point
    table is built.
    """
    times, speed = _run(track, vehicle, params, return_speed, workers, v_start, v_end)
    return BatchResult(lap_time=times, speed=speed)


def solve_qss(track, vehicle, *, v_start: float | None = None, v_end: float | None = None) -> LapResult:
    """One QSS lap: the same set-up and kernel as ``qss_batch``; the per-point table is built
    when first asked for (``LapResult.table``)."""
    tr, _, values, on = _prepare(track, vehicle, None, v_start, v_end)
    su = _Setup(tr, vehicle, values, on)
    P, flags, arrays = _kernel_inputs(su)
    V = np.empty(su.n)
    GP = np.zeros(su.n if su.shift else 0, dtype=np.int64)
    lap_time = _kernel.lap(P[0], flags, *arrays, *_boundaries(v_start, v_end), V, GP, *_kernel.workspace(su.n))
    engaged = GP if su.shift else None
    return LapResult(lap_time=float(lap_time), builder=lambda: _table(su, V, engaged), method="qss")
