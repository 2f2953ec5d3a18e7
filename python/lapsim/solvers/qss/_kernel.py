"""The compiled QSS kernel: corner limits, acceleration (forward) and braking (backward) passes.

One lap is :func:`lap`; :func:`batch` runs the same function over parameter sets with
``prange``.  Everything is in ``q = v^2`` on the track's uniform grid (step ``ds``); the
physics is described in ``lapsim.solvers.qss``.  Every effect is a branch on a flag inside the same
loop, with its per-sample parameters in one row of ``P`` (column indices below), so that a new
effect is a new column, a new flag and a new term where the forces are formed:

* ``_grip``: the tyre force available along the path given the lateral force: the friction
  circle ``sqrt(F_max^2 - F_y^2)``, or with ``friction_ellipse`` the ellipse
  ``(F_x / (mu_x F_z))^n + (F_y / (mu F_z))^n = 1`` with ``mu_x`` the braking or the traction
  mu (``lapsim.model.longitudinal_grip`` is the same rule in numpy);
* ``_resistance``: ``F_z`` and the resistances at one point and speed;
* ``_engine``: the full-load force from the powertrain's table (or per gear).

The order of the passes: the corner limits; the forward pass against them alone; the braking
pass, which starts only where the forward pass was stopped and ends where it meets it; and the
forward pass once more over the stretches the braking pass lowered, until it meets the stored
lap.  The lap is the same as with a braking envelope over the whole lap first (the order
before), bit for bit on the test cases, but a car accelerates on most of a lap and the braking
pass no longer integrates over every straight: with grade or wind it could not stop early
before, and took a third of the lap's time.

The functions that run per point or per step allocate nothing and are compiled with
``_nrt=False``: without numba's reference counting they pass arrays without an atomic incref /
decref per call, which was most of the forward pass's time (736 -> 122 us a lap on the
bundled circuit).  Only :func:`lap` and the batch drivers allocate.

Both passes use the explicit midpoint rule (second order in ``ds``): the braking step from
point j back to i evaluates the deceleration at the half step.  Work arrays are allocated per
call (one set per thread of a batch, reused by its samples): no state is kept between calls.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

Q_FLOOR = 1e-4          # (0.01 m/s)^2: a speed floor so that an impossible hill cannot divide by 0
# Midpoint-stage iterations of the braking step: next to an apex the braking grip left,
# sqrt(F_max^2 - F_y^2), rises from zero like a square root, and one more pass of the
# midpoint stage follows it much better on a coarse grid (Fuji at 5 m: -0.13 % -> -0.10 %).
MIDPOINT_PASSES = 2
# The corner-limit Newton's last step, relative to q (see _corner_limit)
NEWTON_LAST_STEP = 1e-7
MAX_LAPS = 12           # closed-lap passes stop when periodic, at the latest after this many

# columns of the per-sample parameter matrix P
(M, MU, U0, U1, CD, CZ, INV_CA, FBMAX, FSCALE, XSCALE, OFFSET, QCAP, MG, MA, MB, TL_SIGN, TL_FRAC,
 TL_HL, SHIFT_T, GSCALE, WC, WS, REV2_TOP, CAP2_LOW, IFR2, MU_B, MU_T, ELL_N, DOWN2) = range(29)
N_PARAMS = 29

# flags
(F_GRADE, F_WIND, F_DOWN, F_CDRAG, F_ROT, F_TL, F_SHIFT, F_PER_GEAR, F_NEWTON, F_ELLIPSE) = range(10)
N_FLAGS = 10


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _grip(p, flags, fz, fy, braking):
    """Longitudinal tyre force left when the tyres carry the lateral force ``fy`` (>= 0).

    The friction circle ``sqrt((mu F_z)^2 - F_y^2)``; with ``friction_ellipse`` the ellipse
    ``mu_x F_z (1 - (F_y / (mu F_z))^n)^(1/n)``, ``mu_x`` the braking mu when ``braking``,
    else the traction mu (``_corner_limit`` solves the same condition for the apex speed).
    """
    fmax = p[MU] * fz
    if flags[F_ELLIPSE]:
        if not fy < fmax:
            return 0.0
        r = fy / fmax
        mux = p[MU_B] if braking else p[MU_T]
        n = p[ELL_N]
        if n == 2.0:
            return mux * fz * math.sqrt(1.0 - r * r)
        return mux * fz * (1.0 - r ** n) ** (1.0 / n)
    av2 = fmax * fmax - fy * fy
    return math.sqrt(av2) if av2 > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _grip_capped(p, flags, fz, fy, braking, cap):
    """``min(_grip(...), cap)`` for a cap >= 0 (engine or brake force); on the friction circle
    without the square root when the cap lies inside it (most steps: 10 % of a plain lap)."""
    if flags[F_ELLIPSE]:
        g = _grip(p, flags, fz, fy, braking)
        return g if g < cap else cap
    fmax = p[MU] * fz
    av2 = fmax * fmax - fy * fy
    if cap * cap < av2 or cap < 0.0:
        return cap
    return math.sqrt(av2) if av2 > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _resistance(p, flags, i, q, fy, Z0, FG, CH, SH):
    """(F_z, F_res) at point i and speed q: drag, rolling, grade, cornering drag."""
    if flags[F_GRADE]:
        z0 = Z0[i]
    else:
        z0 = p[MG]
    fz = z0 + p[CZ] * q if flags[F_DOWN] else z0
    if flags[F_WIND]:
        vr = math.sqrt(q) + (p[WC] * CH[i] + p[WS] * SH[i])
        fd = p[CD] * (vr * abs(vr))
    else:
        fd = p[CD] * q
    fres = fd + (p[U0] + p[U1] * q) * fz
    if flags[F_GRADE]:
        fres += FG[i]
    if flags[F_CDRAG]:
        fres += p[INV_CA] * fy * fy
    return fz, fres


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _engine(p, flags, q, G, S, GEAR, H, HS, band, gr2):
    """(full-load force before force_scale, gear index) at q from the powertrain's tables."""
    if flags[F_PER_GEAR]:
        return _engine_per_gear(p, q, H, HS, band, gr2)
    x = q * p[XSCALE]
    jx = int(x)
    jo = jx + int(p[OFFSET])
    return G[jo] + (x - jx) * S[jo], GEAR[jo]


