"""A pure-Python QSS pass of the plain car: the timing reference of scripts/bench_lap and bench_estimate.

The same scheme as the compiled kernel on a plain car (corner limits in closed form, one
braking pass twice round the lap, one acceleration pass), in plain floats: what the kernel
would cost without numba.  Not a second implementation to use: no effects, no validation.
"""

import math

import numpy as np

from lapsim.model import _powertrain as powertrain


def reference_lap(track, car):
    """Pure-Python QSS of the plain car: the same scheme in plain floats (the timing reference)."""
    n, ds = track.s.size, track.ds
    m, g, mu = car.mass, car.gravity, car.friction_coefficient
    mg = m * g
    cd = 0.5 * car.air_density * car.drag_coefficient * car.frontal_area
    r0, r1 = car.rolling_resistance_u0 * mg, car.rolling_resistance_u1 * mg + cd
    speeds = np.linspace(0.0, car.rev_limit * car.wheel_radius / car.overall_ratios[-1], 4096)
    env = powertrain.full_load_force(car, speeds).tolist()
    dv = speeds[1]
    q_cap = speeds[-1] ** 2
    mk = (m * np.abs(track.curvature)).tolist()
    V = []
    fmax2 = (mu * mg) ** 2
    for k in mk:
        dd = fmax2 - r0 * r0
        b = r0 * r1
        V.append(min(dd / (b + math.sqrt(b * b + (k * k + r1 * r1) * dd)), q_cap))
    q = V[0]
    for _ in range(2):                                  # braking pass, twice round (closed lap)
        for i in range(n - 1, -1, -1):
            j = (i + 1) % n
            fy = mk[j] * q
            fb = min(math.sqrt(max(fmax2 - fy * fy, 0.0)), car.max_brake_force)
            q = min(V[i], q + 2 * ds / m * (fb + r1 * q + r0))
            V[i] = q

    def accel(i, q):
        v = math.sqrt(q)
        x = min(v / dv, len(env) - 2)
        jx = int(x)
        fe = env[jx] + (x - jx) * (env[jx + 1] - env[jx])
        fy = mk[i] * q
        return min(fe, math.sqrt(max(fmax2 - fy * fy, 0.0))) - (r1 * q + r0)

    i0 = int(np.argmin(V))
    q = V[i0]
    for step in range(n):                               # acceleration pass, once round
        i = (i0 + step) % n
        j = (i + 1) % n
        qm = min(q + ds / m * accel(i, q), q_cap)
        q = min(V[j], q + 2 * ds / m * accel(i, qm))
        V[j] = q
    v = np.sqrt(V)
    return float(np.sum(2 * ds / (v + np.roll(v, -1))))

