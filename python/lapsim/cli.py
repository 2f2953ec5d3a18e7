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


def _cmd_compare(args) -> int:
    import math
    from pathlib import Path

    from ._io import atomic_write_bytes, atomic_write_text
    from .compare import compare_lap
    from .logdata import read_log, select_lap, track_from_log
    from .report import compare_report_html, data_credit, figure_png, speed_trace_figure
    from .track import load_track
    from .vehicle import load_vehicle

    if not (math.isfinite(args.ds) and args.ds > 0):
        raise LapsimError(f"--ds must be a positive number of metres (got {args.ds})")
    lap_arg = args.lap.strip().lower()
    if lap_arg == "fastest":
        which = "fastest"
    else:
        try:
            which = int(lap_arg)
        except ValueError:
            raise LapsimError(f"--lap must be 'fastest' or a lap number (got {args.lap!r})") from None
    try:
        sectors = ([float(b) for b in args.sectors.split(",") if b.strip()] if "," in args.sectors
                   else int(args.sectors))
    except ValueError:
        raise LapsimError(f"--sectors must be a count or comma-separated boundaries in m "
                          f"(got {args.sectors!r})") from None
    outputs = [Path(p).resolve() for p in (args.report, args.json, args.speed_plot) if p]
    if len(set(outputs)) < len(outputs):
        raise LapsimError("--report, --json and --speed-plot must be different files")

    log = read_log(args.log)
    lap = select_lap(log, which)
    vehicle = load_vehicle(args.vehicle)
    if args.track:
        track = load_track(args.track).resampled(args.ds)
        track_source = str(args.track)
    else:
        track = track_from_log(lap, ds=args.ds)
        track_source = "from the log (GPS path of the lap)"
    if args.method == "fmu":
        try:
            from .driver import drive_lap
        except ImportError:
            raise LapsimError("--method fmu needs lapsim.driver.drive_lap, which this installation does not "
                              "have yet; use --method qss") from None
        simulated = drive_lap(track, vehicle)
    else:
        from .qss import solve_qss

        simulated = solve_qss(track, vehicle)
    comparison = compare_lap(lap, simulated, sectors=sectors, ds=args.ds, track_length=track.length)
    metrics = comparison.metrics

    # everything is rendered before the first file is written: a failure writes nothing
    meta = log.metadata
    described = ", ".join(str(meta[k]) for k in ("venue", "session", "vehicle", "date") if meta.get(k))
    source = f"{Path(args.log).name}" + (f" ({described})" if described else "") + f", lap {lap.number}"
    parameters = {"log": str(args.log), "lap": f"{lap.number} ({args.lap})", "vehicle file": str(args.vehicle),
                  "track source": track_source, "method": args.method, "grid step ds [m]": args.ds,
                  "sectors": args.sectors}
    report_text = compare_report_html(comparison, lap, track, vehicle, source=source,
                                      credit=args.credit or data_credit(args.log), parameters=parameters,
                                      notes=log.warnings)
    json_text = json.dumps(metrics, indent=2) + "\n" if args.json else None
    png = figure_png(speed_trace_figure(comparison)) if args.speed_plot else None

    written = []
    try:
        for path, content in ((args.report, report_text), (args.json, json_text), (args.speed_plot, png)):
            if content is not None:
                if isinstance(content, str):
                    atomic_write_text(path, content)
                else:
                    atomic_write_bytes(path, content)
                written.append(Path(path))
    except OSError as error:
        for done in written:  # all or nothing
            done.unlink(missing_ok=True)
        raise LapsimError(f"cannot write {path}: {error.strerror or error}") from None
    for key in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh"):
        print(f"{key}: {metrics[key]:.3f}")
    return 0


