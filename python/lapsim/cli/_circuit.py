"""``lapsim circuit``: what a circuit demands, and the closest known circuit."""

from __future__ import annotations

import json

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_ds, check_output_paths, lap_choice, track_for, vehicle_from_file,
                      write_outputs)


def add_parser(commands) -> None:
    """The ``circuit`` subcommand: its options, and :func:`run` to run it."""
    circuit = add_subcommand(commands, "circuit", "what a circuit demands: phases, braking, corner speeds, top "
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
    circuit.set_defaults(run=run, track_from_log=False)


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


def run(args) -> int:
    from pathlib import Path

    from lapsim.analysis import circuit_fingerprint, closest_known, known_circuits, side_by_side
    from lapsim.logs import read_log, select_lap
    from lapsim.model import EXAMPLE_VEHICLE, load_track

    check_ds(args.ds)
    which = lap_choice(args.lap)
    check_output_paths({"--json": args.json}, {"--track": args.track, "--log": args.log, "--vehicle": args.vehicle,
                                            "--compare": args.compare})
    vehicle = vehicle_from_file(args, args.vehicle or EXAMPLE_VEHICLE)
    if args.track:
        track = load_track(args.track)
        main = circuit_fingerprint(track.resampled(args.ds), vehicle, name=track.name or Path(args.track).stem)
        main_path = Path(args.track).resolve()
    else:
        lap = select_lap(read_log(args.log), which)
        track, _ = track_for(args, lap)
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
    write_outputs([(args.json, json.dumps(doc, indent=2) + "\n")])
    shown = [main, *compared]
    for label, values in side_by_side(shown):
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in values]
        print(f"{label}: " + " | ".join(cells))
    closest = doc["closest_known"]
    if closest["circuit"] is not None:
        print(f"closest known circuit: {closest['circuit']} (distance {closest['distance']:.3g})")
    return 0
