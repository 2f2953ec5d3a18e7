"""The ``lapsim`` command line. Every subcommand is a thin wrapper over one library call.

Errors that are the user's (bad files, bad parameters, a missing FMU, an output that cannot be
written) print one line on stderr and exit with status 2; anything else is a bug and keeps its
traceback.  Outputs are checked before any work (an output may not be an input, two outputs
may not be one file, every output folder must be writable) and written all-or-nothing at the
end (:func:`lapsim._io.write_all`): a failed run leaves the files that were there untouched.
Warnings (from reading and repairing a log, implausible vehicle values, a circuit that does not
match the log) go to stderr, one numbered line each, and into the report where there is one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings

from lapsim.errors import LapsimError, LapsimWarning


class _Console:
    """stderr of one command: numbered one-line warnings, and what has been said already.

    Warnings wait until :meth:`flush`: before a long piece of work (so that they are seen while
    it runs) and at the end of a successful run.  A run that fails before any flush prints its
    one error line alone."""

    def __init__(self, command: str):
        self.command = command
        self.said: list[str] = []
        self.shown = 0

    def warn(self, message: str) -> None:
        text = " ".join(str(message).split())
        if text not in self.said:
            self.said.append(text)

    def flush(self) -> None:
        for number, text in enumerate(self.said[self.shown:], start=self.shown + 1):
            print(f"lapsim {self.command}: warning {number}: {text}", file=sys.stderr)
        self.shown = len(self.said)

    def warn_all(self, messages, prefix: str = "") -> None:
        for message in messages:
            self.warn(prefix + message)


def _console(args) -> _Console:
    console = getattr(args, "console", None)
    if console is None:
        console = args.console = _Console(getattr(args, "command", "") or "")
    return console


def _check_outputs(outputs: dict, inputs: dict) -> None:
    """Refuse outputs that are inputs, clash, or cannot be written: before any work is done."""
    from lapsim._io import check_outputs

    check_outputs(outputs, inputs)


def _progress(args, prefix: str, *, quiet: bool, flush: bool = True):
    """The progress callback of a long calibration: its first message (the inputs are valid and
    the work begins) shows the warnings so far (``flush``); then the message unless ``quiet``."""
    console = _console(args)

    def say(message: str) -> None:
        if flush:
            console.flush()
        if not quiet:
            print(f"{prefix}: {message}", file=sys.stderr)
    return say


def _refuse_empty(args, *options: str) -> None:
    """An output option given as '' (an unset shell variable): refused before a default is derived from it."""
    for option in options:
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is not None and not str(value).strip():
            raise LapsimError(f"{option}: the file name is empty")


def _write_outputs(outputs) -> None:
    """Write every (path, str or bytes) all-or-nothing; a failure leaves every file as it was."""
    from lapsim._io import write_all

    write_all(outputs)


def _file_name(path) -> str:
    from pathlib import Path

    return Path(path).name


def _load_vehicle(args, path):
    """The vehicle file, its implausible values said on stderr."""
    from lapsim.model import load_vehicle, plausibility_warnings

    vehicle = load_vehicle(path)
    _console(args).warn_all(plausibility_warnings(vehicle, _file_name(path)))
    return vehicle


def _read_log(args, path):
    """The log, every repair made while reading it said on stderr."""
    from lapsim.logs import read_log

    log = read_log(path)
    _console(args).warn_all(log.warnings, f"{_file_name(path)}: ")
    return log


def _select_lap(args, log, which, path):
    from lapsim.logs import select_lap

    lap = select_lap(log, which)
    _console(args).warn_all(lap.warnings, f"{_file_name(path)}: ")
    return lap


def _check_gaps(args, lap, path, channels, *, refuse: bool) -> list[str]:
    """Gaps longer than MAX_CALIBRATION_GAP_S in the lap's required ``channels``: refused (for a
    calibration, unless --allow-gaps) or warned about; the warning lines."""
    from lapsim.analysis import MAX_CALIBRATION_GAP_S, channel_gaps, describe_gaps

    gaps = channel_gaps(lap, channels, MAX_CALIBRATION_GAP_S)
    if not gaps:
        return []
    where = f"{_file_name(path)}: lap {lap.number}"
    if refuse and not getattr(args, "allow_gaps", False):
        raise LapsimError(f"{where} has {len(gaps)} gap(s) longer than {MAX_CALIBRATION_GAP_S:g} s in a required "
                          f"channel ({describe_gaps(gaps)}): refused for calibration; --allow-gaps leaves "
                          f"the gaps out of the fit")
    note = (f"{where}: {len(gaps)} gap(s) longer than {MAX_CALIBRATION_GAP_S:g} s ({describe_gaps(gaps)}): "
            + ("left out of the fit (--allow-gaps)" if refuse else "the measured speed is bridged linearly there"))
    _console(args).warn(note)
    return [note]


def _circuit_notes(args, lap, track) -> list[str]:
    """Warnings when the circuit does not look like the lap's (curvature against a_y / v^2)."""
    from lapsim.analysis import circuit_mismatch

    notes = circuit_mismatch(lap, track)
    _console(args).warn_all(notes)
    return notes


def _vehicle_text(vehicle) -> str:
    from lapsim.model import dumps_toml, vehicle_to_dict

    return dumps_toml(vehicle_to_dict(vehicle))


