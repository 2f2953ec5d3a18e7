"""The ``lapsim`` command line. Every subcommand is a thin wrapper over one library call.

Errors that are the user's (bad files, bad parameters, a missing FMU) print one line on
stderr and exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

from .errors import LapsimError


def _cmd_build_fmu(args) -> int:
    from .build import VARIANTS, main_build

    if args.all and args.out:
        raise LapsimError("--out names one FMU; it cannot be used with --all")
    for model in VARIANTS if args.all else [args.model]:
        main_build(model, args.out, args.backend)
    return 0


def _cmd_wot(args) -> int:
    from .driver import accelerate
    from .fmu import CarFmu
    from .vehicle import EXAMPLE_VEHICLE, load_vehicle

    vehicle = load_vehicle(args.vehicle or EXAMPLE_VEHICLE)
    run = accelerate(CarFmu(args.fmu), vehicle, duration=args.duration)
    result = {
        "vehicle": vehicle.name,
        "time_0_100_kmh_s": run.time_to_speed(100 / 3.6),
        "top_speed_kmh": run.top_speed * 3.6,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        t100 = result["time_0_100_kmh_s"]
        print(f"vehicle: {vehicle.name}")
        print("time_0_100_kmh_s: " + (f"{t100:.2f}" if t100 is not None else "not reached"))
        print(f"top_speed_kmh: {result['top_speed_kmh']:.1f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lapsim", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    build = commands.add_parser("build-fmu", help="compile the Modelica library to fmu/LapSim_PointMassCar.fmu")
    build.add_argument("--model", default="LapSim.Vehicles.PointMassCar", help="Modelica class to compile")
    build.add_argument("--out", default=None, help="FMU path (default fmu/<identifier>.fmu)")
    build.add_argument("--all", action="store_true", help="build every vehicle variant (PointMassCar, ExtendedCar)")
    build.add_argument("--backend", default="auto", choices=["auto", "omc", "casadi"],
                       help="auto uses omc when it is on PATH, else pymoca + casadi")
    build.set_defaults(run=_cmd_build_fmu)

    wot = commands.add_parser("wot", help="wide-open-throttle standing start through the FMU")
    wot.add_argument("--vehicle", default=None, help="vehicle TOML (default: the bundled touring car)")
    wot.add_argument("--fmu", default=None, help="FMU path (default fmu/LapSim_PointMassCar.fmu)")
    wot.add_argument("--duration", type=float, default=90.0, help="simulated time, s")
    wot.add_argument("--json", action="store_true", help="print a JSON object")
    wot.set_defaults(run=_cmd_wot)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            return args.run(args)
    except LapsimError as error:
        print(f"lapsim {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lapsim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
