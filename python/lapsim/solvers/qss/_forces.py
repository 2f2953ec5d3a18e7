"""The per-point rules of the compiled QSS kernel: the tyres' grip, the resistances, the
engine's full-load force and the corner limit, at one point and speed.

The passes (``lapsim.solvers.qss._kernel``) call these for every step; they are compiled with
numba and read a sample's parameters from one row ``p`` of the per-sample matrix (column
indices below) and its effects from ``flags``:

* :func:`grip`: the tyre force available along the path given the lateral force: the friction
  circle ``sqrt(F_max^2 - F_y^2)``, or with ``friction_ellipse`` the ellipse
  ``(F_x / (mu_x F_z))^n + (F_y / (mu F_z))^n = 1`` with ``mu_x`` the braking or the traction
  mu (``lapsim.model.longitudinal_grip`` is the same rule in numpy);
* :func:`resistance`: ``F_z`` and the resistances at one point and speed;
* :func:`engine`: the full-load force from the powertrain's table (or per gear);
* :func:`corner_limit`: the largest q within the grip at one point, and :func:`straight_mk`,
  the bound below which that is the speed cap without evaluating anything.
"""

from __future__ import annotations

import math

from numba import njit, types
from numba.extending import overload

Q_FLOOR = 1e-4          # (0.01 m/s)^2: a speed floor so that an impossible hill cannot divide by 0
# The corner-limit Newton's last step, relative to q (see corner_limit)
NEWTON_LAST_STEP = 1e-7

# columns of the per-sample parameter matrix P
(M, MU, U0, U1, CD, CZ, INV_CA, FBMAX, FSCALE, XSCALE, OFFSET, QCAP, MG, MA, MB, TL_SIGN, TL_FRAC,
 TL_HL, SHIFT_T, GSCALE, WC, WS, REV2_TOP, CAP2_LOW, IFR2, MU_B, MU_T, ELL_N, DOWN2) = range(29)
N_PARAMS = 29

# flags
(F_GRADE, F_WIND, F_DOWN, F_CDRAG, F_ROT, F_TL, F_SHIFT, F_PER_GEAR, F_NEWTON, F_ELLIPSE) = range(10)
N_FLAGS = 10


def effect_on(flags, k):
    """Whether effect ``k`` is on: ``flags[k]``, and False for every k when ``flags`` is None."""
    return flags is not None and bool(flags[k])


@overload(effect_on, inline="always")
def _on_compiled(flags, k):
    # flags=None (a car with no effect on, the common case) is a type of its own: the
    # kernels are compiled once more for it, with every effect's branch a constant False
    # that the compiler removes (with fused multiply-adds in the passes of that copy: see
    # _kernel._fused_when_plain)
    if isinstance(flags, types.NoneType):
        return lambda flags, k: False
    return lambda flags, k: flags[k]


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def grip(p, flags, fz, fy, braking):
    """Longitudinal tyre force left when the tyres carry the lateral force ``fy`` (>= 0).

    The friction circle ``sqrt((mu F_z)^2 - F_y^2)``; with ``friction_ellipse`` the ellipse
    ``mu_x F_z (1 - (F_y / (mu F_z))^n)^(1/n)``, ``mu_x`` the braking mu when ``braking``,
    else the traction mu (``corner_limit`` solves the same condition for the apex speed).
    """
    fmax = p[MU] * fz
    if effect_on(flags, F_ELLIPSE):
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
def grip_capped(p, flags, fz, fy, braking, cap):
    """``min(grip(...), cap)`` for a cap >= 0 (engine or brake force); on the friction circle
    without the square root when the cap lies inside it (most steps: 10 % of a plain lap)."""
    if effect_on(flags, F_ELLIPSE):
        g = grip(p, flags, fz, fy, braking)
        return g if g < cap else cap
    fmax = p[MU] * fz
    av2 = fmax * fmax - fy * fy
    if cap * cap < av2 or cap < 0.0:
        return cap
    return math.sqrt(av2) if av2 > 0.0 else 0.0


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def resistance(p, flags, i, q, fy, Z0, FG, CH, SH):
    """(F_z, F_res) at point i and speed q: drag, rolling, grade, cornering drag."""
    if effect_on(flags, F_GRADE):
        z0 = Z0[i]
    else:
        z0 = p[MG]
    fz = z0 + p[CZ] * q if effect_on(flags, F_DOWN) else z0
    if effect_on(flags, F_WIND):
        vr = math.sqrt(q) + (p[WC] * CH[i] + p[WS] * SH[i])
        fd = p[CD] * (vr * abs(vr))
    else:
        fd = p[CD] * q
    fres = fd + (p[U0] + p[U1] * q) * fz
    if effect_on(flags, F_GRADE):
        fres += FG[i]
    if effect_on(flags, F_CDRAG):
        fres += p[INV_CA] * fy * fy
    return fz, fres


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def engine(p, flags, q, G, S, GEAR, H, HS, band, gr2):
    """(full-load force before force_scale, gear index) at q from the powertrain's tables."""
    if effect_on(flags, F_PER_GEAR):
        return _engine_per_gear(p, q, H, HS, band, gr2)
    x = q * p[XSCALE]
    jx = int(x)
    jo = jx + int(p[OFFSET])
    return G[jo] + (x - jx) * S[jo], GEAR[jo]


