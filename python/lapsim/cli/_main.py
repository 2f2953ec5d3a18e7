"""The ``lapsim`` command line. Every subcommand is a thin wrapper over one library call.

Errors that are the user's (bad files, bad parameters, a missing FMU, an output that cannot be
written) print one line on stderr and exit with status 2; anything else is a bug and keeps its
traceback.  Outputs are checked before any work (an output may not be an input, two outputs
may not be one file, every output folder must be writable) and written all-or-nothing at the
end (:func:`lapsim._io.write_all`): a failed run leaves the files that were there untouched.
Warnings (from reading and repairing a log, implausible vehicle values, a circuit that does not
match the log) go to stderr, one numbered line each, and into the report where there is one.

Each command is a module of this package (``_lap``, ``_compare``, ...) with its ``add_parser``
(the subcommand and its options) and its ``run``; this module holds :func:`main` and
:func:`build_parser`, which asks each command for its subparser; the helpers the commands
share are in :mod:`lapsim.cli._common`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import signal
import sys
import threading
import warnings

from lapsim import __version__
from lapsim.errors import LapsimError, LapsimWarning

from . import _build_fmu, _circuit, _compare, _corners, _diagnose, _estimate, _identify, _lap, _synth, _textbook, _wot
from ._common import Console, Parser


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="lapsim", description=__doc__.splitlines()[0],
                    epilog="example:\n  lapsim lap --track python/lapsim/data/example_circuit.csv "
                           "--vehicle python/lapsim/data/touring_car.toml\n\n"
                           "lapsim COMMAND --help describes each command.",
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"lapsim {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=Parser)

    for command in (_build_fmu, _wot, _compare, _lap, _synth, _diagnose, _estimate, _identify, _corners,
                    _circuit, _textbook):   # the order of lapsim --help
        command.add_parser(commands)
    return parser


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _show_warning(message, category, filename, lineno, file=None, line=None, *, console: Console):
    """Python warnings from the libraries: numbered one-line warnings like the others."""
    console.warn(str(message) if issubclass(category, LapsimWarning) else f"{category.__name__}: {message}")


@contextlib.contextmanager
def _noting_interrupts(seen: list):
    """Ctrl-C raises KeyboardInterrupt as usual and is also noted in ``seen``: a library that
    turns it into its own error (fmpy's CVode reports a failed callback) is still an interrupt."""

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

    parser = build_parser()
    args = parser.parse_args(argv)
    args.console = Console(args.command)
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