# a separate function so that the one-table lookup above, the common case, stays small
@njit(cache=True, error_model="numpy", _nrt=False)
def _engine_per_gear(p, q, H, HS, band, gr2):
    """:func:`_engine` for many rev limits in one batch: per-gear tables without the cut, the
    powertrain's caps (upshift speed below top, rev limit in top) and limiter ramp per sample."""
    x = q * p[XSCALE]
    jx = int(x)
    ng = H.shape[0]
    best, gi = 0.0, ng - 1
    xi = q * p[IFR2]
    for g in range(ng):
        w2 = xi * gr2[g]
        if g == ng - 1:
            if w2 > p[REV2_TOP] * (1.0 + 1e-12):
                continue
        elif w2 > p[CAP2_LOW] * (1.0 + 1e-12):
            continue
        h = H[g, jx] + (x - jx) * HS[g, jx]
        if g == ng - 1:
            ramp = (math.sqrt(p[REV2_TOP]) - math.sqrt(w2)) / band
            h *= min(max(ramp, 0.0), 1.0)
        if h > best:
            best, gi = h, g
    return best, gi


@njit(cache=True, error_model="numpy", _nrt=False)
def _f_and_slope(p, flags, mk, z0, fg, wind, q):
    """f(q) = F_y^2 + F_res^2 - F_max^2 and df/dq for the corner-limit Newton."""
    mu, u0, u1, cd, cz, inv_ca = p[MU], p[U0], p[U1], p[CD], p[CZ], p[INV_CA]
    fy = mk * q
    fz = z0 + cz * q
    fmax = mu * fz
    if flags[F_WIND]:
        v = math.sqrt(max(q, 1e-12))
        vr = v + wind
        fd = cd * vr * abs(vr)
        dfd = cd * abs(vr) / v
    else:
        fd = cd * q
        dfd = cd
    fres = fd + (u0 + u1 * q) * fz + fg + inv_ca * fy * fy
    dres = dfd + u1 * fz + (u0 + u1 * q) * cz + 2.0 * inv_ca * fy * mk
    return fy * fy + fres * fres - fmax * fmax, 2.0 * (fy * mk + fres * dres - fmax * mu * cz)