def _lap_choice(text: str, option: str = "--lap", *, allow_all: bool = False):
    """'fastest' (or 'all' where allowed) or a lap number, from a command-line value."""
    value = text.strip().lower()
    words = ("fastest", "all") if allow_all else ("fastest",)
    if value in words:
        return value
    try:
        return int(value)
    except ValueError:
        allowed = "'fastest', 'all'" if allow_all else "'fastest'"
        raise LapsimError(f"{option} must be {allowed} or a lap number (got {text!r})") from None


DS_RANGE_M = (0.01, 50.0)   # finer than 1 cm helps no one; coarser than 50 m loses the corners


def _check_ds(ds: float) -> None:
    if not DS_RANGE_M[0] <= ds <= DS_RANGE_M[1]:   # False for NaN too
        raise LapsimError(f"--ds must be {DS_RANGE_M[0]:g} to {DS_RANGE_M[1]:g} m (got {ds})")


def _track_for(args, lap, *, gps_smoothing_m=None):
    """The circuit for a lap and where it came from, truthfully: --track (resampled to --ds),
    else the lap's GPS path, else (no complete GPS in the lap) its curvature a_y / v^2."""
    from lapsim.logs import track_from_log
    from lapsim.model import load_track

    ds = getattr(args, "ds", None)
    if args.track:
        from lapsim.analysis import MAX_LENGTH_MISMATCH
        from lapsim.logs import check_lap_against_track

        track = load_track(args.track)
        track = track.resampled(ds) if ds else track
        check_lap_against_track(lap, track.length, refused_above=MAX_LENGTH_MISMATCH)
        return track, str(args.track)
    track = track_from_log(lap, ds=ds or 1.0, gps_smoothing_m=gps_smoothing_m)
    if track.x is not None:
        return track, f"from the log: GPS path of lap {lap.number}"
    source = f"from the log: curvature a_y/v^2 of lap {lap.number} (the lap has no complete GPS path)"
    _console(args).warn(f"{_file_name(lap.source)}: circuit built {source}")
    return track, source


def _required_channels(track_source: str) -> tuple[str, ...]:
    """Channels a calibration on this lap cannot do without: the speed, and lat_acc when the
    circuit is the lap's a_y / v^2."""
    return ("speed", "lat_acc") if "a_y/v^2" in track_source else ("speed",)


def _cmd_build_fmu(args) -> int:
    from lapsim.build import VARIANTS, main_build

    if args.all and args.out:
        raise LapsimError("--out names one FMU; it cannot be used with --all")
    _check_outputs({"--out": args.out}, {})
    for model in VARIANTS if args.all else [args.model]:
        main_build(model, args.out, args.backend)
    return 0


MAX_WOT_DURATION_S = 3600.0   # an hour at full throttle says nothing more than 90 s


def _cmd_wot(args) -> int:
    import math

    from lapsim.solvers.fmu import accelerate
    from lapsim.solvers.fmu import CarFmu
    from lapsim.model import EXAMPLE_VEHICLE

    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_WOT_DURATION_S):
        raise LapsimError(f"--duration must be more than 0 and at most {MAX_WOT_DURATION_S:g} s (got {args.duration})")
    vehicle = _load_vehicle(args, args.vehicle or EXAMPLE_VEHICLE)
    _console(args).flush()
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
    from pathlib import Path

    from lapsim.analysis import compare_lap
    from lapsim.reporting import compare_report_html, data_credit, figure_png, speed_trace_figure

    _check_ds(args.ds)
    which = _lap_choice(args.lap)
    try:
        sectors = ([float(b) for b in args.sectors.split(",") if b.strip()] if "," in args.sectors
                   else int(args.sectors))
    except ValueError:
        raise LapsimError(f"--sectors must be a count or comma-separated boundaries in m "
                          f"(got {args.sectors!r})") from None
    _check_outputs({"--report": args.report, "--json": args.json, "--speed-plot": args.speed_plot},
                   {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track})

    log = _read_log(args, args.log)
    lap = _select_lap(args, log, which, args.log)
    vehicle = _load_vehicle(args, args.vehicle)
    track, track_source = _track_for(args, lap)
    _circuit_notes(args, lap, track)
    if args.method == "fmu":
        try:
            from lapsim.solvers.fmu import drive_lap
        except ImportError:
            raise LapsimError("--method fmu needs lapsim.solvers.fmu.drive_lap, which this installation does not "
                              "have yet; use --method qss") from None
        _console(args).flush()
        simulated = drive_lap(track, vehicle)
    else:
        from lapsim.solvers.qss import solve_qss

        simulated = solve_qss(track, vehicle)
    comparison = compare_lap(lap, simulated, sectors=sectors, ds=args.ds, track_length=track.length)
    metrics = comparison.metrics
    _console(args).warn_all(comparison.notes)

    # everything is rendered before the first file is written: a failure writes nothing
    meta = log.metadata
    described = ", ".join(str(meta[k]) for k in ("venue", "session", "vehicle", "date") if meta.get(k))
    source = f"{Path(args.log).name}" + (f" ({described})" if described else "") + f", lap {lap.number}"
    parameters = {"log": str(args.log), "lap": f"{lap.number} ({args.lap})", "vehicle file": str(args.vehicle),
                  "track source": track_source, "method": args.method, "grid step ds [m]": args.ds,
                  "sectors": args.sectors}
    report_text = compare_report_html(comparison, lap, track, vehicle, source=source,
                                      credit=args.credit or data_credit(args.log), parameters=parameters,
                                      notes=_console(args).said)
    json_text = json.dumps(metrics, indent=2) + "\n" if args.json else None
    png = figure_png(speed_trace_figure(comparison)) if args.speed_plot else None

    _write_outputs([(args.report, report_text), (args.json, json_text), (args.speed_plot, png)])
    for key in ("lap_time_measured_s", "lap_time_simulated_s", "lap_time_error_pct", "speed_rmse_kmh"):
        print(f"{key}: {metrics[key]:.3f}")
    return 0