# a separate function so that the one-table lookup above, the common case, stays small
@njit(cache=True, error_model="numpy", _nrt=False)
def _engine_per_gear(p, q, H, HS, band, gr2):
    """:func:`engine` for many rev limits in one batch: per-gear tables without the cut, the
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


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: each condition its own copy, no call
def _forces_and_slope(p, flags, mk, z0, fg, wind, q):
    """(F_y, F_z, F_res, dF_res/dq) at q for the corner-limit conditions: the point's lateral
    force, load and resistances (drag with its wind, rolling, grade, cornering drag)."""
    u0, u1, cd, cz, inv_ca = p[U0], p[U1], p[CD], p[CZ], p[INV_CA]
    fy = mk * q
    fz = z0 + cz * q
    if effect_on(flags, F_WIND):
        v = math.sqrt(max(q, 1e-12))
        vr = v + wind
        fd = cd * vr * abs(vr)
        dfd = cd * abs(vr) / v
    else:
        fd = cd * q
        dfd = cd
    fres = fd + (u0 + u1 * q) * fz + fg + inv_ca * fy * fy
    dres = dfd + u1 * fz + (u0 + u1 * q) * cz + 2.0 * inv_ca * fy * mk
    return fy, fz, fres, dres


@njit(cache=True, error_model="numpy", _nrt=False)
def _f_and_slope(p, flags, mk, z0, fg, wind, q):
    """f(q) = F_y^2 + F_res^2 - F_max^2 and df/dq for the corner-limit Newton."""
    mu, cz = p[MU], p[CZ]
    fy, fz, fres, dres = _forces_and_slope(p, flags, mk, z0, fg, wind, q)
    fmax = mu * fz
    return fy * fy + fres * fres - fmax * fmax, 2.0 * (fy * mk + fres * dres - fmax * mu * cz)


@njit(cache=True, error_model="numpy", _nrt=False)
def _ellipse_and_slope(p, flags, mk, z0, fg, wind, q):
    """f(q) = (F_res / (mu_x F_z))^n + (F_y / (mu F_z))^n - 1 and df/dq (friction ellipse):
    ``mu_x`` the traction mu where the resistances need drive, the braking mu downhill."""
    cz, n = p[CZ], p[ELL_N]
    fy, fz, fres, dres = _forces_and_slope(p, flags, mk, z0, fg, wind, q)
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
    if effect_on(flags, F_ELLIPSE):
        return _ellipse_and_slope(p, flags, mk, z0, fg, wind, q)
    return _f_and_slope(p, flags, mk, z0, fg, wind, q)


@njit(cache=True, error_model="numpy", _nrt=False)
def corner_limit(p, flags, mk, z0, fg, wind):
    """Largest q with F_y^2 + F_res^2 <= F_max^2 (or within the friction ellipse) at one point,
    capped at q_cap."""
    q_cap = p[QCAP]
    mu = p[MU]
    if not effect_on(flags, F_NEWTON):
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
    fres0 = p[U0] * z0 + fg + (p[CD] * wind * abs(wind) if effect_on(flags, F_WIND) else 0.0)
    mux = (p[MU_T] if fres0 >= 0.0 else p[MU_B]) if effect_on(flags, F_ELLIPSE) else mu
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
def straight_mk(p, flags, z0_lo, z0_hi, fg_lo, fg_hi, wind_max):
    """The largest m |kappa| at which q_cap lies within the friction circle at every point of
    the lap (-1 if none does): there :func:`corner_limit` is q_cap without evaluating f.

    With y = F_y^2 at q_cap, R an upper bound of |F_res| there (the point's grade, its wind and
    its load taken at their least favourable over the lap) and F the least grip,
    ``y + (R + F_y^2 / C_alpha)^2 <= F^2`` holds for y up to the positive root of
    ``y^2 / C_alpha^2 + (1 + 2 R / C_alpha) y + R^2 - F^2``.  On most of a lap's points
    (straights and fast bends) this saves the corner limit's one evaluation of f.
    """
    qc = p[QCAP]
    cz = p[CZ] if effect_on(flags, F_DOWN) else 0.0
    f_least = p[MU] * (z0_lo + cz * qc)
    v = math.sqrt(qc)
    if effect_on(flags, F_WIND):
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
    c = p[INV_CA] if effect_on(flags, F_CDRAG) else 0.0
    b = 1.0 + 2.0 * r * c
    cc = r * r - f_least * f_least          # < 0
    a = c * c
    y = -cc / b if a == 0.0 else 2.0 * (-cc) / (b + math.sqrt(b * b - 4.0 * a * cc))
    # a relative margin against rounding: the shortcut must only ever return q_cap where
    # the evaluation of f would
    return math.sqrt(y) / qc * (1.0 - 1e-9)