@njit(cache=True, error_model="numpy", _nrt=False)
def _ellipse_and_slope(p, flags, mk, z0, fg, wind, q):
    """f(q) = (F_res / (mu_x F_z))^n + (F_y / (mu F_z))^n - 1 and df/dq (friction ellipse):
    ``mu_x`` the traction mu where the resistances need drive, the braking mu downhill."""
    u0, u1, cd, cz, inv_ca, n = p[U0], p[U1], p[CD], p[CZ], p[INV_CA], p[ELL_N]
    fy = mk * q
    fz = z0 + cz * q
    if flags[F_WIND]:
        v = math.sqrt(max(q, 1e-12))
        vr = v + wind
        fd = cd * vr * abs(vr)
        dfd = cd * abs(vr) / v
    else:
        fd = cd * q
        dfd = cd
    fres = fd + (u0 + u1 * q) * fz + fg + inv_ca * fy * fy
    dres = dfd + u1 * fz + (u0 + u1 * q) * cz + 2.0 * inv_ca * fy * mk
    mux = p[MU_T] if fres >= 0.0 else p[MU_B]
    a = abs(fres) / (mux * fz)
    b = fy / (p[MU] * fz)
    da = (math.copysign(dres, fres) * fz - abs(fres) * cz) / (mux * fz * fz)
    db = (mk * fz - fy * cz) / (p[MU] * fz * fz)
    if n == 2.0:
        return a * a + b * b - 1.0, 2.0 * (a * da + b * db)
    an = a ** n if a > 0.0 else 0.0
    bn = b ** n if b > 0.0 else 0.0
    dan = n * an / a * da if a > 0.0 else 0.0
    dbn = n * bn / b * db if b > 0.0 else 0.0
    return an + bn - 1.0, dan + dbn


@njit(cache=True, error_model="numpy", _nrt=False)
def _usage_and_slope(p, flags, mk, z0, fg, wind, q):
    """The corner-limit condition f(q) (<= 0: within the tyres' grip) and df/dq."""
    if flags[F_ELLIPSE]:
        return _ellipse_and_slope(p, flags, mk, z0, fg, wind, q)
    return _f_and_slope(p, flags, mk, z0, fg, wind, q)


@njit(cache=True, error_model="numpy", _nrt=False)
def _corner_limit(p, flags, mk, z0, fg, wind):
    """Largest q with F_y^2 + F_res^2 <= F_max^2 (or within the friction ellipse) at one point,
    capped at q_cap."""
    q_cap = p[QCAP]
    mu = p[MU]
    if not flags[F_NEWTON]:
        # f(q) = (mk^2 + r1^2) q^2 + 2 r0 r1 q + r0^2 - F^2, r0 = fg + u0 z0, r1 = u1 z0 + cd
        fmax = mu * z0
        r0 = fg + p[U0] * z0
        r1 = p[U1] * z0 + p[CD]
        dd = (fmax - r0) * (fmax + r0)
        if not dd > 0.0:
            return min(Q_FLOOR, q_cap)
        b = r0 * r1
        den = b + math.sqrt(b * b + (mk * mk + r1 * r1) * dd)
        q = dd / den if den > 0.0 else math.inf
        return min(q, q_cap)
    den = mk - mu * p[CZ]
    q = min(mu * z0 / den if den > 0.0 else math.inf, q_cap)
    fa, dfa = _usage_and_slope(p, flags, mk, z0, fg, wind, q)
    if not fa > 0.0:
        return q
    # f(0) >= 0: the car cannot even stand still (grade steeper than the grip); in closed
    # form, |F_res(0)| >= mu_x F_z, so that no evaluation of f is spent on it
    fres0 = p[U0] * z0 + fg + (p[CD] * wind * abs(wind) if flags[F_WIND] else 0.0)
    mux = (p[MU_T] if fres0 >= 0.0 else p[MU_B]) if flags[F_ELLIPSE] else mu
    if abs(fres0) >= mux * z0:
        return Q_FLOOR
    lo, hi = 0.0, q
    for _ in range(200):
        if fa > 0.0:
            hi = q
        else:
            lo = q
        qn = q - fa / dfa
        # Newton converges quadratically here: after a step of 1e-7 q the error left is of
        # the order of 1e-14 q, so that step is the last and f is not evaluated again there.
        # Tested before the bracket, because a last step that lands on lo would otherwise
        # fall back to bisection (30 more evaluations)
        if abs(qn - q) <= NEWTON_LAST_STEP * q or fa == 0.0:
            return qn if lo <= qn <= hi else q
        if not (lo < qn < hi):
            qn = 0.5 * (lo + hi)
        q = qn
        if hi - lo <= 1e-11 * hi:
            break
        fa, dfa = _usage_and_slope(p, flags, mk, z0, fg, wind, q)
    return q