def _cmd_corners(args) -> int:
    from pathlib import Path

    from lapsim.analysis import corner_map_figure, corner_report, corners_html, load_corner_names
    from lapsim.logs import select_lap, split_laps
    from lapsim.reporting import data_credit, figure_png
    from lapsim.solvers.qss import solve_qss

    _check_ds(args.ds)
    which = _lap_choice(args.lap, allow_all=True)
    _check_outputs({"--json": args.json, "--report": args.report, "--csv": args.csv, "--map-plot": args.map_plot},
                   {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track, "--names": args.names})
    names = load_corner_names(args.names) if args.names else {}
    laps = []
    for path in args.log:
        log = _read_log(args, path)
        laps += split_laps(log) if which == "all" else [select_lap(log, which)]
    if not laps:
        raise LapsimError(f"{', '.join(map(str, args.log))}: no complete lap")
    reference = min(range(len(laps)), key=lambda i: laps[i].lap_time)
    vehicle = _load_vehicle(args, args.vehicle)
    track, track_source = _track_for(args, laps[reference])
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
    _write_outputs([(args.csv, csv_text), (args.report, page), (args.map_plot, png), (args.json, json_text)])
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


def _circuit_source(path, ds: float):
    """(track, logged lap or None, name) of a circuit given as a track file or as a log."""
    from pathlib import Path

    from lapsim.errors import TrackError
    from lapsim.logs import read_log, select_lap, track_from_log
    from lapsim.model import load_track

    try:
        track = load_track(path)
        return track.resampled(ds), None, track.name or Path(path).stem
    except TrackError as track_error:
        try:
            lap = select_lap(read_log(path), "fastest")
        except LapsimError as log_error:
            raise LapsimError(f"{path}: neither a circuit file ({track_error}) nor a log ({log_error})") from None
        return track_from_log(lap, ds=ds), lap, f"{Path(path).stem} lap {lap.number}"


def _cmd_circuit(args) -> int:
    from pathlib import Path

    from lapsim.analysis import circuit_fingerprint, closest_known, known_circuits, side_by_side
    from lapsim.logs import read_log, select_lap
    from lapsim.model import EXAMPLE_VEHICLE, load_track

    _check_ds(args.ds)
    which = _lap_choice(args.lap)
    _check_outputs({"--json": args.json}, {"--track": args.track, "--log": args.log, "--vehicle": args.vehicle,
                                            "--compare": args.compare})
    vehicle = _load_vehicle(args, args.vehicle or EXAMPLE_VEHICLE)
    if args.track:
        track = load_track(args.track)
        main = circuit_fingerprint(track.resampled(args.ds), vehicle, name=track.name or Path(args.track).stem)
        main_path = Path(args.track).resolve()
    else:
        lap = select_lap(read_log(args.log), which)
        track, _ = _track_for(args, lap)
        main = circuit_fingerprint(track, vehicle, lap=lap, name=f"{Path(args.log).stem} lap {lap.number}")
        main_path = Path(args.log).resolve()
    compared, seen = [], {main_path}
    for path in args.compare or []:
        seen.add(Path(path).resolve())
        other_track, other_lap, other_name = _circuit_source(path, args.ds)
        compared.append(circuit_fingerprint(other_track, vehicle, lap=other_lap, name=other_name))
    bundled = []
    for path in known_circuits():
        if path.resolve() not in seen:
            bundled_track = load_track(path)
            bundled.append(circuit_fingerprint(bundled_track.resampled(args.ds), vehicle,
                                               name=bundled_track.name or path.stem))
    doc = dict(main)
    doc["compared"] = compared
    doc["known"] = [f["circuit"] for f in bundled + compared]
    doc["closest_known"] = closest_known(main, bundled + compared)
    _write_outputs([(args.json, json.dumps(doc, indent=2) + "\n")])
    shown = [main, *compared]
    for label, values in side_by_side(shown):
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in values]
        print(f"{label}: " + " | ".join(cells))
    closest = doc["closest_known"]
    if closest["circuit"] is not None:
        print(f"closest known circuit: {closest['circuit']} (distance {closest['distance']:.3g})")
    return 0


