"""QSS cases over every effect and kernel path (all effects, open and closed tracks, batches).

The compiled kernel reproduced the pure-Python/numpy kernels on these cases within 5.3e-6
(lap time) and 1.6e-7 (speed) before they were removed (commit "qss: one numba kernel ...",
tests/test_qss_kernel.py there); the second-order braking step changed the numbers since.
scripts/bench_lap uses ALL_EFFECTS and hilly().
"""

from __future__ import annotations

import math

import numpy as np

from lapsim.model import EXAMPLE_TRACK, Track, load_track
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle

EVERY = 7            # speed trace points kept in the reference
TRACES = 4           # speed traces kept per batch
RPM = math.pi / 30.0

ALL_EFFECTS = {
    "downforce": {"cl_a_m2": 1.2},
    "cornering_drag": {"cornering_stiffness_n_per_rad": 9.0e4},
    "grade": {"elevation_scale": 1.0},
    "traction_limit": {"cg_height_m": 0.45},
    "rotating_inertia": {"engine_inertia_kg_m2": 0.15, "wheel_inertia_kg_m2": 3.0},
    "wind": {"speed_m_s": 6.0, "direction_deg": 40.0},
    "shift_time": {"shift_time_s": 0.12},
    "power_loss": {"torque_scale": 0.93},
}


def hilly(track: Track) -> Track:
    """The bundled circuit with a closed 12 m elevation profile (for the grade effect)."""
    phase = 2 * np.pi * track.s / track.length
    elevation = 6.0 * np.sin(phase) + 2.0 * np.sin(3 * phase + 0.4)
    return Track(track.name + " (hilly)", track.s, track.curvature, elevation=elevation, x=track.x, y=track.y,
                 closed=track.closed)


def open_track() -> Track:
    s = np.arange(0.0, 1500.0, 1.0)
    kappa = np.where((s > 500) & (s < 560), 1 / 25.0, 0.0) + np.where((s > 900) & (s < 1100), -1 / 120.0, 0.0)
    elevation = 4.0 * np.sin(s / 200.0)
    return Track("open test track", s, kappa, elevation=elevation, closed=False)


def cases():
    """(name, track, vehicle, params or None, solve kwargs) for every case."""
    track = load_track(EXAMPLE_TRACK).resampled(1.0)
    hill = hilly(track)
    car = load_vehicle(EXAMPLE_VEHICLE)
    out = [("plain", track, car, None, {})]
    for effect, params in ALL_EFFECTS.items():
        out.append((f"effect {effect}", hill if effect == "grade" else track,
                    car.with_params(effects={effect: params}), None, {}))
    out.append(("all effects", hill, car.with_params(effects=ALL_EFFECTS), None, {}))
    out.append(("RWD all effects", hill, car.with_params(drive="RWD", effects=ALL_EFFECTS), None, {}))
    out.append(("lift", track, car.with_params(effects={"downforce": {"cl_a_m2": -0.6}}), None, {}))
    out.append(("shift at the rev limit", track, car.with_params(shift_speed=car.rev_limit), None, {}))
    out.append(("open standing start", open_track(), car.with_params(effects=ALL_EFFECTS), None, {}))
    out.append(("open flying", open_track(), car, None, {"v_start": 30.0, "v_end": 20.0}))
    out.append(("coarse grid 5 m", load_track(EXAMPLE_TRACK).resampled(5.0), car, None, {}))
    rng = np.random.default_rng(12)
    for n, label in ((20, "scalar batch"), (300, "vector batch")):
        params = {"drag_coefficient": rng.uniform(0.3, 0.45, n), "friction_coefficient": rng.uniform(0.9, 1.6, n),
                  "driveline_efficiency": rng.uniform(0.7, 0.9, n), "mass": rng.uniform(900, 1400, n)}
        out.append((label, track, car, params, {}))
        eff = dict(params, **{"downforce.cl_a_m2": rng.uniform(0, 2, n),
                              "wind.speed_m_s": rng.uniform(0, 8, n),
                              "rotating_inertia.engine_inertia_kg_m2": rng.uniform(0, 0.3, n),
                              "shift_time.shift_time_s": rng.uniform(0, 0.2, n),
                              "power_loss.torque_scale": rng.uniform(0.85, 1.0, n)})
        out.append((label + " with effects", hill, car.with_params(effects=ALL_EFFECTS), eff, {}))
    revs = {"rev_limit": rng.uniform(7300, 8000, 40) * RPM, "friction_coefficient": rng.uniform(1.0, 1.4, 40)}
    out.append(("many rev limits", track, car, revs, {}))
    return out
