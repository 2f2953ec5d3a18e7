#!/usr/bin/env python3
"""Benchmark lapsim.solvers.qss._solver: one lap at 1 m resolution, and batches of 1,000 / 3,000 / 10,000 laps.

Uses the bundled EXAMPLE_TRACK (resampled to 1 m) and EXAMPLE_VEHICLE.  Batch samples vary
friction_coefficient, drag_coefficient and driveline_efficiency (the paper's Monte Carlo).

    PYTHONPATH=python python3 scripts/bench_qss.py [--repeat 5] [--effects] [--workers N]

"cold" is the first call in a fresh process state (work arrays not yet touched), "warm" the
best of the repeats.  Times are wall-clock seconds from time.perf_counter.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

import numpy as np  # noqa: E402

from lapsim import qss  # noqa: E402
from lapsim.model import EXAMPLE_TRACK, load_track  # noqa: E402
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle  # noqa: E402

EFFECTS = {
    "downforce": {"cl_a_m2": 0.8},
    "cornering_drag": {"cornering_stiffness_n_per_rad": 90000.0},
    "rotating_inertia": {"engine_inertia_kg_m2": 0.2, "wheel_inertia_kg_m2": 3.0},
    "wind": {"speed_m_s": 3.0, "direction_deg": 45.0},
    "traction_limit": {"cg_height_m": 0.45},
    "shift_time": {"shift_time_s": 0.1},
    "power_loss": {"torque_scale": 0.97},
}


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--effects", action="store_true", help="switch every effect except grade on")
    ap.add_argument("--workers", type=int, default=None, help="processes for the batches (default: auto)")
    args = ap.parse_args(argv)

    track = load_track(EXAMPLE_TRACK).resampled(1.0)
    car = load_vehicle(EXAMPLE_VEHICLE)
    if args.effects:
        car = car.with_params(effects=EFFECTS)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"track {track.name}: {track.length / 1000:.3f} km, {track.s.size} points, ds = {track.ds:.4f} m")
    print(f"vehicle {car.name}; effects: {', '.join(car.effects) or 'none'}; cpus available: {cpus}")

    lap = qss.solve_qss(track, car)
    print(f"lap time {lap.lap_time:.3f} s")
    single = timed(lambda: qss.qss_batch(track, car), max(20, 4 * args.repeat))
    table = timed(lambda: qss.solve_qss(track, car), max(20, 4 * args.repeat))
    print(f"single lap, qss_batch N=1:        best {min(single) * 1e3:6.2f} ms   median {np.median(single) * 1e3:6.2f} ms")
    print(f"single lap, solve_qss with table: best {min(table) * 1e3:6.2f} ms   median {np.median(table) * 1e3:6.2f} ms")

    rng = np.random.default_rng(2024)
    results = {}
    for n in (1000, 3000, 10000):
        params = {
            "friction_coefficient": rng.uniform(1.05, 1.35, n),
            "drag_coefficient": rng.uniform(0.30, 0.45, n),
            "driveline_efficiency": rng.uniform(0.72, 0.91, n),
        }
        qss.release_buffers()
        runs = timed(lambda: qss.qss_batch(track, car, params, workers=args.workers), args.repeat + 1)
        results[n] = runs
        print(f"batch N={n:6d}: cold {runs[0]:6.3f} s   warm best {min(runs[1:]):6.3f} s   "
              f"({min(runs[1:]) / n * 1e6:6.1f} us/lap)")
    base = min(results[1000][1:])
    print("scaling (warm, relative to N=1000): "
          + ", ".join(f"N={n}: x{min(r[1:]) / base:.2f}" for n, r in results.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
