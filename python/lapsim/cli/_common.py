"""What the commands share: the console (numbered one-line warnings on stderr), the output checks
and the all-or-nothing writes, a vehicle file and a log read with their warnings on stderr, the
lap and circuit choice, and the command line's error style and help texts.
"""

from __future__ import annotations

import argparse
import sys

from lapsim.errors import LapsimError

__all__ = [
    "Console", "DS_RANGE_M", "HELP", "Parser", "add_subcommand", "check_ds", "check_gaps",
    "check_output_paths", "circuit_notes", "console_of", "file_name", "lap_choice", "lap_from_log",
    "log_from_file", "progress_printer", "refuse_empty", "required_channels", "track_for",
    "vehicle_from_file", "vehicle_text", "write_outputs",
]


class Console:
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


def console_of(args) -> Console:
    console = getattr(args, "console", None)
    if console is None:
        console = args.console = Console(getattr(args, "command", "") or "")
    return console


def check_output_paths(outputs: dict, inputs: dict) -> None:
    """Refuse outputs that are inputs, clash, or cannot be written: before any work is done."""
    from lapsim._io import check_outputs

    check_outputs(outputs, inputs)


def progress_printer(args, prefix: str, *, quiet: bool, flush: bool = True):
    """The progress callback of a long calibration: its first message (the inputs are valid and
    the work begins) shows the warnings so far (``flush``); then the message unless ``quiet``."""
    console = console_of(args)

    def say(message: str) -> None:
        if flush:
            console.flush()
        if not quiet:
            print(f"{prefix}: {message}", file=sys.stderr)
    return say


def refuse_empty(args, *options: str) -> None:
    """An output option given as '' (an unset shell variable): refused before a default is derived from it."""
    for option in options:
        value = getattr(args, option.lstrip("-").replace("-", "_"))
        if value is not None and not str(value).strip():
            raise LapsimError(f"{option}: the file name is empty")


def write_outputs(outputs) -> None:
    """Write every (path, str or bytes) all-or-nothing; a failure leaves every file as it was."""
    from lapsim._io import write_all

    write_all(outputs)


def file_name(path) -> str:
    from pathlib import Path

    return Path(path).name


def vehicle_from_file(args, path):
    """The vehicle file, its implausible values said on stderr."""
    from lapsim.model import load_vehicle, plausibility_warnings

    vehicle = load_vehicle(path)
    console_of(args).warn_all(plausibility_warnings(vehicle, file_name(path)))
    return vehicle


def log_from_file(args, path):
    """The log, every repair made while reading it said on stderr."""
    from lapsim.logs import read_log

    log = read_log(path)
    console_of(args).warn_all(log.warnings, f"{file_name(path)}: ")
    return log


def lap_from_log(args, log, which, path):
    from lapsim.logs import select_lap

    lap = select_lap(log, which)
    console_of(args).warn_all(lap.warnings, f"{file_name(path)}: ")
    return lap


def check_gaps(args, lap, path, channels, *, refuse: bool) -> list[str]:
    """Gaps longer than MAX_CALIBRATION_GAP_S in the lap's required ``channels``: refused (for a
    calibration, unless --allow-gaps) or warned about; the warning lines."""
    from lapsim.analysis import MAX_CALIBRATION_GAP_S, channel_gaps, describe_gaps

    gaps = channel_gaps(lap, channels, MAX_CALIBRATION_GAP_S)
    if not gaps:
        return []
    where = f"{file_name(path)}: lap {lap.number}"
    if refuse and not getattr(args, "allow_gaps", False):
        raise LapsimError(f"{where} has {len(gaps)} gap(s) longer than {MAX_CALIBRATION_GAP_S:g} s in a required "
                          f"channel ({describe_gaps(gaps)}): refused for calibration; --allow-gaps leaves "
                          f"the gaps out of the fit")
    note = (f"{where}: {len(gaps)} gap(s) longer than {MAX_CALIBRATION_GAP_S:g} s ({describe_gaps(gaps)}): "
            + ("left out of the fit (--allow-gaps)" if refuse else "the measured speed is bridged linearly there"))
    console_of(args).warn(note)
    return [note]


def circuit_notes(args, lap, track) -> list[str]:
    """Warnings when the circuit does not look like the lap's (curvature against a_y / v^2)."""
    from lapsim.analysis import circuit_mismatch

    notes = circuit_mismatch(lap, track)
    console_of(args).warn_all(notes)
    return notes


def vehicle_text(vehicle) -> str:
    from lapsim.model import dumps_toml, vehicle_to_dict

    return dumps_toml(vehicle_to_dict(vehicle))


def lap_choice(text: str, option: str = "--lap", *, allow_all: bool = False):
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


def check_ds(ds: float) -> None:
    if not DS_RANGE_M[0] <= ds <= DS_RANGE_M[1]:   # False for NaN too
        raise LapsimError(f"--ds must be {DS_RANGE_M[0]:g} to {DS_RANGE_M[1]:g} m (got {ds})")


def track_for(args, lap, *, gps_smoothing_m=None):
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
    console_of(args).warn(f"{file_name(lap.source)}: circuit built {source}")
    return track, source


def required_channels(track_source: str) -> tuple[str, ...]:
    """Channels a calibration on this lap cannot do without: the speed, and lat_acc when the
    circuit is the lap's a_y / v^2."""
    return ("speed", "lat_acc") if "a_y/v^2" in track_source else ("speed",)


class Parser(argparse.ArgumentParser):
    """argparse with the command line's error style: one line on stderr, exit 2."""

    def error(self, message):
        print(f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


# One description and one example per subcommand, shown by --help (paths as in the repository).
HELP = {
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


def add_subcommand(commands, name: str, help_text: str):
    description, example = HELP[name]
    return commands.add_parser(name, help=help_text, description=description, epilog=f"example:\n  {example}",
                               formatter_class=argparse.RawDescriptionHelpFormatter)
