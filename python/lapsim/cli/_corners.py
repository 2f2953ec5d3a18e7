"""``lapsim corners``: the lap corner by corner, measured against simulated."""

from __future__ import annotations

import json
import sys

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_ds, check_output_paths, lap_choice, log_from_file, track_for,
                      vehicle_from_file, write_outputs)


def add_parser(commands) -> None:
    """The ``corners`` subcommand: its options, and :func:`run` to run it."""
    corners = add_subcommand(commands, "corners", "the lap corner by corner: braking point, entry, apex and exit "
                                                   "speed, segment time, measured against simulated")
    corners.add_argument("--log", required=True, action="append", help="logger export (repeat for several logs)")
    corners.add_argument("--vehicle", required=True, help="vehicle TOML")
    where = corners.add_mutually_exclusive_group()
    where.add_argument("--track", default=None, help="circuit file (default: the circuit from the fastest lap)")
    where.add_argument("--track-from-log", action="store_true", help="build the circuit from the log's GPS (default)")
    corners.add_argument("--lap", default="all", help="'all' (default), 'fastest' or a lap number")
    corners.add_argument("--names", default=None, help="TOML of corner names: 1 = \"T1\" ...")
    corners.add_argument("--min-drop", type=float, default=None, help="least speed drop of a corner, km/h (default 8)")
    corners.add_argument("--ds", type=float, default=1.0, help="grid step, m")
    corners.add_argument("--json", required=True, help="corner table JSON to write")
    corners.add_argument("--report", default=None, help="HTML report to write (figures embedded)")
    corners.add_argument("--csv", default=None, help="write every lap's corner table as CSV here")
    corners.add_argument("--map-plot", default=None, help="write the corner map as PNG here")
    corners.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    from lapsim.analysis import corner_map_figure, corner_report, corners_html, load_corner_names
    from lapsim.logs import select_lap, split_laps
    from lapsim.reporting import data_credit, figure_png
    from lapsim.solvers.qss import solve_qss

    check_ds(args.ds)
    which = lap_choice(args.lap, allow_all=True)
    check_output_paths({"--json": args.json, "--report": args.report, "--csv": args.csv, "--map-plot": args.map_plot},
                       {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track, "--names": args.names})
    names = load_corner_names(args.names) if args.names else {}
    laps = []
    for path in args.log:
        log = log_from_file(args, path)
        laps += split_laps(log) if which == "all" else [select_lap(log, which)]
    if not laps:
        raise LapsimError(f"{', '.join(map(str, args.log))}: no complete lap")
    reference = min(range(len(laps)), key=lambda i: laps[i].lap_time)
    vehicle = vehicle_from_file(args, args.vehicle)
    track, track_source = track_for(args, laps[reference])
    simulated = solve_qss(track, vehicle)
    report = corner_report(laps, simulated, track, reference=reference, ds=args.ds, names=names,
                           **({} if args.min_drop is None else {"min_drop_kmh": args.min_drop}))

    # everything is rendered before the first file is written: a failure writes nothing
    doc = report.to_json()
    doc["inputs"] = {"logs": [str(p) for p in args.log], "lap": args.lap, "vehicle": str(args.vehicle),
                     "track": track_source, "names": str(args.names) if args.names else None}
    json_text = json.dumps(doc, indent=2) + "\n"
    csv_text = report.csv_table().to_csv(index=False) if args.csv else None
    has_corners = len(report.reference_lap.zones) > 0
    if args.map_plot and not has_corners:
        raise LapsimError("--map-plot: the lap has no corner to draw")
    map_figure = corner_map_figure(report, track) if has_corners and (args.report or args.map_plot) else None
    page = None
    if args.report:
        title = f"Corners: {vehicle.name} against {', '.join(Path(p).name for p in args.log)}"
        page = corners_html(report, track, title=title, map_figure=map_figure, credit=data_credit(args.log[0]),
                            parameters={
            "logs": ", ".join(map(str, args.log)), "laps": args.lap, "vehicle file": str(args.vehicle),
            "track source": track_source, "grid step ds [m]": args.ds})
    png = figure_png(map_figure) if args.map_plot else None
    write_outputs([(args.csv, csv_text), (args.report, page), (args.map_plot, png), (args.json, json_text)])
    ref = report.reference_lap
    print(f"lap {ref.lap}: {len(ref.zones)} corners, measured {ref.lap_time_measured:.3f} s, "
          f"simulated {ref.lap_time_simulated:.3f} s")
    for row in ref.table.itertuples():
        label = f"{row.number}" + (f" {row.name}" if row.name else "")
        print(f"corner {label}: apex {row.apex_speed_measured_kmh:.1f} / {row.apex_speed_simulated_kmh:.1f} km/h, "
              f"time {row.time_measured_s:.3f} / {row.time_simulated_s:.3f} s, delta {row.time_delta_s:+.3f} s")
    if "best" in doc:
        print(f"theoretical best lap: {doc['best']['theoretical_best_lap_s']:.3f} s")
    for note in report.notes:
        print(f"note: {note}", file=sys.stderr)
    return 0
