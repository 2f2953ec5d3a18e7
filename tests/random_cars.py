"""Seeded random cars and circuits for the QSS-against-FMU property checks.

Used by tests/test_random_cars.py (a handful of cases) and scripts/check_random_cars (many).
The cars span 4 to 6 gears with first gear topping out between 50 and 70 km/h, shift speeds
at, just under and well under the rev limit, FWD/RWD/AWD (with the traction-limit effect on
the two-wheel drives) and 400 to 1800 kg; the circuits are straights, sweepers and 12 to 20 m
hairpins joined by short curvature ramps.
"""

from __future__ import annotations

import math

import numpy as np

from lapsim.model import Track
from lapsim.model import Chassis, Vehicle

RPM = math.pi / 30.0
SHIFT_CASES = ("at", "just under", "well under")


def random_car(seed: int, shift_case: str | None = None) -> Vehicle:
    """One plausible random car; ``shift_case`` picks where shift_rpm sits (default: by seed)."""
    rng = np.random.default_rng(seed)
    n_gears = int(rng.integers(4, 7))
    mass = float(rng.uniform(400.0, 1800.0))
    rev_rpm = float(rng.uniform(6000.0, 9500.0))
    case = shift_case or SHIFT_CASES[seed % 3]
    shift_rpm = {"at": rev_rpm, "just under": rev_rpm - float(rng.uniform(1.0, 40.0)),
                 "well under": rev_rpm - float(rng.uniform(400.0, 1200.0))}[case]
    radius = float(rng.uniform(0.26, 0.33))
    final = float(rng.uniform(3.0, 4.8))
    v_first = float(rng.uniform(50.0, 70.0)) / 3.6            # first gear at the rev limit
    v_top = float(rng.uniform(170.0, 260.0)) / 3.6            # top gear at the rev limit
    first = rev_rpm * RPM * radius / (v_first * final)
    top = rev_rpm * RPM * radius / (v_top * final)
    gears = first * (top / first) ** (np.arange(n_gears) / (n_gears - 1))
    # torque: a hump peaking at 55-80 % of the rev limit; specific power 80-350 kW/t
    speeds = np.linspace(1000.0, rev_rpm, 12)
    peak_at = float(rng.uniform(0.55, 0.8)) * rev_rpm
    shape = 0.7 + 0.3 * np.exp(-((speeds - peak_at) / (0.45 * rev_rpm)) ** 2)
    power = float(rng.uniform(80.0, 350.0)) * mass             # W at the peak-power point
    torque = shape * power / (peak_at * RPM) * 1.1
    mu = float(rng.uniform(1.0, 1.6))
    drive = ("FWD", "RWD", "AWD")[int(rng.integers(0, 3))]
    chassis = Chassis(cg_height=float(rng.uniform(0.25, 0.55)), wheelbase=float(rng.uniform(2.2, 2.9)),
                      front_weight_fraction=float(rng.uniform(0.4, 0.62)))
    effects = {} if drive == "AWD" else {"traction_limit": {"cg_height_m": chassis.cg_height}}
    return Vehicle(
        name=f"random car {seed} ({n_gears} gears, {drive}, shift {case} the limit)",
        mass=mass, drive=drive, drag_coefficient=float(rng.uniform(0.3, 0.9)),
        frontal_area=float(rng.uniform(1.0, 2.2)), air_density=1.2, friction_coefficient=mu,
        wheel_radius=radius, rolling_resistance_u0=0.015, rolling_resistance_u1=7e-6,
        driveline_efficiency=float(rng.uniform(0.8, 0.92)), final_drive_ratio=final,
        gear_ratios=tuple(float(g) for g in gears), engine_speed_table=tuple(speeds * RPM),
        engine_torque_table=tuple(float(t) for t in torque), rev_limit=rev_rpm * RPM,
        shift_speed=shift_rpm * RPM, max_brake_force=float(rng.uniform(1.05, 1.5)) * mu * mass * 9.81,
        chassis=chassis, effects=effects,
    )


def random_circuit(seed: int, ds: float = 1.0) -> Track:
    """A closed random circuit of straights, sweepers and at least two 12-20 m hairpins."""
    rng = np.random.default_rng(10_000 + seed)
    pieces = []                                   # (length, curvature)
    n_corners = int(rng.integers(5, 9))
    hairpins = set(rng.choice(n_corners, size=2, replace=False).tolist())
    for k in range(n_corners):
        pieces.append((float(rng.uniform(120.0, 600.0)), 0.0))
        if k in hairpins:
            radius, angle = float(rng.uniform(12.0, 20.0)), float(rng.uniform(150.0, 185.0))
        else:
            radius, angle = float(rng.uniform(30.0, 200.0)), float(rng.uniform(30.0, 110.0))
        side = 1.0 if rng.random() < 0.7 else -1.0
        pieces.append((radius * math.radians(angle), side / radius))
    length = sum(p[0] for p in pieces)
    n = int(round(length / ds))
    s = np.arange(n) * ds
    kappa = np.zeros(n)
    edge = 0.0
    for piece_length, curvature in pieces:
        kappa[(s >= edge) & (s < edge + piece_length)] = curvature
        edge += piece_length
    # 8 m curvature ramps (a moving average), as a road's transition curves
    width = max(1, int(round(8.0 / ds)))
    padded = np.concatenate([kappa[-width:], kappa, kappa[:width]])
    kappa = np.convolve(padded, np.ones(width) / width, mode="same")[width:-width]
    return Track(f"random circuit {seed}", s, kappa, closed=True)
