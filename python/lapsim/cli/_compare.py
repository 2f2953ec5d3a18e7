"""``lapsim compare``: simulate a logged lap and compare it with the log."""

from __future__ import annotations

import json

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_ds, check_output_paths, circuit_notes, console_of, lap_choice,
                      lap_from_log, log_from_file, track_for, vehicle_from_file, write_outputs)


def add_parser(commands) -> None:
    """The ``compare`` subcommand: its options, and :func:`run` to run it."""
    compare = add_subcommand(commands, "compare", "simulate a logged lap and compare: metrics, HTML report")
    compare.add_argument("--log", required=True, help="logger export (AiM / MoTeC / plain CSV)")
    compare.add_argument("--vehicle", required=True, help="vehicle TOML")
    where = compare.add_mutually_exclusive_group()
    where.add_argument("--track", default=None, help="circuit CSV (default: the circuit from the log)")
    where.add_argument("--track-from-log", action="store_true", help="build the circuit from the log's GPS (default)")
    compare.add_argument("--lap", default="fastest", help="'fastest' or a lap number (default fastest)")
    compare.add_argument("--method", default="qss", choices=["qss", "fmu"], help="simulation method")
    compare.add_argument("--ds", type=float, default=1.0, help="grid step, m")
    compare.add_argument("--sectors", default="3",
                         help="number of sectors, or boundaries in m separated by commas: 1500,3000 (one: 1500,)")
    compare.add_argument("--report", required=True, help="HTML report to write (figures embedded)")
    compare.add_argument("--json", default=None, help="write the metrics as JSON here")
    compare.add_argument("--speed-plot", default=None, help="write the speed-trace figure as PNG here")
    compare.add_argument("--credit", default=None, help="data credit line (default: from SOURCE.md beside the log)")
    compare.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    from lapsim.analysis import compare_lap
    from lapsim.reporting import compare_report_html, data_credit, figure_png, speed_trace_figure

    check_ds(args.ds)
    which = lap_choice(args.lap)
    try:
        sectors = ([float(b) for b in args.sectors.split(",") if b.strip()] if "," in args.sectors
                   else int(args.sectors))
    except ValueError:
        raise LapsimError(f"--sectors must be a count or comma-separated boundaries in m "
                          f"(got {args.sectors!r})") from None
    check_output_paths({"--report": args.report, "--json": args.json, "--speed-plot": args.speed_plot},
                       {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track})

    log = log_from_file(args, args.log)
    lap = lap_from_log(args, log, which, args.log)
    vehicle = vehicle_from_file(args, args.vehicle)
    track, track_source = track_for(args, lap)
    circuit_notes(args, lap, track)
    if args.method == "fmu":
        try:
            from lapsim.solvers.fmu import drive_lap
        except ImportError:
            raise LapsimError("--method fmu needs lapsim.solvers.fmu.drive_lap, which this installation does not "
                              "have yet; use --method qss") from None
        console_of(args).flush()
        simulated = drive_lap(track, vehicle)
    else:
        from lapsim.solvers.qss import solve_qss

        simulated = solve_qss(track, vehicle)
    comparison = compare_lap(lap, simulated, sectors=sectors, ds=args.ds, track_length=track.length)
    metrics = comparison.metrics
    console_of(args).warn_all(comparison.notes)

    # everything is rendered before the first file is written: a failure writes nothing
    meta = log.metadata
    described = ", ".join(str(meta[k]) for k in ("venue", "session", "vehicle", "date") if meta.get(k))
    source = f"{Path(args.log).name}" + (f" ({described})" if described else "") + f", lap {lap.number}"
    parameters = {"log": str(args.log), "lap": f"{lap.number} ({args.lap})", "vehicle file": str(args.vehicle),
                  "track source": track_source, "method": args.method, "grid step ds [m]": args.ds,
                  "sectors": args.sectors}
    report_text = compare_report_html(comparison, lap, track, vehicle, source=source,
                                      credit=args.credit or data_credit(args.log), parameters=parameters,
                                      notes=console_of(args).said)
    json_text = json.dumps(metrics, indent=2) + "\n" if args.json else None
    png = figure_png(speed_trace_figure(comparison)) if args.speed_plot else None

    write_outputs([(args.report, report_text), (args.json, json_text), (args.speed_plot, png)])
    for key in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh"):
        print(f"{key}: {metrics[key]:.3f}")
    return 0
