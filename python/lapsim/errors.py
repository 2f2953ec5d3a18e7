"""Exceptions that carry a one-line message meant for the user.

The command line prints ``str(error)`` and exits nonzero; anything that is not a
``LapsimError`` is a bug and keeps its traceback.
"""


class LapsimError(Exception):
    """Base class: bad input or an impossible request, explained in one line."""


class VehicleError(LapsimError):
    """A vehicle file or vehicle parameter is missing, malformed or impossible."""


class TrackError(LapsimError):
    """A circuit description is malformed or geometrically impossible."""


class LogError(LapsimError):
    """A logger export cannot be read, or lacks a channel the job needs."""


class BuildError(LapsimError):
    """The Modelica sources cannot be compiled to an FMU."""


class FmuError(LapsimError):
    """An FMU is missing, stale, or does not expose the lapsim interface."""


class EstimationError(LapsimError):
    """A calibration request cannot be carried out (bad ranges, no data...)."""


class LapsimWarning(UserWarning):
    """A result was produced but is doubtful; the message names the number and the fix."""

class OutputError(LapsimError):
    """An output path cannot be written, or is an input, or names the same file as another output."""
