"""The ``lapsim`` command line. Every subcommand is a thin wrapper over one library call.

Errors that are the user's (bad files, bad parameters, a missing FMU, an output that cannot be
written) print one line on stderr and exit with status 2; anything else is a bug and keeps its
traceback.  Outputs are checked before any work (an output may not be an input, two outputs
may not be one file, every output folder must be writable) and written all-or-nothing at the
end (:func:`lapsim._io.write_all`): a failed run leaves the files that were there untouched.
Warnings (from reading and repairing a log, implausible vehicle values, a circuit that does not
match the log) go to stderr, one numbered line each, and into the report where there is one.

Each command is a module of this package (``_lap``, ``_compare``, ...) with its ``add_parser``
(the subcommand and its options) and its ``run``; this module holds :func:`main`, the helpers
the commands share and :func:`build_parser`, which asks each command for its subparser.
"""

from __future__ import annotations

import argparse
import contextlib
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

    from . import (_build_fmu, _circuit, _compare, _corners, _diagnose, _estimate, _identify, _lap, _synth,
                   _textbook, _wot)

    parser = _Parser(prog="lapsim", description=__doc__.splitlines()[0],
                     epilog="example:\n  lapsim lap --track python/lapsim/data/example_circuit.csv "
                            "--vehicle python/lapsim/data/touring_car.toml\n\n"
                            "lapsim COMMAND --help describes each command.",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"lapsim {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    for command in (_build_fmu, _wot, _compare, _lap, _synth, _diagnose, _estimate, _identify, _corners,
                    _circuit, _textbook):   # the order of lapsim --help
        command.add_parser(commands)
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
