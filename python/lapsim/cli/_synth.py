"""``lapsim synth``: a measured-like logger export of laps driven by the model."""

from __future__ import annotations

from lapsim.errors import LapsimError

from ._common import add_subcommand, check_output_paths, console_of, vehicle_from_file


def add_parser(commands) -> None:
    """The ``synth`` subcommand: its options, and :func:`run` to run it."""
    synth = add_subcommand(commands, "synth", "write a measured-like log from the model and the driver")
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
    synth.set_defaults(run=run)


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


def run(args) -> int:
    import dataclasses

    from lapsim.analysis import NOISELESS, SENSOR_PRESETS, synthesize, write_synthetic_log
    from lapsim.model import load_track

    if args.laps < 1:
        raise LapsimError(f"--laps must be at least 1 (got {args.laps})")
    check_output_paths({"--out": args.out}, {"--track": args.track, "--vehicle": args.vehicle})
    track = load_track(args.track)
    vehicle = vehicle_from_file(args, args.vehicle)
    effects = _parse_effects(args.effect)
    if effects:
        vehicle = vehicle.with_params(effects={**vehicle.effects, **effects})
    console_of(args).flush()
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