def _cmd_lap(args) -> int:
    from lapsim.model import load_track

    _check_outputs({"--out": args.out, "--plot": args.plot},
                   {"--track": args.track, "--vehicle": args.vehicle, "--fmu": args.fmu})
    track = load_track(args.track)
    vehicle = _load_vehicle(args, args.vehicle)
    if args.method == "qss":
        from lapsim.solvers.qss import solve_qss

        result = solve_qss(track, vehicle)
    else:
        from lapsim.solvers.fmu import drive_lap
        from lapsim.solvers.fmu import CarFmu

        _console(args).flush()
        result = drive_lap(track, vehicle, CarFmu(args.fmu) if args.fmu else None)
    plot = None
    if args.plot:
        from lapsim.reporting import lap_figure
        from lapsim.reporting import figure_png

        plot = figure_png(lap_figure([result], f"{vehicle.name} on {track.name or args.track}"))
    _write_outputs([(args.out, result.table.to_csv(index=False) if args.out else None), (args.plot, plot)])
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
    import dataclasses

    from lapsim.analysis import NOISELESS, SENSOR_PRESETS, synthesize, write_synthetic_log
    from lapsim.model import load_track

    if args.laps < 1:
        raise LapsimError(f"--laps must be at least 1 (got {args.laps})")
    _check_outputs({"--out": args.out}, {"--track": args.track, "--vehicle": args.vehicle})
    track = load_track(args.track)
    vehicle = _load_vehicle(args, args.vehicle)
    effects = _parse_effects(args.effect)
    if effects:
        vehicle = vehicle.with_params(effects={**vehicle.effects, **effects})
    _console(args).flush()
    sensors = NOISELESS if args.noiseless else SENSOR_PRESETS[args.sensors]
    overrides = {name: value for name, value in (("gps_white_m", args.gps_white), ("gps_rate_hz", args.gps_rate))
                 if value is not None}
    if overrides:
        sensors = dataclasses.replace(sensors, **overrides)
    session = synthesize(track, vehicle, laps=args.laps, seed=args.seed, sensors=sensors)
    try:
        write_synthetic_log(args.out, session, args.format)
    except OSError as error:
        raise LapsimError(f"cannot write {args.out}: {error.strerror or error}") from None
    print(f"wrote {args.out}: {args.laps} laps, lap times " + ", ".join(f"{t:.3f}" for t in session.lap_times) + " s")
    return 0


def _cmd_diagnose(args) -> int:
    import json as json_module
    import tempfile
    from pathlib import Path

    from lapsim.calibrate import laps_on_grid, diagnose, diagnosis_html, track_with_log_elevation
    from lapsim.logs import split_laps

    _refuse_empty(args, "--json", "--out", "--fmu-out")
    json_path = Path(args.json)
    vehicle_out = Path(args.out) if args.out else json_path.with_suffix(".vehicle.toml")
    fmu_out = Path(args.fmu_out) if args.fmu_out else json_path.with_suffix(".fmu")
    _check_outputs({"--json": json_path, "--report": args.report, "--out": vehicle_out,
                    "--fmu-out": None if args.no_fmu_check else fmu_out, "--figure": args.figure},
                   {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track,
                    "--holdout-log": args.holdout_log})
    vehicle = _load_vehicle(args, args.vehicle)
    laps = split_laps(_read_log(args, args.log))
    if not laps:
        raise LapsimError(f"{args.log}: no complete lap in the log")
    holdout = split_laps(_read_log(args, args.holdout_log)) if args.holdout_log else None
    for lap in laps + (holdout or []):
        _console(args).warn_all(lap.warnings, f"{_file_name(lap.source)}: ")
    fastest = min(laps, key=lambda lap: lap.lap_time)
    track, track_source = _track_for(args, fastest, gps_smoothing_m=args.gps_smoothing)
    for lap in laps + (holdout or []):
        _check_gaps(args, lap, lap.source, _required_channels(track_source), refuse=True)
    _circuit_notes(args, fastest, track)
    track = track_with_log_elevation(track, fastest)
    say = _progress(args, "diagnose", quiet=args.quiet)
    # the variant FMU is built in a scratch folder and written with the other outputs at the end
    scratch = tempfile.TemporaryDirectory(prefix="lapsim-diagnose-")
    with scratch:
        result = diagnose(track, vehicle, laps, holdout, fmu_check=not args.no_fmu_check,
                          variant_fmu=Path(scratch.name) / fmu_out.name, progress=say)
        fmu_bytes = result.variant_fmu.read_bytes() if result.variant_fmu else None
    if fmu_bytes is not None:
        result.variant_fmu = fmu_out
    summary = result.to_json()
    summary["vehicle_file"] = str(vehicle_out)
    page = diagnosis_html(result, track, laps_on_grid([fastest], track)[0], f"Diagnosis: {Path(args.log).name}",
                          notes=_console(args).said) if args.report else None
    figure = None
    if args.figure:
        from lapsim.calibrate import candidates_figure
        from lapsim.reporting import figure_png

        figure = figure_png(candidates_figure(result))
    _write_outputs([(vehicle_out, _vehicle_text(result.extended_vehicle)),
                    (json_path, json_module.dumps(summary, indent=2, default=float)),
                    (args.report, page), (args.figure, figure), (fmu_out, fmu_bytes)])
    for key in ("cause", "parameter", "value", "uncertainty", "rmse_before_kmh", "rmse_after_kmh",
                "lap_time_error_before_pct", "lap_time_error_after_pct"):
        value = summary[key]
        if isinstance(value, list):
            value = ", ".join(f"{x:.4g}" if isinstance(x, float) else str(x) for x in value)
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    if "error" in summary["fmu_check"]:
        _console(args).warn(summary["fmu_check"]["error"])
    for step in summary["steps"]:
        print(f"step {step['step']}: {step['effect']} gain {step['gain']:.3f} (threshold {step['threshold']:.3f}) "
              f"held-out RMSE {step['holdout_rmse_before_kmh']:.3f} -> {step['holdout_rmse_after_kmh']:.3f} km/h"
              + ("" if step["taken"] else " not taken"))
    return 0


