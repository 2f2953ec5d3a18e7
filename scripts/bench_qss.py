#!/usr/bin/env python3
"""Scaling of lapsim.solvers.qss.qss_batch with N on the bundled circuit at 1 m (median and min-max).

Batch samples vary friction_coefficient, drag_coefficient and driveline_efficiency (the
paper's Monte Carlo); ``--effects`` switches every effect on (on the hilly variant of the
circuit, tests/qss_cases.py); ``--workers`` sets numba's threads (default: one per core).

    PYTHONPATH=python python3 scripts/bench_qss.py [--repeat 5] [--effects] [--workers N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

root = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(root / "python"))
sys.path.insert(0, str(root / "tests"))

import numpy as np  # noqa: E402

from lapsim.solvers.qss import qss_batch  # noqa: E402
from lapsim.model import EXAMPLE_TRACK, load_track  # noqa: E402
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle  # noqa: E402
from qss_cases import ALL_EFFECTS, hilly  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--effects", action="store_true", help="switch every effect on")
    ap.add_argument("--workers", type=int, default=None, help="numba threads (default: one per core)")
    args = ap.parse_args(argv)

    track = load_track(EXAMPLE_TRACK).resampled(1.0)
    car = load_vehicle(EXAMPLE_VEHICLE)
    if args.effects:
        track, car = hilly(track), car.with_params(effects=ALL_EFFECTS)
    print(f"{track.name}: {track.s.size} points; {os.cpu_count()} cores; load {os.getloadavg()[0]:.1f}; "
          f"effects: {', '.join(car.effects) or 'none'}")
    rng = np.random.default_rng(0)
    qss_batch(track, car, {"mass": np.full(100, car.mass)}, workers=args.workers)   # load the kernels
    for n in (1, 100, 1_000, 3_000, 10_000):
        params = {"drag_coefficient": rng.uniform(0.30, 0.44, n), "driveline_efficiency": rng.uniform(0.72, 0.91, n),
                  "friction_coefficient": rng.uniform(0.9, 1.6, n)}
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            qss_batch(track, car, params, workers=args.workers)
            times.append(time.perf_counter() - t0)
        t = np.array(times)
        print(f"N = {n:6d}: {np.median(t):8.4f} s ({t.min():.4f}-{t.max():.4f})   {np.median(t) / n * 1e6:8.1f} us a lap")
    return 0


if __name__ == "__main__":
    sys.exit(main())
