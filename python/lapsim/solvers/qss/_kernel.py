"""The compiled QSS kernel: corner limits, acceleration (forward) and braking (backward) passes.

One lap is :func:`lap`; :func:`batch` runs the same function over parameter sets with
``prange``.  Everything is in ``q = v^2`` on the track's uniform grid (step ``ds``); the
physics is described in ``lapsim.solvers.qss``.  Every effect is a branch on a flag inside the same
loop, with its per-sample parameters in one row of ``P``, so that a new effect is a new
column, a new flag and a new term where the forces are formed.

The per-point rules (grip, resistances, engine force, corner limit) are in
``lapsim.solvers.qss._forces``; the column indices of ``P`` and the flags are defined there.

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

Each forward step waits on the one before it (q in, q out: two evaluations of the forces in
a row), and the processor has little else to do meanwhile.  So a batch runs its samples in
pairs through their first forward pass, the bulk of a lap (:func:`_forward_pair`): two
independent chains in one loop, and the same laps as one sample at a time, bit for bit.
For a car with no effect on (``flags`` None, the common case) the passes are compiled with
every effect's branch removed and with fused multiply-adds (:func:`_fused_when_plain`), which
shorten that chain too.  Nothing else of fastmath is on: no reassociation, no finite-math
assumptions (the speed floor and the closed-form tests rely on inf and on exact comparisons).

Both passes use the explicit midpoint rule (second order in ``ds``): the braking step from
point j back to i evaluates the deceleration at the half step.  Work arrays are allocated per
call (one set per thread of a batch, reused by its samples): no state is kept between calls.
"""

from __future__ import annotations

import functools
import inspect
import math

import numpy as np
from numba import njit, prange, types
from numba.extending import overload

from ._forces import (Q_FLOOR, NEWTON_LAST_STEP, M, MU, U0, U1, CD, CZ, INV_CA, FBMAX, FSCALE, XSCALE, OFFSET, QCAP,
                      MG, MA, MB, TL_SIGN, TL_FRAC, TL_HL, SHIFT_T, GSCALE, WC, WS, REV2_TOP, CAP2_LOW, IFR2, MU_B,
                      MU_T, ELL_N, DOWN2, N_PARAMS, F_GRADE, F_WIND, F_DOWN, F_CDRAG, F_ROT, F_TL, F_SHIFT,
                      F_PER_GEAR, F_NEWTON, F_ELLIPSE, N_FLAGS, grip, grip_capped, resistance, engine, corner_limit,
                      straight_mk, effect_on)  # noqa: F401 (re-exported)

# Midpoint-stage iterations of the braking step: next to an apex the braking grip left,
# sqrt(F_max^2 - F_y^2), rises from zero like a square root, and one more pass of the
# midpoint stage follows it much better on a coarse grid (Fuji at 5 m: -0.13 % -> -0.10 %).
MIDPOINT_PASSES = 2
MAX_LAPS = 12           # closed-lap passes stop when periodic, at the latest after this many
# booleans numba types as bool, where a True or False would be a Literal[bool]: every call with
# a literal compiles the function it calls once more (five copies of _forward, a minute of the
# first compile)
_TRUE, _FALSE = np.bool_(True), np.bool_(False)