def _cmd_estimate(args) -> int:
    from pathlib import Path

    from lapsim.analysis import compare_lap
    from lapsim.calibrate import calibrate, check_resumable, parse_range, report_html, result_json, train_test_checks
    from lapsim.logs import track_from_log
    from lapsim.solvers.qss import solve_qss
    from lapsim.model import load_track
    from lapsim.model import dumps_toml, vehicle_from_dict, vehicle_to_dict

    _check_ds(args.ds)
    if args.test_track and not args.test_log:
        raise LapsimError("--test-track needs --test-log")
    ranges = dict(parse_range(item) for item in args.range or [])
    params = args.params.strip()
    params = "auto" if params.lower() == "auto" else [p for p in params.split(",") if p.strip()]
    if args.doe_runs < 0 or (params == "auto" and args.doe_runs == 0):
        raise LapsimError("--doe-runs must be >= 0, and > 0 with --params auto")
    input_paths = {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track,
                   "--test-log": args.test_log, "--test-track": args.test_track}
    _refuse_empty(args, "--run-dir")
    _check_outputs({"--out": args.out, "--json": args.json, "--report": args.report}, input_paths)
    run_dir = Path(args.run_dir) if args.run_dir else Path(args.out).with_name(Path(args.out).stem + ".estimate-run")
    if run_dir.exists() and not run_dir.is_dir():
        raise LapsimError(f"--run-dir {run_dir} exists and is not a folder")
    # the run folder holds caches only; a probe file in it checks that it can be written
    _check_outputs({"--run-dir": run_dir / "manifest.json"}, input_paths)
    if args.resume:
        check_resumable(run_dir)

    log = _read_log(args, args.log)
    lap = _select_lap(args, log, _lap_choice(args.lap), args.log)
    vehicle = _load_vehicle(args, args.vehicle)
    track, track_source = _track_for(args, lap)
    _check_gaps(args, lap, args.log, _required_channels(track_source), refuse=True)
    _circuit_notes(args, lap, track)
    test = None
    if args.test_log:
        test_lap = _select_lap(args, _read_log(args, args.test_log), _lap_choice(args.test_lap, "--test-lap"),
                               args.test_log)
        if args.test_track:
            test_track = load_track(args.test_track).resampled(args.ds)
        elif args.track:
            test_track = track
        else:
            test_track = track_from_log(test_lap, ds=args.ds)
        _check_gaps(args, test_lap, args.test_log, ("speed",), refuse=False)
        _circuit_notes(args, test_lap, test_track)
        test = (test_track, test_lap)

    quiet = args.quiet
    # the warnings show once the first Monte Carlo chunk is in: the cluster and the run folder work
    say = _progress(args, "lapsim estimate", quiet=quiet, flush=False)
    cal = calibrate(track, vehicle, lap, params=params, ranges=ranges, samples=args.samples, seed=args.seed,
                    chunk_size=args.chunk, run_dir=run_dir, resume=args.resume, dask=args.dask,
                    progress=False if quiet else None, explore=args.doe_runs > 0, doe_design=args.doe_design,
                    doe_runs=max(args.doe_runs, 1), log=say, on_chunk=lambda _chunk: _console(args).flush())
    say("train/test checks (QSS" + (")" if args.no_fmu else ", FMU driver)"))
    checks, notes = train_test_checks(vehicle, cal.vehicle, (track, lap), test, fmu=not args.no_fmu, ds=args.ds)
    inputs = {"log": str(args.log), "lap": lap.number, "lap_time_measured_s": lap.lap_time,
              "vehicle": str(args.vehicle), "track": track_source, "ds_m": args.ds,
              "test_log": str(args.test_log) if args.test_log else None,
              "test_lap": test[1].number if test else None}
    doc = result_json(cal, checks, inputs=inputs, extra_warnings=_console(args).said + notes)

    # everything is rendered before the first file is written: a failure writes nothing
    header = [f"# calibrated by lapsim estimate from {Path(args.log).name} lap {lap.number} "
              f"({lap.lap_time:.3f} s), seed {args.seed}, {args.samples} samples"]
    for k, e in doc["estimates"].items():
        header.append(f"#   {k} = {e['value']:.6g} +- {e['uncertainty']:.2g} (1 sigma)"
                      + ("" if e["identifiable"] else "  [trades with another parameter]"))
    toml_text = "\n".join(header) + "\n" + dumps_toml(vehicle_to_dict(cal.vehicle))
    import tomllib

    vehicle_from_dict(tomllib.loads(toml_text), source=str(args.out))   # it reads back
    json_text = json.dumps(doc, indent=2) + "\n" if args.json else None
    report_text = None
    if args.report:
        comparison = compare_lap(lap, solve_qss(track, cal.vehicle), ds=args.ds, track_length=track.length)
        report_text = report_html(cal, doc, comparison=comparison,
                                  title=f"lapsim estimate: {vehicle.name} on {Path(args.log).name} lap {lap.number}",
                                  parameters={**inputs, "parameters": ", ".join(cal.names),
                                              "samples": args.samples, "seed": args.seed,
                                              "run folder": str(run_dir)})
    _write_outputs([(args.out, toml_text), (args.json, json_text), (args.report, report_text)])

    for k, e in doc["estimates"].items():
        flag = "" if e["identifiable"] else "  (not identifiable individually)"
        print(f"{k}: {e['value']:.5g} +- {e['uncertainty']:.2g}{flag}")
    for t in doc["tradeoffs"]:
        if t["kind"] == "pair":
            i = t["identified"]
            print(f"identified: {i['name']} = {i['value']:.5g} +- {i['uncertainty']:.2g}")
    c = doc["cost"]
    before = f"{c['initial_rmse_kmh']:.3f} -> " if c["initial_rmse_kmh"] is not None else ""
    print(f"speed_rmse_kmh: {before}{c['calibrated_rmse_kmh']:.3f}")
    for label, entry in doc["checks"].items():
        for key in ("qss_before", "qss_after", "fmu_after"):
            m = entry.get(key)
            if m and "error" not in m:
                print(f"{label} {key.replace('_', ' ')}: lap_time_error_pct {m['lap_time_error_pct']:+.3f}, "
                      f"speed_rmse_kmh {m['speed_rmse_kmh']:.3f}")
    _console(args).warn_all(doc["warnings"])
    return 0