@njit(cache=True, error_model="numpy", _nrt=False)
def _straight_mk(p, flags, z0_lo, z0_hi, fg_lo, fg_hi, wind_max):
    """The largest m |kappa| at which q_cap lies within the friction circle at every point of
    the lap (-1 if none does): there :func:`_corner_limit` is q_cap without evaluating f.

    With y = F_y^2 at q_cap, R an upper bound of |F_res| there (the point's grade, its wind and
    its load taken at their least favourable over the lap) and F the least grip,
    ``y + (R + F_y^2 / C_alpha)^2 <= F^2`` holds for y up to the positive root of
    ``y^2 / C_alpha^2 + (1 + 2 R / C_alpha) y + R^2 - F^2``.  On most of a lap's points
    (straights and fast bends) this saves the corner limit's one evaluation of f.
    """
    qc = p[QCAP]
    cz = p[CZ] if flags[F_DOWN] else 0.0
    f_least = p[MU] * (z0_lo + cz * qc)
    v = math.sqrt(qc)
    if flags[F_WIND]:
        v_lo = v - wind_max
        drag_hi, drag_lo = p[CD] * (v + wind_max) ** 2, p[CD] * v_lo * abs(v_lo)
    else:
        drag_hi = drag_lo = p[CD] * qc
    roll = p[U0] + p[U1] * qc
    res_hi = drag_hi + roll * (z0_hi + cz * qc) + fg_hi
    res_lo = drag_lo + roll * (z0_lo + cz * qc) + fg_lo
    r = max(abs(res_hi), abs(res_lo))
    if not (f_least > r and roll >= 0.0 and z0_lo + cz * qc > 0.0):
        return -1.0
    c = p[INV_CA] if flags[F_CDRAG] else 0.0
    b = 1.0 + 2.0 * r * c
    cc = r * r - f_least * f_least          # < 0
    a = c * c
    y = -cc / b if a == 0.0 else 2.0 * (-cc) / (b + math.sqrt(b * b - 4.0 * a * cc))
    # a relative margin against rounding: the shortcut must only ever return q_cap where
    # the evaluation of f would
    return math.sqrt(y) / qc * (1.0 - 1e-9)


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _braking_step(p, flags, i, j, q, k2, fbmax, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh):
    """q at point i from which full braking arrives at q at point j = i + 1:
    ``q_i = q_j + 2 ds d / m``, d the deceleration (brakes up to max_brake_force, or the grip
    left, plus the resistances) evaluated at the middle of the step (explicit midpoint rule:
    second order, as the acceleration pass)."""
    # stage 1 at point j, stage 2 at the middle of the step (track terms there: Xh[i])
    fy = MK[j] * q
    fz, fres = _resistance(p, flags, j, q, fy, Z0, FG, CH, SH)
    fb = _grip_capped(p, flags, fz, fy, True, fbmax)
    qm = q + 0.5 * k2 * (fb + fres)
    if qm < Q_FLOOR:
        qm = Q_FLOOR
    for _ in range(MIDPOINT_PASSES - 1):
        fy = MKh[i] * qm
        fz, fres = _resistance(p, flags, i, qm, fy, Z0h, FGh, CHh, SHh)
        fb = _grip_capped(p, flags, fz, fy, True, fbmax)
        qm = q + 0.5 * k2 * (fb + fres)
    fy = MKh[i] * qm
    fz, fres = _resistance(p, flags, i, qm, fy, Z0h, FGh, CHh, SHh)
    fb = _grip_capped(p, flags, fz, fy, True, fbmax)
    qn = q + k2 * (fb + fres)
    return qn if qn > Q_FLOOR else Q_FLOOR