def _fused_when_plain(fn):
    """``fn`` compiled twice, chosen by the type of its ``flags``: for flags=None (no effect
    on) with ``fastmath={"contract"}`` (a multiply and the add after it fused into one
    instruction), for a flags array exactly as written.

    A forward step waits on the one before it, and fusing shortens that chain: the plain lap
    is ~40 % faster with it once the effects' branches are compiled away (without them gone
    the compiler finds little to fuse: 2 %).  The effects' copy stays unfused: there a car
    held at its corner limit on a hill can still chatter by 1e-3 m/s, and a different
    rounding moves such a lap by 3e-9 (a neutral friction ellipse against the circle).
    """
    where = list(inspect.signature(fn).parameters).index("flags")
    options = {"error_model": "numpy", "_nrt": False}

    @functools.wraps(fn)        # the typing functions take fn's own parameters
    def fused(*args):
        if isinstance(args[where], types.NoneType):
            return fn

    @functools.wraps(fn)
    def exact(*args):
        if not isinstance(args[where], types.NoneType):
            return fn

    overload(fn, jit_options=dict(options, fastmath={"contract"}))(fused)
    overload(fn, jit_options=options)(exact)
    return fn


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _braking_step(p, flags, i, j, q, k2, fbmax, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh):
    """q at point i from which full braking arrives at q at point j = i + 1:
    ``q_i = q_j + 2 ds d / m``, d the deceleration (brakes up to max_brake_force, or the grip
    left, plus the resistances) evaluated at the middle of the step (explicit midpoint rule:
    second order, as the acceleration pass)."""
    # stage 1 at point j, stage 2 at the middle of the step (track terms there: Xh[i])
    fy = p[M] * AK[j] * q
    fz, fres = resistance(p, flags, j, q, fy, Z0, FG, CH, SH)
    fb = grip_capped(p, flags, fz, fy, True, fbmax)
    qm = q + 0.5 * k2 * (fb + fres)
    if qm < Q_FLOOR:
        qm = Q_FLOOR
    for _ in range(MIDPOINT_PASSES - 1):
        fy = p[M] * AKh[i] * qm
        fz, fres = resistance(p, flags, i, qm, fy, Z0h, FGh, CHh, SHh)
        fb = grip_capped(p, flags, fz, fy, True, fbmax)
        qm = q + 0.5 * k2 * (fb + fres)
    fy = p[M] * AKh[i] * qm
    fz, fres = resistance(p, flags, i, qm, fy, Z0h, FGh, CHh, SHh)
    fb = grip_capped(p, flags, fz, fy, True, fbmax)
    qn = q + k2 * (fb + fres)
    return qn if qn > Q_FLOOR else Q_FLOOR


@_fused_when_plain
def _backward(p, flags, V, CL, ZN, CEIL, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, n, ds, i_start, closed):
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
    monotone = not (effect_on(flags, F_GRADE) or effect_on(flags, F_WIND))   # then braking only adds speed backwards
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
        qn = _braking_step(p, flags, i, j, q, k2, fbmax, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh)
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
def _drive(p, flags, i, q, cf, AK, Z0, FG, CH, SH, G, S, GEAR, H, HS, band, gr2, ds):
    """(F_x - F_res, 2 ds / m_eff, gear index, over the tyres' limit) at point i and speed q at
    full throttle."""
    m = p[M]
    fy = m * AK[i] * q
    fz, fres = resistance(p, flags, i, q, fy, Z0, FG, CH, SH)
    table, gi = engine(p, flags, q, G, S, GEAR, H, HS, band, gr2)
    ft = p[FSCALE] * table
    if effect_on(flags, F_SHIFT):
        ft = ft * (1.0 - cf)
    # over the tyres' limit: the grip left under the lateral force does not cover the
    # resistances (q above the drag-compensated corner limit), whatever the engine gives
    if effect_on(flags, F_ELLIPSE):
        g = grip(p, flags, fz, fy, False)
        fx = g if g < ft else ft
        over = g < fres
    else:
        fx = grip_capped(p, flags, fz, fy, False, ft)
        fmax = p[MU] * fz
        over = fres > 0.0 and fmax * fmax - fy * fy < fres * fres
    if effect_on(flags, F_ROT):
        meff = p[MA] + p[MB] * gr2[gi]
    else:
        meff = m
    if effect_on(flags, F_TL):
        den = 1.0 + p[TL_SIGN] * p[MU_T] * p[TL_HL] / meff
        if den > 0.0:
            gsin = FG[i] / m if effect_on(flags, F_GRADE) else 0.0
            ftl = p[MU_T] * (p[TL_FRAC] * fz + p[TL_SIGN] * p[TL_HL] * (fres / meff - gsin)) / den
            if ftl < fx:
                fx = ftl
    return fx - fres, 2.0 * ds / meff, gi, over