def _cmd_identify(args) -> int:
    import math

    from lapsim.identify import identify_log
    from lapsim.identify import identification_report_html
    from lapsim.reporting import data_credit

    which = _lap_choice(args.lap, allow_all=True)
    if not math.isfinite(args.mass_kg):
        raise LapsimError(f"--mass-kg must be a finite number of kg (got {args.mass_kg})")
    _check_outputs({"--out": args.out, "--report": args.report, "--json": args.json},
                   {"--log": args.log, "--base": args.base})
    base = _load_vehicle(args, args.base) if args.base else None
    result = identify_log(_read_log(args, args.log), args.mass_kg, drive=args.drive, base=base, lap=which,
                          final_drive=args.final_drive)
    # everything is rendered before the first file is written: a failure writes nothing
    parameters = {"log": str(args.log), "data": result.data_label, "mass [kg]": args.mass_kg,
                  "drive": args.drive or "from the base", "base": str(args.base) if args.base else "bundled default",
                  "final drive": args.final_drive if args.final_drive is not None else "from the base"}
    report_text = (identification_report_html(result, credit=data_credit(args.log), parameters=parameters)
                   if args.report else None)
    json_text = json.dumps(result.to_dict(), indent=2) + "\n" if args.json else None
    _write_outputs([(args.out, _vehicle_text(result.vehicle)), (args.report, report_text), (args.json, json_text)])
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


