"""``lapsim lap``: one lap of a circuit, quasi-steady or the driver lapping the FMU."""

from __future__ import annotations

import json

from lapsim.units import KMH

from ._common import add_subcommand, check_output_paths, console_of, vehicle_from_file, write_outputs


def add_parser(commands) -> None:
    """The ``lap`` subcommand: its options, and :func:`run` to run it."""
    lap = add_subcommand(commands, "lap", "simulate one lap: quasi-steady solver or the driver lapping the FMU")
    lap.add_argument("--track", required=True, help="segments CSV (type,length_m,radius_m) or XY CSV (x_m,y_m)")
    lap.add_argument("--vehicle", required=True, help="vehicle TOML")
    lap.add_argument("--method", default="qss", choices=["qss", "fmu"], help="qss (milliseconds) or fmu (driver in closed loop)")
    lap.add_argument("--fmu", default=None, help="FMU path for --method fmu (default: the bundled build)")
    lap.add_argument("--out", default=None, help="write the lap table as CSV")
    lap.add_argument("--plot", default=None, help="write the speed trace and G-G diagram as PNG")
    lap.add_argument("--json", action="store_true", help="print a JSON object")
    lap.set_defaults(run=run)


def run(args) -> int:
    from lapsim.model import load_track

    check_output_paths({"--out": args.out, "--plot": args.plot},
                       {"--track": args.track, "--vehicle": args.vehicle, "--fmu": args.fmu})
    track = load_track(args.track)
    vehicle = vehicle_from_file(args, args.vehicle)
    if args.method == "qss":
        from lapsim.solvers.qss import solve_qss

        result = solve_qss(track, vehicle)
    else:
        from lapsim.solvers.fmu import drive_lap
        from lapsim.solvers.fmu import CarFmu

        console_of(args).flush()
        result = drive_lap(track, vehicle, CarFmu(args.fmu) if args.fmu else None)
    plot = None
    if args.plot:
        from lapsim.reporting import lap_figure
        from lapsim.reporting import figure_png

        plot = figure_png(lap_figure([result], f"{vehicle.name} on {track.name or args.track}"))
    write_outputs([(args.out, result.table.to_csv(index=False) if args.out else None), (args.plot, plot)])
    table = result.table
    summary = {
        "lap_time_s": result.lap_time,
        "method": result.method,
        "track_length_m": track.length,
        "top_speed_kmh": float(table["v"].max() * KMH),
        "min_speed_kmh": float(table["v"].min() * KMH),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"lap_time_s: {result.lap_time:.3f}")
        print(f"method: {result.method}")
        print(f"top_speed_kmh: {summary['top_speed_kmh']:.1f}")
        print(f"min_speed_kmh: {summary['min_speed_kmh']:.1f}")
    return 0