# not inlined: it is the rare path, and a copy of it in every caller made the kernel's first
# compile take minutes
@njit(cache=True, error_model="numpy", _nrt=False)
def _step_at_the_limit(p, flags, i, q, qm, qn, cf, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds):
    """:func:`_clipped_step` where its middle ``qm`` lies over the tyres' limit: the second
    stage at the middle's corner limit, and the overshoot beyond it added back twice (``qn``,
    the plain midpoint result, if the middle is within its limit after all)."""
    z0 = Z0h[i] if effect_on(flags, F_GRADE) else p[MG]
    fg = FGh[i] if effect_on(flags, F_GRADE) else 0.0
    wind = p[WC] * CHh[i] + p[WS] * SHh[i] if effect_on(flags, F_WIND) else 0.0
    q_lim = corner_limit(p, flags, p[M] * AKh[i], z0, fg, wind)
    if not q_lim < qm:
        return qn
    f2, kk, _, _ = _drive(p, flags, i, q_lim, cf, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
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
    gi = engine(p, flags, q, G, S, GEAR, H, HS, band, gr2)[1]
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
    if effect_on(flags, F_GRADE) or effect_on(flags, F_WIND) or effect_on(flags, F_DOWN) or effect_on(flags, F_CDRAG):
        return math.inf
    qcap = p[QCAP]
    return 2.0 * ds / p[M] * (p[CD] * qcap + (p[U0] + p[U1] * qcap) * p[MG])


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh,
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
    if effect_on(flags, F_SHIFT):
        gprev, rem, cf = _shift_state(p, flags, q, gprev, rem, clipped, G, S, GEAR, H, HS, band, gr2, ds)
        lim = CEIL[j]
    else:
        lim = V[j]
    if not q - drop < lim:
        return lim, gprev, rem, True
    f1, kk, _, _ = _drive(p, flags, i, q, cf, AK, Z0, FG, CH, SH, G, S, GEAR, H, HS, band, gr2, ds)
    qm = q + 0.5 * kk * f1
    if qm < Q_FLOOR:
        qm = Q_FLOOR
    elif qm > p[QCAP]:
        qm = p[QCAP]
    f2, kk, _, over = _drive(p, flags, i, qm, cf, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
    qn = q + kk * f2
    if over:
        qn = _step_at_the_limit(p, flags, i, q, qm, qn, cf, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
    if qn < Q_FLOOR:
        qn = Q_FLOOR
    clipped = not qn < lim
    return (lim if clipped else qn), gprev, rem, clipped


@njit(cache=True, error_model="numpy", inline="always")   # numba-level inlining: no call or refcounts per step
def _as_stored(V, REM, GP, CL, j, q, gprev, rem, clipped):
    """Speed and shift state at point j are those stored there (from there on a forward pass
    repeats the stored lap)."""
    return q == V[j] and REM[j] == rem and GP[j] == gprev and CL[j] == clipped


@_fused_when_plain
def _forward(p, flags, V, CEIL, REM, GP, CL, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS,
             band, gr2, n, ds, i_from, i_to, q, check, state):
    """Acceleration pass, midpoint steps i -> i + 1 (mod n), clipped at the ceiling in V (the
    corner limits; with shift_time in CEIL), marking in CL the points where it was clipped.

    ``state`` = (engaged gear, coast distance left, last step clipped) for shift_time (see
    :func:`_shift_state`).  ``check``: stop where the pass meets the stored lap (a closed
    lap's later laps).  Returns (met the stored lap, state).
    """
    gprev, rem, clipped = state
    shift = effect_on(flags, F_SHIFT)
    drop = _drop_bound(p, flags, ds)
    for i in range(i_from, i_to):
        j = i + 1
        if j == n:
            j = 0
        # one step function for both passes: every copy of the inlined step lengthens the first compile
        qn, gprev, rem, clipped = _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, AK, Z0, FG,
                                                CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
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


@_fused_when_plain
def _forward_again(p, flags, V, CEIL, REM, GP, CL, ZN, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H,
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
    shift = effect_on(flags, F_SHIFT)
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
        qn, gprev, rem, clipped = _clipped_step(p, flags, i, j, q, gprev, rem, clipped, V, CEIL, drop, AK, Z0, FG,
                                                CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds)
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


#: rows of a lap's work array (see :func:`workspace`).  The lateral force's m |kappa| is formed
#: where it is used (m times the track's |kappa|, the same product) and not stored per sample
(W_Z0, W_FG, W_Z0H, W_FGH, W_CEIL, W_REM) = range(6)
N_WORK = 6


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
def _prepare(p, flags, absk, absk_h, grade, CH, SH, G, S, GEAR, H, HS, band, gr2, closed, v_start2, V, W, CL):
    """The per-sample track terms, the corner limits in V and the work arrays' start values
    of one lap; returns (point the forward pass starts from, q and shift state there, point
    the braking pass starts from)."""
    n = absk.size
    m = p[M]
    Z0, FG, Z0h, FGh = W[W_Z0], W[W_FG], W[W_Z0H], W[W_FGH]
    if effect_on(flags, F_GRADE):
        for i in range(n):
            t = p[GSCALE] * grade[i]
            c = 1.0 / math.sqrt(1.0 + t * t)
            Z0[i] = p[MG] * c
            FG[i] = p[MG] * (t * c)
        _halves_into(Z0, closed, Z0h)
        _halves_into(FG, closed, FGh)
    # 1. corner limits
    mk_straight = -1.0
    if effect_on(flags, F_NEWTON) and not effect_on(flags, F_ELLIPSE):
        if effect_on(flags, F_GRADE):
            mk_straight = straight_mk(p, flags, Z0.min(), Z0.max(), FG.min(), FG.max(), math.hypot(p[WC], p[WS]))
        else:
            mk_straight = straight_mk(p, flags, p[MG], p[MG], 0.0, 0.0, math.hypot(p[WC], p[WS]))
    for i in range(n):
        mk = m * absk[i]
        if mk <= mk_straight:
            V[i] = p[QCAP]
            continue
        z0 = Z0[i] if effect_on(flags, F_GRADE) else p[MG]
        fg = FG[i] if effect_on(flags, F_GRADE) else 0.0
        wind = p[WC] * CH[i] + p[WS] * SH[i] if effect_on(flags, F_WIND) else 0.0
        V[i] = corner_limit(p, flags, mk, z0, fg, wind)
    CEIL, REM = W[W_CEIL], W[W_REM]
    CLIP, ZN = CL[0], CL[1]
    for i in range(n):
        ZN[i] = False
    if effect_on(flags, F_SHIFT):
        for i in range(n):
            CEIL[i] = V[i]
            REM[i] = 0.0
            CLIP[i] = True
    if closed:
        # start at the slowest corner limit: the car is on its limit there, so the second
        # lap that makes the start speed consistent usually stops after a step or two
        i0 = int(np.argmin(V))
        q_s = V[i0]
        return i0, q_s, (engine(p, flags, q_s, G, S, GEAR, H, HS, band, gr2)[1], 0.0, _TRUE), i0
    q0 = min(V[0], v_start2)
    V[0] = q0
    CLIP[0] = True
    return 0, q0, (engine(p, flags, q0, G, S, GEAR, H, HS, band, gr2)[1], 0.0, _TRUE), n - 1


@njit(cache=True, error_model="numpy")
def _first_forward(p, flags, AK, AKh, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, V, GP, W, CL,
                   i_first, q, state):
    """2. The acceleration pass against the corner limits (and the boundary speeds) over the
    whole lap from i_first (a closed lap's first time round); returns the shift state at its end."""
    n = V.size
    CLIP = CL[0]
    Z0, FG, Z0h, FGh, CEIL, REM = W[W_Z0], W[W_FG], W[W_Z0H], W[W_FGH], W[W_CEIL], W[W_REM]
    if closed:
        _, state = _forward(p, flags, V, CEIL, REM, GP, CLIP, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR,
                            H, HS, band, gr2, n, ds, i_first, n, q, _FALSE, state)
        _, state = _forward(p, flags, V, CEIL, REM, GP, CLIP, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR,
                            H, HS, band, gr2, n, ds, 0, i_first, V[0], _FALSE, state)
        return state
    _, state = _forward(p, flags, V, CEIL, REM, GP, CLIP, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S, GEAR, H,
                        HS, band, gr2, n, ds, 0, n - 1, q, _FALSE, state)
    return state


@_fused_when_plain
def _forward_pair(pa, pb, flags, Va, CEILa, REMa, GPa, CLa, Z0a, FGa, Z0ha, FGha, Vb, CEILb, REMb, GPb, CLb,
                  Z0b, FGb, Z0hb, FGhb, AK, AKh, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, n, ds, steps,
                  ia, qa, sta, ib, qb, stb):
    """:func:`_forward` (no check, ``steps`` steps from ia and ib round the lap) of two samples
    at once, step by step: each step waits on the one before it (q in, q out), and with two
    independent chains in one loop the processor works on the second while the first waits."""
    ga, rema, clippeda = sta
    gb, remb, clippedb = stb
    shift = effect_on(flags, F_SHIFT)
    dropa = _drop_bound(pa, flags, ds)
    dropb = _drop_bound(pb, flags, ds)
    for _ in range(steps):
        ja = ia + 1
        if ja == n:
            ja = 0
        jb = ib + 1
        if jb == n:
            jb = 0
        qna, ga, rema, clippeda = _clipped_step(pa, flags, ia, ja, qa, ga, rema, clippeda, Va, CEILa, dropa, AK, Z0a,
                                                FGa, CH, SH, AKh, Z0ha, FGha, CHh, SHh, G, S, GEAR, H, HS, band, gr2,
                                                ds)
        qnb, gb, remb, clippedb = _clipped_step(pb, flags, ib, jb, qb, gb, remb, clippedb, Vb, CEILb, dropb, AK, Z0b,
                                                FGb, CH, SH, AKh, Z0hb, FGhb, CHh, SHh, G, S, GEAR, H, HS, band, gr2,
                                                ds)
        if shift:
            REMa[ja] = rema
            GPa[ja] = ga
            REMb[jb] = remb
            GPb[jb] = gb
        Va[ja] = qna
        CLa[ja] = clippeda
        Vb[jb] = qnb
        CLb[jb] = clippedb
        qa, qb = qna, qnb
        ia, ib = ja, jb
    return (ga, rema, clippeda), (gb, remb, clippedb)


@njit(cache=True, error_model="numpy")
def _finish(p, flags, AK, AKh, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_end2, V, GP, W, CL, i0,
            q_s, st_s, st_e):
    """After the first forward pass (from q_s, st_s to st_e): a closed lap's later passes
    until the start speed is consistent, the braking pass, the forward pass again where it
    lowered the lap; returns the lap time."""
    n = V.size
    shift = effect_on(flags, F_SHIFT)
    Z0, FG, Z0h, FGh, CEIL, REM = W[W_Z0], W[W_FG], W[W_Z0H], W[W_FGH], W[W_CEIL], W[W_REM]
    CLIP, ZN = CL[0], CL[1]
    if closed:
        for lap_no in range(1, MAX_LAPS):
            same = (not shift) or (st_e[0] == st_s[0] and st_e[1] == st_s[1] and st_e[2] == st_s[2])
            if abs(V[i0] - q_s) <= 1e-12 * q_s and same:
                break
            q_s, st_s = V[i0], st_e
            done, st_e = _forward(p, flags, V, CEIL, REM, GP, CLIP, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S,
                                  GEAR, H, HS, band, gr2, n, ds, i0, n, q_s, _TRUE, st_s)
            if not done:
                done, st_e = _forward(p, flags, V, CEIL, REM, GP, CLIP, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G,
                                      S, GEAR, H, HS, band, gr2, n, ds, 0, i0, V[0], _TRUE, st_e)
            if done:
                break
    elif v_end2 >= 0.0 and v_end2 < V[n - 1]:
        V[n - 1] = CEIL[n - 1] = v_end2
        ZN[n - 1] = True
    # 3. braking pass, from the slowest point (closed) or the end, where the forward pass
    # was stopped; with shift_time the forward pass again where it lowered the lap
    end_lowered = not closed and ZN[n - 1]
    for _ in range(MAX_LAPS):
        lowered = _backward(p, flags, V, CLIP, ZN, CEIL, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, n, ds, i0,
                            closed)
        if not (lowered or end_lowered):
            break
        end_lowered = False
        rose = _forward_again(p, flags, V, CEIL, REM, GP, CLIP, ZN, AK, Z0, FG, CH, SH, AKh, Z0h, FGh, CHh, SHh, G, S,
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
def lap(p, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_start2,
        v_end2, V, GP, W, CL):
    """One lap of the sample with parameters ``p``: fills V (q at every point) and GP (engaged
    gear index, with shift_time), returns the lap time.  ``absk_h``, ``CHh``, ``SHh``: the track
    terms in the middle of each step (the same for every sample); ``W``, ``CL``: its work arrays
    (:func:`workspace`)."""
    i_first, q, state, i0 = _prepare(p, flags, absk, absk_h, grade, CH, SH, G, S, GEAR, H, HS, band, gr2, closed,
                                     v_start2, V, W, CL)
    st_e = _first_forward(p, flags, absk, absk_h, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, V, GP,
                          W, CL, i_first, q, state)
    return _finish(p, flags, absk, absk_h, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_end2, V, GP,
                   W, CL, i0, q, state, st_e)


@njit(cache=True, error_model="numpy")
def _lap_pair(pa, pb, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
              v_start2, v_end2, Va, GPa, Wa, CLa, Vb, GPb, Wb, CLb):
    """:func:`lap` of two samples, their first forward passes (most of a lap's time) run as
    one (:func:`_forward_pair`); the same laps as two calls of :func:`lap`, bit for bit."""
    if_a, qa, sta, i0a = _prepare(pa, flags, absk, absk_h, grade, CH, SH, G, S, GEAR, H, HS, band, gr2, closed,
                                  v_start2, Va, Wa, CLa)
    if_b, qb, stb, i0b = _prepare(pb, flags, absk, absk_h, grade, CH, SH, G, S, GEAR, H, HS, band, gr2, closed,
                                  v_start2, Vb, Wb, CLb)
    n = Va.size
    steps = n if closed else n - 1      # (a conditional among the arguments does not compile)
    ea, eb = _forward_pair(pa, pb, flags, Va, Wa[W_CEIL], Wa[W_REM], GPa, CLa[0], Wa[W_Z0], Wa[W_FG], Wa[W_Z0H],
                           Wa[W_FGH], Vb, Wb[W_CEIL], Wb[W_REM], GPb, CLb[0], Wb[W_Z0], Wb[W_FG], Wb[W_Z0H],
                           Wb[W_FGH], absk, absk_h, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, n, ds, steps,
                           if_a, qa, sta, if_b, qb, stb)
    ta = _finish(pa, flags, absk, absk_h, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_end2, Va, GPa,
                 Wa, CLa, i0a, qa, sta, ea)
    tb = _finish(pb, flags, absk, absk_h, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed, v_end2, Vb, GPb,
                 Wb, CLb, i0b, qb, stb, eb)
    return ta, tb


@njit(cache=True, error_model="numpy")
def _samples(first, step, P, flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
             v_start2, v_end2, times, speed, keep_speed):
    """:func:`lap` of rows first, first + step, ... of P into times (and speed if keep_speed),
    two at a time (:func:`_lap_pair`), with two sets of work arrays for all of them."""
    n = absk.size
    Va, Vb = np.empty(n), np.empty(n)
    GPa = np.zeros(n if effect_on(flags, F_SHIFT) else 0, dtype=np.int64)
    GPb = np.zeros(n if effect_on(flags, F_SHIFT) else 0, dtype=np.int64)
    Wa, CLa = workspace(n)
    Wb, CLb = workspace(n)
    N = P.shape[0]
    for k in range(first, N, 2 * step):
        kb = k + step
        if kb < N:
            times[k], times[kb] = _lap_pair(P[k], P[kb], flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H,
                                            HS, band, gr2, ds, closed, v_start2, v_end2, Va, GPa, Wa, CLa, Vb, GPb, Wb,
                                            CLb)
        else:
            times[k] = lap(P[k], flags, absk, absk_h, grade, CH, SH, CHh, SHh, G, S, GEAR, H, HS, band, gr2, ds, closed,
                           v_start2, v_end2, Va, GPa, Wa, CLa)
        if keep_speed:
            for i in range(n):
                speed[k, i] = math.sqrt(Va[i])
            if kb < N:
                for i in range(n):
                    speed[kb, i] = math.sqrt(Vb[i])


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