@njit(cache=True, error_model="numpy", _nrt=False)
def _backward(p, flags, V, CL, ZN, CEIL, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, n, ds, i_start, closed):
    """Braking pass over the forward pass's lap in V, backwards from point i_start (whose
    value is final); True if it lowered any point.

    The pass brakes only where it can matter.  A braking curve starts at a point where the
    forward pass was stopped (CL: a corner limit, or a boundary speed) and ends where it
    meets the forward pass (it arrives above it).  At a point the forward pass reached by
    accelerating from the point before it, braking back from it lands above that point
    (the braking force and the engine force are both >= 0, so braking loses speed at least
    as fast backwards as accelerating gains it forwards) and is not computed: on most of a
    lap the car accelerates, and this pass does not integrate over the straights.
    Where the curve lowers a point it marks it (ZN) and sets CEIL there (the ceiling of
    shift_time's second forward pass).
    """
    k2 = 2.0 * ds / p[M]
    fbmax = p[FBMAX]
    monotone = not (flags[F_GRADE] or flags[F_WIND])   # then braking only adds speed backwards
    q = V[i_start]
    active = True          # q is a braking value (or the start): the step from it is needed
    lowered = False
    i = i_start
    for k in range(MAX_LAPS * n):
        j = i
        if closed:
            if k >= n - 1 and not active:
                break      # around the lap and the curve has met the stored lap
            i = j - 1 if j > 0 else n - 1
        else:
            if j == 0:
                break
            i = j - 1
        lim = V[i]
        if not (active or CL[j]) or (monotone and q >= lim):
            q = lim
            active = False
            continue
        qn = _braking_step(p, flags, i, j, q, k2, fbmax, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh)
        if qn < lim:
            V[i] = qn
            CEIL[i] = qn
            ZN[i] = True
            q = qn
            active = lowered = True
        else:
            q = lim
            active = False
    return lowered


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _drive(p, flags, i, q, cf, MK, Z0, FG, CH, SH, G, S, GEAR, H, HS, band, gr2, ds):
    """(F_x - F_res, 2 ds / m_eff, gear index, over the tyres' limit) at point i and speed q at
    full throttle."""
    m = p[M]
    fy = MK[i] * q
    fz, fres = _resistance(p, flags, i, q, fy, Z0, FG, CH, SH)
    table, gi = _engine(p, flags, q, G, S, GEAR, H, HS, band, gr2)
    ft = p[FSCALE] * table
    if flags[F_SHIFT]:
        ft = ft * (1.0 - cf)
    # over the tyres' limit: the grip left under the lateral force does not cover the
    # resistances (q above the drag-compensated corner limit), whatever the engine gives
    if flags[F_ELLIPSE]:
        g = _grip(p, flags, fz, fy, False)
        fx = g if g < ft else ft
        over = g < fres
    else:
        fx = _grip_capped(p, flags, fz, fy, False, ft)
        fmax = p[MU] * fz
        over = fres > 0.0 and fmax * fmax - fy * fy < fres * fres
    if flags[F_ROT]:
        meff = p[MA] + p[MB] * gr2[gi]
    else:
        meff = m
    if flags[F_TL]:
        den = 1.0 + p[TL_SIGN] * p[MU_T] * p[TL_HL] / meff
        if den > 0.0:
            gsin = FG[i] / m if flags[F_GRADE] else 0.0
            ftl = p[MU_T] * (p[TL_FRAC] * fz + p[TL_SIGN] * p[TL_HL] * (fres / meff - gsin)) / den
            if ftl < fx:
                fx = ftl
    return fx - fres, 2.0 * ds / meff, gi, over


