"""``lapsim diagnose``: what the model gets wrong on a log, its cause and the gain of fitting it."""

from __future__ import annotations

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_gaps, check_output_paths, circuit_notes, console_of, file_name,
                      log_from_file, progress_printer, refuse_empty, required_channels, track_for,
                      vehicle_from_file, vehicle_text, write_outputs)


def add_parser(commands) -> None:
    """The ``diagnose`` subcommand: its options, and :func:`run` to run it."""
    diag = add_subcommand(commands, "diagnose", "find what the model gets wrong, name the cause, measure the gain")
    diag.add_argument("--log", required=True, help="logger export with one or more laps")
    diag.add_argument("--vehicle", required=True, help="vehicle TOML (the base model)")
    diag_where = diag.add_mutually_exclusive_group()
    diag_where.add_argument("--track", default=None, help="circuit file (default: from the log's GPS)")
    diag_where.add_argument("--track-from-log", action="store_true",
                            help="build the circuit from the log's GPS (default)")
    diag.add_argument("--holdout-log", default=None, help="held-out laps from another log of the same circuit")
    diag.add_argument("--json", required=True, help="diagnosis JSON to write")
    diag.add_argument("--report", default=None, help="HTML report to write")
    diag.add_argument("--out", default=None, help="extended vehicle TOML (default: next to --json)")
    diag.add_argument("--fmu-out", default=None, help="FMU variant with the fitted effect (default: next to --json)")
    diag.add_argument("--gps-smoothing", type=float, default=None, help="GPS line smoothing, m RMS (track from the log)")
    diag.add_argument("--no-fmu-check", action="store_true", help="skip the FMU driver lap before/after")
    diag.add_argument("--figure", default=None, help="write the candidates figure as PNG")
    diag.add_argument("--quiet", action="store_true", help="no progress messages")
    diag.add_argument("--allow-gaps", action="store_true",
                      help="use laps with gaps of more than 2 s in the speed (left out of the fit)")
    diag.set_defaults(run=run)


def run(args) -> int:
    import json as json_module
    import tempfile
    from pathlib import Path

    from lapsim.calibrate import laps_on_grid, diagnose, diagnosis_html, track_with_log_elevation
    from lapsim.logs import split_laps

    refuse_empty(args, "--json", "--out", "--fmu-out")
    json_path = Path(args.json)
    vehicle_out = Path(args.out) if args.out else json_path.with_suffix(".vehicle.toml")
    fmu_out = Path(args.fmu_out) if args.fmu_out else json_path.with_suffix(".fmu")
    check_output_paths({"--json": json_path, "--report": args.report, "--out": vehicle_out,
                    "--fmu-out": None if args.no_fmu_check else fmu_out, "--figure": args.figure},
                       {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track,
                    "--holdout-log": args.holdout_log})
    vehicle = vehicle_from_file(args, args.vehicle)
    laps = split_laps(log_from_file(args, args.log))
    if not laps:
        raise LapsimError(f"{args.log}: no complete lap in the log")
    holdout = split_laps(log_from_file(args, args.holdout_log)) if args.holdout_log else None
    for lap in laps + (holdout or []):
        console_of(args).warn_all(lap.warnings, f"{file_name(lap.source)}: ")
    fastest = min(laps, key=lambda lap: lap.lap_time)
    track, track_source = track_for(args, fastest, gps_smoothing_m=args.gps_smoothing)
    for lap in laps + (holdout or []):
        check_gaps(args, lap, lap.source, required_channels(track_source), refuse=True)
    circuit_notes(args, fastest, track)
    track = track_with_log_elevation(track, fastest)
    say = progress_printer(args, "diagnose", quiet=args.quiet)
    # the variant FMU is built in a scratch folder and written with the other outputs at the end
    scratch = tempfile.TemporaryDirectory(prefix="lapsim-diagnose-")
    with scratch:
        result = diagnose(track, vehicle, laps, holdout, fmu_check=not args.no_fmu_check,
                          variant_fmu=Path(scratch.name) / fmu_out.name, progress=say,
                          circuit_from_log=track_source.startswith("from the log"))
        fmu_bytes = result.variant_fmu.read_bytes() if result.variant_fmu else None
    if fmu_bytes is not None:
        result.variant_fmu = fmu_out
    summary = result.to_json()
    summary["vehicle_file"] = str(vehicle_out)
    page = diagnosis_html(result, track, laps_on_grid([fastest], track)[0], f"Diagnosis: {Path(args.log).name}",
                          notes=console_of(args).said) if args.report else None
    figure = None
    if args.figure:
        from lapsim.calibrate import candidates_figure
        from lapsim.reporting import figure_png

        figure = figure_png(candidates_figure(result))
    write_outputs([(vehicle_out, vehicle_text(result.extended_vehicle)),
                    (json_path, json_module.dumps(summary, indent=2, default=float)),
                    (args.report, page), (args.figure, figure), (fmu_out, fmu_bytes)])
    for key in ("cause", "parameter", "value", "uncertainty", "rmse_before_kmh", "rmse_after_kmh",
                "lap_time_error_before_pct", "lap_time_error_after_pct"):
        value = summary[key]
        if isinstance(value, list):
            value = ", ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in value)
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    if "error" in summary["fmu_check"]:
        console_of(args).warn(summary["fmu_check"]["error"])
    for step in summary["steps"]:
        print(f"step {step['step']}: {step['effect']} gain {step['gain']:.3f} (threshold {step['threshold']:.3f}) "
              f"held-out RMSE {step['holdout_rmse_before_kmh']:.3f} -> {step['holdout_rmse_after_kmh']:.3f} km/h"
              + ("" if step["taken"] else " not taken"))
    return 0
