"""``lapsim build-fmu``: compile the Modelica library to FMUs."""

from __future__ import annotations

from lapsim.errors import LapsimError

from ._common import add_subcommand, check_output_paths


def add_parser(commands) -> None:
    """The ``build-fmu`` subcommand: its options, and :func:`run` to run it."""
    build = add_subcommand(commands, "build-fmu",
                           "compile the Modelica library to FMUs (FMI 3.0 in fmu/, FMI 2.0 in fmu/fmi2/)")
    build.add_argument("--model", default="LapSim.Vehicles.PointMassCar", help="Modelica class to compile")
    build.add_argument("--out", default=None, help="one FMI 3.0 FMU at this path (default: both versions under fmu/)")
    build.add_argument("--all", action="store_true", help="build every model of the build table (lapsim.build.VARIANTS)")
    build.add_argument("--backend", default="auto", choices=["auto", "omc", "casadi"],
                       help="auto uses omc when it is on PATH, else pymoca + casadi")
    build.set_defaults(run=run)


def run(args) -> int:
    from lapsim.build import VARIANTS, main_build

    if args.all and args.out:
        raise LapsimError("--out names one FMU; it cannot be used with --all")
    check_output_paths({"--out": args.out}, {})
    for model in VARIANTS if args.all else [args.model]:
        main_build(model, args.out, args.backend)
    return 0
