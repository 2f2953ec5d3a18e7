"""``lapsim identify``: a vehicle file from a log."""

from __future__ import annotations

import json

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_output_paths, lap_choice, log_from_file, vehicle_from_file,
                      vehicle_text, write_outputs)


def add_parser(commands) -> None:
    """The ``identify`` subcommand: its options, and :func:`run` to run it."""
    ident = add_subcommand(commands, "identify", "make a vehicle file from a log: gears, torque curve, drag, "
                                                 "rolling resistance, grip, brakes, with sources and uncertainties")
    ident.add_argument("--log", required=True, help="logger export (AiM / MoTeC / plain CSV)")
    ident.add_argument("--mass-kg", required=True, type=float, help="vehicle mass with the driver, kg")
    ident.add_argument("--drive", default=None, choices=["FWD", "RWD", "AWD"], help="driven axle (default: the base's)")
    ident.add_argument("--base", default=None,
                       help="vehicle TOML for what the log cannot give (default: the bundled touring car)")
    ident.add_argument("--lap", default="all", help="'all' (the whole log, default), 'fastest' or a lap number")
    ident.add_argument("--final-drive", type=float, default=None,
                       help="final drive ratio, to split the overall ratios (default: the base's)")
    ident.add_argument("--out", required=True, help="identified vehicle TOML to write")
    ident.add_argument("--report", default=None, help="write an HTML report here (figures embedded)")
    ident.add_argument("--json", default=None, help="write every value, its source and uncertainty as JSON here")
    ident.set_defaults(run=run)


def run(args) -> int:
    import math

    from lapsim.identify import identify_log
    from lapsim.identify import identification_report_html
    from lapsim.reporting import data_credit

    which = lap_choice(args.lap, allow_all=True)
    if not math.isfinite(args.mass_kg):
        raise LapsimError(f"--mass-kg must be a finite number of kg (got {args.mass_kg})")
    check_output_paths({"--out": args.out, "--report": args.report, "--json": args.json},
                       {"--log": args.log, "--base": args.base})
    base = vehicle_from_file(args, args.base) if args.base else None
    result = identify_log(log_from_file(args, args.log), args.mass_kg, drive=args.drive, base=base, lap=which,
                          final_drive=args.final_drive)
    # everything is rendered before the first file is written: a failure writes nothing
    parameters = {"log": str(args.log), "data": result.data_label, "mass [kg]": args.mass_kg,
                  "drive": args.drive or "from the base", "base": str(args.base) if args.base else "bundled default",
                  "final drive": args.final_drive if args.final_drive is not None else "from the base"}
    report_text = (identification_report_html(result, credit=data_credit(args.log), parameters=parameters)
                   if args.report else None)
    json_text = json.dumps(result.to_dict(), indent=2) + "\n" if args.json else None
    write_outputs([(args.out, vehicle_text(result.vehicle)), (args.report, report_text), (args.json, json_text)])
    print(f"wrote {args.out}: {result.vehicle.name}")
    for key, e in result.values.items():
        value = e.value if not isinstance(e.value, float) else f"{e.value:.5g}"
        if isinstance(e.value, list):
            value = "[" + ", ".join(f"{x:.4g}" for x in e.value) + "]"
        unc = f" +- {e.uncertainty:.3g}" if isinstance(e.uncertainty, float) else ""
        print(f"{key}: {value}{unc} {e.unit} ({e.source})".replace("  (", " ("))
    for key, why in result.not_identified.items():
        print(f"not identified: {key}: {why}")
    return 0