def _cmd_textbook(args) -> int:
    from lapsim.textbook import report_html, results_json, run_examples, summary_lines

    _check_outputs({"--json": args.json, "--report": args.report}, {})
    results = run_examples()
    print("\n".join(summary_lines(results)))
    _write_outputs([(args.json, results_json(results) if args.json else None),
                    (args.report, report_html(results) if args.report else None)])
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with the command line's error style: one line on stderr, exit 2."""

    def error(self, message):
        print(f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


# One description and one example per subcommand, shown by --help (paths as in the repository).
_HELP = {
    "build-fmu": ("Compile the Modelica library (modelica/LapSim) to an FMU: pymoca, causalization, casadi, C, "
                  "zip; or OpenModelica when omc is on PATH.",
                  "lapsim build-fmu --all"),
    "wot": ("Wide-open-throttle standing start of a vehicle through the FMU; prints 0-100 km/h and the top "
            "speed.",
            "lapsim wot --vehicle python/lapsim/data/superfj.toml --duration 60 --json"),
    "compare": ("Simulate a logged lap and compare it with the log on one distance grid: lap time, speed "
                "RMSE, sector deltas, an HTML report.  Warns when the circuit does not match the log.",
                "lapsim compare --log fuji.csv --vehicle python/lapsim/data/superfj.toml --report fuji.html"),
    "lap": ("Simulate one lap of a circuit: the quasi-steady solver (milliseconds) or the driver lapping "
            "the FMU.",
            "lapsim lap --track python/lapsim/data/example_circuit.csv --vehicle "
            "python/lapsim/data/touring_car.toml --out lap.csv"),
    "synth": ("Write a measured-like logger export (AiM or MoTeC CSV) of laps driven by the model, with "
              "sensor noise, dropouts and driver variability.",
              "lapsim synth --track python/lapsim/data/example_circuit.csv --vehicle "
              "python/lapsim/data/touring_car.toml --laps 3 --out synth.csv"),
    "diagnose": ("Find what the model gets wrong on a log, name the missing effect, fit it and measure the "
                 "gain on held-out data.",
                 "lapsim diagnose --log session.csv --vehicle python/lapsim/data/superfj.toml --json diag.json"),
    "estimate": ("Calibrate vehicle parameters (Cd, driveline efficiency, tyre grip...) on a logged lap: "
                 "design exploration, OLHS Monte Carlo, least squares, uncertainties, train/test checks.  A lap "
                 "with a gap of more than 2 s in the speed is refused unless --allow-gaps.",
                 "lapsim estimate --log fuji.csv --vehicle python/lapsim/data/superfj.toml --out fitted.toml "
                 "--report fit.html"),
    "corners": ("The lap corner by corner: braking point, entry, apex and exit speed and segment time, measured "
                "against simulated, over one or more logs; the theoretical best lap.",
                "lapsim corners --log fuji.csv --vehicle python/lapsim/data/superfj.toml --json corners.json "
                "--report corners.html"),
    "circuit": ("What a circuit demands (phases, braking, corner speeds, top speed, lap-time sensitivity) from a "
                "circuit file or a log, and the closest known circuit.",
                "lapsim circuit --track python/lapsim/data/example_circuit.csv --json circuit.json"),
    "textbook": ("Run the textbook's worked examples through the FMUs and set them beside the book's figures.",
                 "lapsim textbook --report textbook.html"),
    "identify": ("Make a vehicle file from a log: gears, torque curve, drag, rolling resistance, grip and "
                 "brakes, with sources and uncertainties.",
                 "lapsim identify --log fuji.csv --mass-kg 490 --out identified.toml --report identified.html"),
}


def _subcommand(commands, name: str, help_text: str):
    description, example = _HELP[name]
    return commands.add_parser(name, help=help_text, description=description, epilog=f"example:\n  {example}",
                               formatter_class=argparse.RawDescriptionHelpFormatter)


def build_parser() -> argparse.ArgumentParser:
    from lapsim import __version__

    parser = _Parser(prog="lapsim", description=__doc__.splitlines()[0],
                     epilog="example:\n  lapsim lap --track python/lapsim/data/example_circuit.csv "
                            "--vehicle python/lapsim/data/touring_car.toml\n\n"
                            "lapsim COMMAND --help describes each command.",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"lapsim {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    build = _subcommand(commands, "build-fmu", "compile the Modelica library to FMUs (FMI 3.0 in fmu/, FMI 2.0 in fmu/fmi2/)")
    build.add_argument("--model", default="LapSim.Vehicles.PointMassCar", help="Modelica class to compile")
    build.add_argument("--out", default=None, help="one FMI 3.0 FMU at this path (default: both versions under fmu/)")
    build.add_argument("--all", action="store_true", help="build every model of the build table (lapsim.build.VARIANTS)")
    build.add_argument("--backend", default="auto", choices=["auto", "omc", "casadi"],
                       help="auto uses omc when it is on PATH, else pymoca + casadi")
    build.set_defaults(run=_cmd_build_fmu)

    wot = _subcommand(commands, "wot", "wide-open-throttle standing start through the FMU")
    wot.add_argument("--vehicle", default=None, help="vehicle TOML (default: the bundled touring car)")
    wot.add_argument("--fmu", default=None, help="FMU path (default fmu/LapSim_PointMassCar.fmu)")
    wot.add_argument("--duration", type=float, default=90.0, help="simulated time, s")
    wot.add_argument("--json", action="store_true", help="print a JSON object")
    wot.set_defaults(run=_cmd_wot)

    compare = _subcommand(commands, "compare", "simulate a logged lap and compare: metrics, HTML report")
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

    lap = _subcommand(commands, "lap", "simulate one lap: quasi-steady solver or the driver lapping the FMU")
    lap.add_argument("--track", required=True, help="segments CSV (type,length_m,radius_m) or XY CSV (x_m,y_m)")
    lap.add_argument("--vehicle", required=True, help="vehicle TOML")
    lap.add_argument("--method", default="qss", choices=["qss", "fmu"], help="qss (milliseconds) or fmu (driver in closed loop)")
    lap.add_argument("--fmu", default=None, help="FMU path for --method fmu (default: the bundled build)")
    lap.add_argument("--out", default=None, help="write the lap table as CSV")
    lap.add_argument("--plot", default=None, help="write the speed trace and G-G diagram as PNG")
    lap.add_argument("--json", action="store_true", help="print a JSON object")
    lap.set_defaults(run=_cmd_lap)

    synth = _subcommand(commands, "synth", "write a measured-like log from the model and the driver")
    synth.add_argument("--track", required=True, help="circuit file")
    synth.add_argument("--vehicle", required=True, help="vehicle TOML (its [effects] are in the data)")
    synth.add_argument("--effect", action="append", help="hide an effect: effect.parameter=value (repeatable)")
    synth.add_argument("--laps", type=int, default=3, help="flying laps in the session")
    synth.add_argument("--seed", type=int, default=0, help="seed of the noise, dropouts and driver variability")
    synth.add_argument("--format", default="aim", choices=["aim", "motec"], help="logger export format")
    synth.add_argument("--noiseless", action="store_true", help="no sensor noise, no dropouts, an ideal driver")
    synth.add_argument("--out", required=True, help="CSV to write")
    synth.add_argument("--sensors", default="default", choices=["default", "noiseless", "cheap-10hz", "gnss-25hz",
                                                                "phone-5hz", "wheel-speed-3pct"],
                       help="logger noise model (lapsim.analysis.SENSOR_PRESETS)")
    synth.add_argument("--gps-white", type=float, default=None, help="white GPS position noise, m per axis")
    synth.add_argument("--gps-rate", type=float, default=None, help="GPS fix rate, Hz (other channels: 20 Hz)")
    synth.set_defaults(run=_cmd_synth)

    diag = _subcommand(commands, "diagnose", "find what the model gets wrong, name the cause, measure the gain")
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
    diag.set_defaults(run=_cmd_diagnose)

    est = _subcommand(commands, "estimate", "calibrate Cd, eta, mu (or others) on a logged lap: DOE, OLHS Monte "
                                                "Carlo, least squares, uncertainties, train/test")
    est.add_argument("--log", required=True, help="training log (AiM / MoTeC / plain CSV)")
    est.add_argument("--vehicle", required=True, help="vehicle TOML to start from")
    where = est.add_mutually_exclusive_group()
    where.add_argument("--track", default=None, help="circuit file (default: the circuit from the log)")
    where.add_argument("--track-from-log", action="store_true", help="build the circuit from the log's GPS (default)")
    est.add_argument("--lap", default="fastest", help="'fastest' or a lap number (default fastest)")
    est.add_argument("--params", default="drag_coefficient,driveline_efficiency,friction_coefficient",
                     help="comma-separated parameters to estimate (vehicle fields, effect.param, Cd/mu/eta/u0/u1), "
                          "or 'auto' for those the design exploration keeps")
    est.add_argument("--samples", type=int, default=10000, help="Monte Carlo samples (default 10000)")
    est.add_argument("--seed", type=int, default=0, help="seed of the designs (default 0)")
    est.add_argument("--range", action="append", metavar="NAME=LO:HI",
                     help="parameter range, e.g. drag_coefficient=0.3:0.6 (repeatable)")
    est.add_argument("--dask", default=None, metavar="ADDR|local",
                     help="spread the chunks over a Dask cluster: tcp://host:8786, or 'local' for a LocalCluster")
    est.add_argument("--resume", action="store_true", help="continue the run in the run folder (same request)")
    est.add_argument("--run-dir", default=None, help="run folder (default: <out stem>.estimate-run next to --out)")
    est.add_argument("--chunk", type=int, default=None, help="samples per chunk (default: N/2, at most 2500)")
    est.add_argument("--doe-runs", type=int, default=128, help="design-exploration runs (0: skip it)")
    est.add_argument("--doe-design", default="olhs", choices=["olhs", "factorial"],
                     help="design exploration: space-filling OLHS of --doe-runs runs, or the two-level full factorial")
    est.add_argument("--test-log", default=None, help="held-out log to predict with the calibrated car")
    est.add_argument("--test-lap", default="fastest", help="lap of --test-log (default fastest)")
    est.add_argument("--test-track", default=None,
                     help="circuit of --test-log (default: --track if given, else from the test log)")
    est.add_argument("--ds", type=float, default=1.0, help="grid step, m")
    est.add_argument("--no-fmu", action="store_true", help="skip the final check through the FMU driver lap")
    est.add_argument("--quiet", action="store_true", help="no progress bar and no progress messages")
    est.add_argument("--allow-gaps", action="store_true",
                     help="calibrate on a lap with gaps of more than 2 s in the speed (left out of the fit)")
    est.add_argument("--out", required=True, help="calibrated vehicle TOML to write")
    est.add_argument("--json", default=None, help="write the estimates, uncertainties and checks as JSON here")
    est.add_argument("--report", default=None, help="write an HTML report here (figures embedded)")
    est.set_defaults(run=_cmd_estimate)

    ident = _subcommand(commands, "identify", "make a vehicle file from a log: gears, torque curve, drag, "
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
    ident.set_defaults(run=_cmd_identify)

    corners = _subcommand(commands, "corners", "the lap corner by corner: braking point, entry, apex and exit "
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
    corners.set_defaults(run=_cmd_corners)

    circuit = _subcommand(commands, "circuit", "what a circuit demands: phases, braking, corner speeds, top "
                                                   "speed, lap-time sensitivity; the closest known circuit")
    which = circuit.add_mutually_exclusive_group(required=True)
    which.add_argument("--track", default=None, help="circuit file: fingerprint of the simulated lap")
    which.add_argument("--log", default=None, help="logger export: fingerprint of the logged lap")
    circuit.add_argument("--vehicle", default=None, help="vehicle TOML (default: the bundled touring car)")
    circuit.add_argument("--lap", default="fastest", help="lap of --log: 'fastest' or a lap number")
    circuit.add_argument("--compare", action="append", default=None,
                         help="another circuit (file or log) to put side by side (repeatable)")
    circuit.add_argument("--ds", type=float, default=1.0, help="grid step, m")
    circuit.add_argument("--json", required=True, help="fingerprint JSON to write")
    circuit.set_defaults(run=_cmd_circuit, track_from_log=False)
    textbook = _subcommand(commands, "textbook", "run the textbook's worked examples through the FMUs, "
                                                    "beside the book's figures")
    textbook.add_argument("--json", default=None, help="write every example's figures as JSON here")
    textbook.add_argument("--report", default=None, help="write an HTML report with the example plots here")
    textbook.set_defaults(run=_cmd_textbook)


    return parser


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _show_warning(message, category, filename, lineno, file=None, line=None, *, console: _Console):
    """Python warnings from the libraries: numbered one-line warnings like the others."""
    console.warn(str(message) if issubclass(category, LapsimWarning) else f"{category.__name__}: {message}")


@contextlib.contextmanager
def _noting_interrupts(seen: list):
    """Ctrl-C raises KeyboardInterrupt as usual and is also noted in ``seen``: a library that
    turns it into its own error (fmpy's CVode reports a failed callback) is still an interrupt."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigint(signum, frame):
        seen.append(signum)
        raise KeyboardInterrupt

    def unraisable(report, default=sys.unraisablehook):
        # an interrupt inside a C callback (fmpy's CVode) cannot propagate: Python would print its
        # traceback as "Exception ignored"; the library's own error that follows ends the run
        if not isinstance(report.exc_value, KeyboardInterrupt):
            default(report)

    previous = signal.signal(signal.SIGINT, on_sigint)
    previous_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook


def main(argv: list[str] | None = None) -> int:
    import functools

    parser = build_parser()
    args = parser.parse_args(argv)
    args.console = _Console(args.command)
    name = f"lapsim {args.command}"
    interrupts: list = []
    try:
        with warnings.catch_warnings(), _noting_interrupts(interrupts):
            warnings.simplefilter("default")
            warnings.showwarning = functools.partial(_show_warning, console=args.console)
            code = args.run(args)
        args.console.flush()
        return code
    except LapsimError as error:
        print(f"{name}: error: {_one_line(error)}", file=sys.stderr)
    except OSError as error:
        # a file the command reads or writes, refused by the system: the user's to fix, not a bug
        if error.filename is None:
            raise
        print(f"{name}: error: {error.filename}: {error.strerror or _one_line(error)}", file=sys.stderr)
    except MemoryError:
        print(f"{name}: error: out of memory: the request is too large for this machine "
              f"(a smaller --samples, a larger --ds?)", file=sys.stderr)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except Exception:
        if interrupts:
            print(f"{name}: interrupted", file=sys.stderr)
            return 130
        raise
    return 2


if __name__ == "__main__":
    sys.exit(main())
