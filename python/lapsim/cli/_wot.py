"""``lapsim wot``: a wide-open-throttle standing start through the FMU."""

from __future__ import annotations

import json

from lapsim.errors import LapsimError
from lapsim.units import KMH

from ._common import add_subcommand, console_of, vehicle_from_file

MAX_WOT_DURATION_S = 3600.0   # an hour at full throttle says nothing more than 90 s


def add_parser(commands) -> None:
    """The ``wot`` subcommand: its options, and :func:`run` to run it."""
    wot = add_subcommand(commands, "wot", "wide-open-throttle standing start through the FMU")
    wot.add_argument("--vehicle", default=None, help="vehicle TOML (default: the bundled touring car)")
    wot.add_argument("--fmu", default=None, help="FMU path (default fmu/LapSim_PointMassCar.fmu)")
    wot.add_argument("--duration", type=float, default=90.0, help="simulated time, s")
    wot.add_argument("--json", action="store_true", help="print a JSON object")
    wot.set_defaults(run=run)


def run(args) -> int:
    import math

    from lapsim.solvers.fmu import accelerate
    from lapsim.solvers.fmu import CarFmu
    from lapsim.model import EXAMPLE_VEHICLE

    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_WOT_DURATION_S):
        raise LapsimError(f"--duration must be more than 0 and at most {MAX_WOT_DURATION_S:g} s (got {args.duration})")
    vehicle = vehicle_from_file(args, args.vehicle or EXAMPLE_VEHICLE)
    console_of(args).flush()
    run = accelerate(CarFmu(args.fmu), vehicle, duration=args.duration)
    result = {
        "vehicle": vehicle.name,
        "time_0_100_kmh_s": run.time_to_speed(100 / KMH),
        "top_speed_kmh": run.top_speed * KMH,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        t100 = result["time_0_100_kmh_s"]
        print(f"vehicle: {vehicle.name}")
        print("time_0_100_kmh_s: " + (f"{t100:.2f}" if t100 is not None else "not reached"))
        print(f"top_speed_kmh: {result['top_speed_kmh']:.1f}")
    return 0