def _cmd_lap(args) -> int:
    from ._io import atomic_write_text
    from .track import load_track
    from .vehicle import load_vehicle

    track = load_track(args.track)
    vehicle = load_vehicle(args.vehicle)
    if args.method == "qss":
        from .qss import solve_qss

        result = solve_qss(track, vehicle)
    else:
        from .driver import drive_lap
        from .fmu import CarFmu

        result = drive_lap(track, vehicle, CarFmu(args.fmu) if args.fmu else None)
    if args.out:
        atomic_write_text(args.out, result.table.to_csv(index=False))
    if args.plot:
        from .plotting import lap_figure
        from .report import save_figure

        save_figure(lap_figure([result], f"{vehicle.name} on {track.name or args.track}"), args.plot)
    table = result.table
    summary = {
        "lap_time_s": result.lap_time,
        "method": result.method,
        "track_length_m": track.length,
        "top_speed_kmh": float(table["v"].max() * 3.6),
        "min_speed_kmh": float(table["v"].min() * 3.6),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"lap_time_s: {result.lap_time:.3f}")
        print(f"method: {result.method}")
        print(f"top_speed_kmh: {summary['top_speed_kmh']:.1f}")
        print(f"min_speed_kmh: {summary['min_speed_kmh']:.1f}")
    return 0


def _parse_effects(items) -> dict:
    """--effect downforce.cl_a_m2=0.9 (repeatable) -> {"downforce": {"cl_a_m2": 0.9}}."""
    effects: dict = {}
    for item in items or []:
        key, _, value = item.partition("=")
        effect, _, name = key.partition(".")
        try:
            number = float(value)
        except ValueError:
            raise LapsimError(f"--effect {item!r}: expected effect.parameter=number") from None
        if not effect or not name:
            raise LapsimError(f"--effect {item!r}: expected effect.parameter=number")
        effects.setdefault(effect, {})[name] = number
    return effects


def _cmd_synth(args) -> int:
    from .synth import SensorModel, NOISELESS, synthesize, write_synthetic_log
    from .track import load_track
    from .vehicle import load_vehicle

    track = load_track(args.track)
    vehicle = load_vehicle(args.vehicle)
    effects = _parse_effects(args.effect)
    if effects:
        vehicle = vehicle.with_params(effects={**vehicle.effects, **effects})
    session = synthesize(track, vehicle, laps=args.laps, seed=args.seed,
                         sensors=NOISELESS if args.noiseless else SensorModel())
    write_synthetic_log(args.out, session, args.format)
    print(f"wrote {args.out}: {args.laps} laps, lap times " + ", ".join(f"{t:.3f}" for t in session.lap_times) + " s")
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

    compare = commands.add_parser("compare", help="simulate a logged lap and compare: metrics, HTML report")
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
    compare.set_defaults(run=_cmd_compare)

    lap = commands.add_parser("lap", help="simulate one lap: quasi-steady solver or the driver lapping the FMU")
    lap.add_argument("--track", required=True, help="segments CSV (type,length_m,radius_m) or XY CSV (x_m,y_m)")
    lap.add_argument("--vehicle", required=True, help="vehicle TOML")
    lap.add_argument("--method", default="qss", choices=["qss", "fmu"], help="qss (milliseconds) or fmu (driver in closed loop)")
    lap.add_argument("--fmu", default=None, help="FMU path for --method fmu (default: the bundled build)")
    lap.add_argument("--out", default=None, help="write the lap table as CSV")
    lap.add_argument("--plot", default=None, help="write the speed trace and G-G diagram as PNG")
    lap.add_argument("--json", action="store_true", help="print a JSON object")
    lap.set_defaults(run=_cmd_lap)

    synth = commands.add_parser("synth", help="write a measured-like log from the model and the driver")
    synth.add_argument("--track", required=True, help="circuit file")
    synth.add_argument("--vehicle", required=True, help="vehicle TOML (its [effects] are in the data)")
    synth.add_argument("--effect", action="append", help="hide an effect: effect.parameter=value (repeatable)")
    synth.add_argument("--laps", type=int, default=3, help="flying laps in the session")
    synth.add_argument("--seed", type=int, default=0, help="seed of the noise, dropouts and driver variability")
    synth.add_argument("--format", default="aim", choices=["aim", "motec"], help="logger export format")
    synth.add_argument("--noiseless", action="store_true", help="no sensor noise, no dropouts, an ideal driver")
    synth.add_argument("--out", required=True, help="CSV to write")
    synth.set_defaults(run=_cmd_synth)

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
