"""An independent synthetic circuit and logger for the GPS tests (no lapsim code is used here).

The circuit is built from straights, clothoid transitions and circular arcs; its first half
turns by exactly pi and the second half is the first rotated by 180 degrees, so the lap closes
by construction and its exact length and apex radii are known in closed form.  Positions come
from a fine cumulative Simpson integration of the heading (error far below a millimetre).  The
car follows a speed profile made here (lateral-grip limit with constant acceleration and
braking), the logger samples GPS at its own rate (held between fixes, as cheap loggers write
it) and the other channels at the logger rate, and the file is written as an AiM CSV by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_simpson

# (kind, length [m], curvature at the end [1/m]) for half a lap; clothoids ramp linearly.
R_HAIRPIN, R_CHICANE, R_SWEEPER = 22.0, 35.0, 140.0
_CHICANE_TURN = 0.6  # rad each way


def _half_lap():
    pieces = []

    def corner(radius, turn, sign, clothoid):
        k = sign / radius
        # a clothoid of length c from 0 to k turns by k c / 2; two of them plus the arc give `turn`
        arc = (turn - abs(k) * clothoid) / abs(k)
        assert arc > 0
        pieces.extend([("clothoid", clothoid, k), ("arc", arc, k), ("clothoid", clothoid, 0.0)])

    pieces.append(("straight", 420.0, 0.0))
    corner(R_HAIRPIN, math.radians(120.0), +1, 18.0)
    pieces.append(("straight", 260.0, 0.0))
    corner(R_CHICANE, _CHICANE_TURN, -1, 12.0)          # chicane: right then left, no net turn
    pieces.append(("straight", 25.0, 0.0))
    corner(R_CHICANE, _CHICANE_TURN, +1, 12.0)
    pieces.append(("straight", 180.0, 0.0))
    corner(R_SWEEPER, math.radians(60.0), +1, 40.0)      # 120 + 60 = 180 degrees per half lap
    pieces.append(("straight", 150.0, 0.0))
    return pieces


@dataclass
class Circuit:
    s: np.ndarray        # m, fine grid over one lap (0 .. length, end included)
    x: np.ndarray
    y: np.ndarray
    curvature: np.ndarray
    length: float        # m, exact
    apexes: list         # (s of the apex middle [m], radius [m], sign)


def make_circuit(step: float = 0.05) -> Circuit:
    half = _half_lap()
    lengths = np.array([p[1] for p in half])
    half_length = float(lengths.sum())
    length = 2.0 * half_length
    n = int(round(length / step))
    s = np.linspace(0.0, length, n + 1)
    starts = np.concatenate([[0.0], np.cumsum(lengths)])

    def kappa_half(u):
        out = np.zeros_like(u)
        k_prev = 0.0
        for (kind, seg, k_end), a in zip(half, starts[:-1]):
            inside = (u >= a) & (u < a + seg)
            if kind == "clothoid":
                out[inside] = k_prev + (k_end - k_prev) * (u[inside] - a) / seg
            else:
                out[inside] = k_end
            k_prev = k_end
        return out

    curvature = kappa_half(np.mod(s, half_length))
    heading = cumulative_simpson(curvature, x=s, initial=0.0)
    x = cumulative_simpson(np.cos(heading), x=s, initial=0.0)
    y = cumulative_simpson(np.sin(heading), x=s, initial=0.0)
    apexes = []
    for (kind, seg, k), a in zip(half, starts[:-1]):
        if kind == "arc":
            for offset in (0.0, half_length):
                apexes.append((a + offset + seg / 2.0, 1.0 / abs(k), math.copysign(1.0, k)))
    return Circuit(s, x, y, curvature, length, sorted(apexes))


def speed_profile(circuit: Circuit, a_lat=11.0, a_accel=4.0, a_brake=9.0, v_max=62.0) -> np.ndarray:
    """Grip-limited speed with constant acceleration and braking, periodic over the lap."""
    with np.errstate(divide="ignore"):
        v = np.minimum(v_max, np.sqrt(a_lat / np.abs(circuit.curvature)))
    ds = np.diff(circuit.s)
    for _ in range(2):  # twice round so that the lap start is periodic
        for i in range(1, v.size):
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * a_accel * ds[i - 1]))
        v[0] = v[-1] = min(v[0], v[-1])
        for i in range(v.size - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * a_brake * ds[i]))
        v[-1] = v[0] = min(v[0], v[-1])
    return v


def lap_time(circuit: Circuit, v: np.ndarray) -> float:
    return float(cumulative_simpson(1.0 / v, x=circuit.s, initial=0.0)[-1])


def gauss_markov(rng, sigma, n, rate_hz, tau_s):
    phi = math.exp(-1.0 / (rate_hz * tau_s))
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    kicks = rng.normal(0.0, sigma * math.sqrt(1 - phi * phi), n)
    for k in range(1, n):
        out[k] = phi * out[k - 1] + kicks[k]
    return out


def write_log(path, circuit: Circuit, *, laps=3, gps_hz=20.0, logger_hz=20.0, white_m=0.0,
              markov_m=0.0, markov_tau_s=3.0, speed_noise_kmh=0.2, speed_scale=1.0, accel_noise_g=0.02,
              seed=0, lat0=35.37, lon0=138.93, gps_all_zero=False, jump_m=0.0, lat_acc=True, speed_offset_kmh=0.0, lat_acc_sign=1.0):
    """Drive ``laps`` laps and write an AiM CSV; returns (lap time [s], speed profile)."""
    rng = np.random.default_rng(seed)
    v = speed_profile(circuit)
    t_of_s = cumulative_simpson(1.0 / v, x=circuit.s, initial=0.0)
    t_lap = float(t_of_s[-1])
    lead = 3.0
    total = laps * t_lap + 2 * lead
    t = np.arange(0.0, total, 1.0 / logger_hz)

    def lap_s(times):
        u = np.mod(times - lead, t_lap)
        return np.interp(u, t_of_s, circuit.s)

    s_log = lap_s(t)
    speed = np.interp(s_log, circuit.s, v)
    a_y = speed ** 2 * np.interp(s_log, circuit.s, circuit.curvature)
    # GPS fixes at gps_hz, held until the next fix (the logger writes the last fix it has)
    t_fix = np.arange(0.0, total, 1.0 / gps_hz)
    s_fix = lap_s(t_fix)
    east = np.interp(s_fix, circuit.s, circuit.x)
    north = np.interp(s_fix, circuit.s, circuit.y)
    east = east + rng.normal(0.0, white_m, t_fix.size) + gauss_markov(rng, markov_m, t_fix.size, gps_hz, markov_tau_s)
    north = north + rng.normal(0.0, white_m, t_fix.size) + gauss_markov(rng, markov_m, t_fix.size, gps_hz, markov_tau_s)
    if jump_m:
        k = t_fix.size // 2
        east[k:k + 3] += jump_m
    held = np.clip(np.searchsorted(t_fix, t + 1e-9, side="right") - 1, 0, t_fix.size - 1)
    east, north = east[held], north[held]
    # spherical-earth inverse of a local east/north plane (WGS-84 radii at lat0)
    a, e2 = 6378137.0, 6.69437999014e-3
    w = 1.0 - e2 * math.sin(math.radians(lat0)) ** 2
    meridian, prime = a * (1 - e2) / w ** 1.5, a / math.sqrt(w)
    lat = lat0 + np.degrees(north / meridian)
    lon = lon0 + np.degrees(east / (prime * math.cos(math.radians(lat0))))
    if gps_all_zero:
        lat = np.zeros_like(lat)
        lon = np.zeros_like(lon)
    speed_logged = speed * speed_scale + speed_offset_kmh / 3.6 + rng.normal(0.0, speed_noise_kmh / 3.6, t.size)
    lat_acc_g = lat_acc_sign * a_y / 9.80665 + rng.normal(0.0, accel_noise_g, t.size)
    markers = [lead + k * t_lap for k in range(laps + 1)]
    rows = [
        '"Format","AiM CSV File"', '"Session","independent test circuit"', '"Vehicle","test"',
        f'"Sample Rate","{logger_hz:g}"', f'"Duration","{total:.3f}"',
        '"Beacon Markers",' + ",".join(f'"{m:.3f}"' for m in markers), "",
        '"Time","GPS Speed","GPS LatAcc","GPS Latitude","GPS Longitude"',
        '"s","km/h","g","deg","deg"', "",
    ]
    for i in range(t.size):
        # AiM logs lateral acceleration positive to the right
        rows.append(f'"{t[i]:.3f}","{speed_logged[i] * 3.6:.4f}","{-lat_acc_g[i]:.4f}",'
                    f'"{lat[i]:.8f}","{lon[i]:.8f}"')
    if not lat_acc:  # a GPS-only logger
        rows = [row.replace(',"GPS LatAcc"', "").replace(',"g"', "") if k < 10 else
                ",".join(row.split(",")[:2] + row.split(",")[3:]) for k, row in enumerate(rows)]
    with open(path, "w", encoding="utf-8", newline="") as handle:
        handle.write("\n".join(rows) + "\n")
    return t_lap, v