# not inlined: it is the rare path, and a copy of it in every caller made the kernel's first
# compile take minutes
@njit(cache=True, error_model="numpy", _nrt=False)
def _step_at_the_limit(p, flags, i, q, qm, qn, cf, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds):
    """:func:`_clipped_step` where its middle ``qm`` lies over the tyres' limit: the second
    stage at the middle's corner limit, and the overshoot beyond it added back twice (``qn``,
    the plain midpoint result, if the middle is within its limit after all)."""
    z0 = Z0h[i] if flags[F_GRADE] else p[MG]
    fg = FGh[i] if flags[F_GRADE] else 0.0
    wind = p[WC] * CHh[i] + p[WS] * SHh[i] if flags[F_WIND] else 0.0
    q_lim = _corner_limit(p, flags, MKh[i], z0, fg, wind)
    if not q_lim < qm:
        return qn
    f2, kk, _, _ = _drive(p, flags, i, q_lim, cf, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
    if q < q_lim:       # from under the middle's limit: the overshoot beyond it
        return q + kk * f2 + 2.0 * (qm - q_lim)
    return q_lim + kk * f2 + 2.0 * (qm - q)      # from over it (a middle tighter than the step's start)


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _shift_state(p, flags, q, gprev, rem, clipped, G, S, GEAR, H, HS, band, gr2, ds):
    """shift_time's state over one step from q: (engaged gear, coast distance left after the
    step, fraction of the step coasting).  At an upshift the engine force is off over the next
    ``v t_s`` metres; the engaged gear only goes down where the ceiling held the car on the
    step before (a coast through a shift does not hunt), and with the powertrain rule's
    downshift margin (a corner held just under an upshift speed does not hunt either)."""
    gi = _engine(p, flags, q, G, S, GEAR, H, HS, band, gr2)[1]
    if gi > gprev:
        rem = math.sqrt(q) * p[SHIFT_T]
        gprev = gi
    elif clipped and gi < gprev and q * p[IFR2] * gr2[gi] < p[DOWN2]:
        # DOWN2: the lower gear's upshift engine speed less DOWNSHIFT_MARGIN, squared
        gprev = gi
    cf = min(rem * (1.0 / ds), 1.0)
    return gprev, max(rem - ds, 0.0), cf


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _drop_bound(p, flags, ds):
    """The most q one full-throttle step can lose, when a bound is known (no grade, wind,
    downforce or cornering drag: the resistances at q_cap with no engine force), else inf.
    A step from q - drop >= its ceiling is clipped, and is not computed."""
    if flags[F_GRADE] or flags[F_WIND] or flags[F_DOWN] or flags[F_CDRAG]:
        return math.inf
    qcap = p[QCAP]
    return 2.0 * ds / p[M] * (p[CD] * qcap + (p[U0] + p[U1] * qcap) * p[MG])


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh,
                  SHh, G, S, GEAR, H, HS, band, gr2, ds):
    """One full-throttle step from q at point i to point j (explicit midpoint rule), clipped
    at j's ceiling: (q at j, engaged gear, coast left, clipped).  The ceiling is V (the corner
    limits, the braking curve or the stored lap); with shift_time it is CEIL, because the
    engaged gear depends on whether the ceiling itself stopped the step, not on the previous
    lap's values.  The step is not computed where the drop bound already puts it over the
    ceiling.

    Near the corner limit the force left, sqrt(F_max^2 - F_y^2) - F_res, falls to zero like a
    square root, and the first stage can put the middle of the step over the limit, where
    the grip left does not cover the resistances.  The plain rule then decelerates the car,
    further below the limit, from where the next first stage overshoots by more: a car held
    at its corner limit chattered below it (by up to 0.05 m/s in a hairpin) as soon as
    rounding put it a little under, and its lap time moved by up to 2e-3 for a change of mu
    in the twelfth digit.  So the second stage is evaluated at most at the middle's corner
    limit, and the overshoot beyond it is added back twice (the step it stands for).  A car
    that starts the step above the middle's limit (a middle tighter than its ends, on a
    coarse grid) starts it from that limit instead.  The step is continuous in q (the forms
    agree where they meet), is the midpoint rule wherever the middle is within the grip, and
    reaches the limit from any point of the overshoot.
    """
    cf = 0.0
    if flags[F_SHIFT]:
        gprev, rem, cf = _shift_state(p, flags, q, gprev, rem, clipped, G, S, GEAR, H, HS, band, gr2, ds)
        lim = CEIL[j]
    else:
        lim = V[j]
    if not q - drop < lim:
        return lim, gprev, rem, True
    f1, kk, _, _ = _drive(p, flags, i, q, cf, MK, Z0, FG, CH, SH, G, S, GEAR, H, HS, band, gr2, ds)
    qm = q + 0.5 * kk * f1
    if qm < Q_FLOOR:
        qm = Q_FLOOR
    elif qm > p[QCAP]:
        qm = p[QCAP]
    f2, kk, _, over = _drive(p, flags, i, qm, cf, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
    qn = q + kk * f2
    if over:
        qn = _step_at_the_limit(p, flags, i, q, qm, qn, cf, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
    if qn < Q_FLOOR:
        qn = Q_FLOOR
    clipped = not qn < lim
    return (lim if clipped else qn), gprev, rem, clipped


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _as_stored(V, REM, GP, CL, j, q, gprev, rem, clipped):
    """Speed and shift state at point j are those stored there (from there on a forward pass
    repeats the stored lap)."""
    return q == V[j] and REM[j] == rem and GP[j] == gprev and CL[j] == clipped


@njit(cache=True, error_model="numpy", _nrt=False)
def _forward(p, flags, V, CEIL, REM, GP, CL, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS,
             band, gr2, n, ds, i_from, i_to, q, check, state):
    """Acceleration pass, midpoint steps i -> i + 1 (mod n), clipped at the ceiling in V (the
    corner limits; with shift_time in CEIL), marking in CL the points where it was clipped.

    ``state`` = (engaged gear, coast distance left, last step clipped) for shift_time (see
    :func:`_shift_state`).  ``check``: stop where the pass meets the stored lap (a closed
    lap's later laps).  Returns (met the stored lap, state).
    """
    gprev, rem, clipped = state
    shift = flags[F_SHIFT]
    drop = _drop_bound(p, flags, ds)
    for i in range(i_from, i_to):
        j = i + 1
        if j == n:
            j = 0
        # one step function for both passes: every copy of the inlined step lengthens the first compile
        qn, gprev, rem, clipped = _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, MK, Z0, FG,
                                                CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
        if shift:
            if check and _as_stored(V, REM, GP, CL, j, qn, gprev, rem, clipped):
                return True, (gprev, rem, clipped)
            REM[j] = rem
            GP[j] = gprev
        elif check and clipped:
            return True, (gprev, rem, clipped)
        V[j] = qn
        CL[j] = clipped
        q = qn
    return False, (gprev, rem, clipped)


@njit(cache=True, error_model="numpy", _nrt=False)
def _forward_again(p, flags, V, CEIL, REM, GP, CL, ZN, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H,
                   HS, band, gr2, n, ds, i0, closed):
    """The forward pass once more where the braking pass lowered the lap (ZN), from the
    stored speed (and shift state) before each such stretch; after a stretch the steps run on
    until they meet the stored lap again, and the rest of the lap is not recomputed.

    The first forward pass saw only the corner limits.  Where the braking pass then lowered
    the lap, the forward steps from the braking curve are taken again, as they would have
    been against the braking envelope: on a coarse grid the middle of a step can be tighter
    than its ends, and a car on the braking curve need not reach the corner limit after it.
    With shift_time the engaged gear also depends on where the car was held on the braking
    curve.  Returns True if some point outside the braking stretches came out faster than
    stored (with shift_time: then the braking pass must look at the lap again).
    """
    shift = flags[F_SHIFT]
    drop = _drop_bound(p, flags, ds)
    rose = False
    synced = True
    q, gprev, rem, clipped = 0.0, 0, 0.0, True
    i = i0
    for k in range(MAX_LAPS * n):
        if closed:
            if k >= n and synced:
                break
        elif k >= n - 1:
            break
        j = i + 1
        if j == n:
            j = 0
        if synced:
            if not ZN[j]:
                i = j
                continue
            q = V[i]
            if shift:
                gprev, rem, clipped = GP[i], REM[i], CL[i]
            synced = False
        qn, gprev, rem, clipped = _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, MK, Z0, FG,
                                                CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
        if shift:
            if not ZN[j]:
                if _as_stored(V, REM, GP, CL, j, qn, gprev, rem, clipped):
                    synced = True
                elif qn > V[j]:
                    rose = True
            REM[j] = rem
            GP[j] = gprev
        elif clipped:
            # met the braking curve, or the stored lap (from there on in step with it)
            synced = not ZN[j]
        V[j] = qn
        CL[j] = clipped
        q = qn
        i = j
    return rose


#: rows of a lap's work array (see :func:`workspace`)
(W_MK, W_MKH, W_Z0, W_FG, W_Z0H, W_FGH, W_CEIL, W_REM) = range(8)
N_WORK = 8


@njit(cache=True, error_model="numpy")
def workspace(n):
    """The work arrays of a lap on n points: (W, CL), W (N_WORK, n) floats, CL (2, n) booleans
    (where the forward pass was clipped; where the braking pass lowered the lap).

    One per thread in a batch, reused from sample to sample: a lap allocates nothing (an
    allocation per sample in every thread was the batch's contention)."""
    return np.empty((N_WORK, n)), np.empty((2, n), dtype=np.bool_)


@njit(cache=True, error_model="numpy")
def _halves_into(x, closed, out):
    """Mean of each point and the next into ``out`` (wrapping on a closed lap; the last point
    kept open)."""
    n = x.size
    for i in range(n - 1):
        out[i] = 0.5 * (x[i] + x[i + 1])
    out[n - 1] = 0.5 * (x[n - 1] + x[0]) if closed else x[n - 1]


@njit(cache=True, error_model="numpy")
def lap(p, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_start2,
        v_end2, V, GP, W, CL):
    """One lap of the sample with parameters ``p``: fills V (q at every point) and GP (engaged
    gear index, with shift_time), returns the lap time.  ``absk_h``, ``CHh``, ``SHh``: the track
    terms in the middle of each step (the same for every sample); ``W``, ``CL``: its work arrays
    (:func:`workspace`)."""
    n = absk.size
    m = p[M]
    MK, MKh = W[W_MK], W[W_MKH]
    for i in range(n):
        MK[i] = m * absk[i]
        MKh[i] = m * absk_h[i]          # track terms in the middle of each step (midpoint stages)
    Z0, FG, Z0h, FGh = W[W_Z0], W[W_FG], W[W_Z0H], W[W_FGH]
    if flags[F_GRADE]:
        for i in range(n):
            t = p[GSCALE] * grade[i]
            c = 1.0 / math.sqrt(1.0 + t * t)
            Z0[i] = p[MG] * c
            FG[i] = p[MG] * (t * c)
        _halves_into(Z0, closed, Z0h)
        _halves_into(FG, closed, FGh)
    # 1. corner limits
    mk_straight = -1.0
    if flags[F_NEWTON] and not flags[F_ELLIPSE]:
        if flags[F_GRADE]:
            mk_straight = _straight_mk(p, flags, Z0.min(), Z0.max(), FG.min(), FG.max(), math.hypot(p[WC], p[WS]))
        else:
            mk_straight = _straight_mk(p, flags, p[MG], p[MG], 0.0, 0.0, math.hypot(p[WC], p[WS]))
    for i in range(n):
        if MK[i] <= mk_straight:
            V[i] = p[QCAP]
            continue
        z0 = Z0[i] if flags[F_GRADE] else p[MG]
        fg = FG[i] if flags[F_GRADE] else 0.0
        wind = p[WC] * CH[i] + p[WS] * SH[i] if flags[F_WIND] else 0.0
        V[i] = _corner_limit(p, flags, MK[i], z0, fg, wind)
    # 2. acceleration pass against the corner limits (and the boundary speeds)
    shift = flags[F_SHIFT]
    CEIL, REM = W[W_CEIL], W[W_REM]
    CLIP, ZN = CL[0], CL[1]
    for i in range(n):
        ZN[i] = False
    if shift:
        for i in range(n):
            CEIL[i] = V[i]
            REM[i] = 0.0
            CLIP[i] = True
    if closed:
        # start at the slowest corner limit: the car is on its limit there, so the second
        # lap that makes the start speed consistent usually stops after a step or two
        i0 = int(np.argmin(V))
        q_s = V[i0]
        st_s = (_engine(p, flags, q_s, G, S, GEAR, H, HS, band, gr2)[1], 0.0, True)
        for lap_no in range(MAX_LAPS):
            done, st_e = _forward(p, flags, V, CEIL, REM, GP, CLIP, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S,
                                  GEAR, H, HS, band, gr2, n, ds, i0, n, q_s, lap_no > 0, st_s)
            if not done:
                done, st_e = _forward(p, flags, V, CEIL, REM, GP, CLIP, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G,
                                      S, GEAR, H, HS, band, gr2, n, ds, 0, i0, V[0], lap_no > 0, st_e)
            same = (not shift) or (st_e[0] == st_s[0] and st_e[1] == st_s[1] and st_e[2] == st_s[2])
            if done or (abs(V[i0] - q_s) <= 1e-12 * q_s and same):
                break
            q_s, st_s = V[i0], st_e
    else:
        i0 = n - 1
        q0 = min(V[0], v_start2)
        V[0] = q0
        CLIP[0] = True
        st0 = (_engine(p, flags, q0, G, S, GEAR, H, HS, band, gr2)[1], 0.0, True)
        _forward(p, flags, V, CEIL, REM, GP, CLIP, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS,
                 band, gr2, n, ds, 0, n - 1, q0, False, st0)
        if v_end2 >= 0.0 and v_end2 < V[n - 1]:
            V[n - 1] = CEIL[n - 1] = v_end2
            ZN[n - 1] = True
    # 3. braking pass, from the slowest point (closed) or the end, where the forward pass
    # was stopped; with shift_time the forward pass again where it lowered the lap
    end_lowered = not closed and ZN[n - 1]
    for _ in range(MAX_LAPS):
        lowered = _backward(p, flags, V, CLIP, ZN, CEIL, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, n, ds, i0,
                            closed)
        if not (lowered or end_lowered):
            break
        end_lowered = False
        rose = _forward_again(p, flags, V, CEIL, REM, GP, CLIP, ZN, MK, Z0, FG, CH, SH, MKh, Z0h, FGh, CHh, SHh, G, S,
                              GEAR, H, HS, band, gr2, n, ds, i0 if closed else 0, closed)
        if not (shift and rose):
            break
    # 4. lap time: sum of ds / v_mid
    total = 0.0
    v_prev = math.sqrt(V[0])
    for i in range(1, n):
        v = math.sqrt(V[i])
        total += 2.0 * ds / (v_prev + v)
        v_prev = v
    if closed:
        total += 2.0 * ds / (v_prev + math.sqrt(V[0]))
    return total


@njit(cache=True, error_model="numpy")
def _samples(first, step, P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
             v_start2, v_end2, times, speed, keep_speed):
    """:func:`lap` of rows first, first + step, ... of P into times (and speed if keep_speed),
    with one set of work arrays for all of them."""
    n = absk.size
    V = np.empty(n)
    GP = np.zeros(n if flags[F_SHIFT] else 0, dtype=np.int64)
    W, CL = workspace(n)
    for k in range(first, P.shape[0], step):
        times[k] = lap(P[k], flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
                       v_start2, v_end2, V, GP, W, CL)
        if keep_speed:
            for i in range(n):
                speed[k, i] = math.sqrt(V[i])


@njit(cache=True, error_model="numpy", parallel=True)
def batch(P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_start2, v_end2,
          times, speed, keep_speed, threads):
    """:func:`lap` for every row of P (prange over interleaved shares of the samples, one per
    thread); speed (N, n) filled if keep_speed."""
    shares = max(1, min(P.shape[0], threads))
    for c in prange(shares):
        _samples(c, shares, P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
                 v_start2, v_end2, times, speed, keep_speed)


@njit(cache=True, error_model="numpy")
def batch_serial(P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_start2,
                 v_end2, times, speed, keep_speed):
    """:func:`batch` on one thread (inside worker processes: no threading layer after a fork)."""
    _samples(0, 1, P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_start2,
             v_end2, times, speed, keep_speed)
