"""Logged data in: AiM, MoTeC and plain CSV readers and writers, channel repairs, laps, the
distance grid, and the circuit taken from a log.
"""

from ._read import (
    AIM_CHANNELS,
    CANONICAL_CHANNELS,
    Log,
    MOTEC_CHANNELS,
    UNITS,
    read_log,
    write_aim_csv,
    write_motec_csv,
)
from ._laps import (
    ANGLE_CHANNELS,
    Lap,
    interp_column,
    check_lap_against_track,
    lap_to_distance_grid,
    select_lap,
    split_laps,
    track_from_log,
)

__all__ = [
    "AIM_CHANNELS",
    "ANGLE_CHANNELS",
    "CANONICAL_CHANNELS",
    "Lap",
    "Log",
    "MOTEC_CHANNELS",
    "UNITS",
    "check_lap_against_track",
    "interp_column",
    "lap_to_distance_grid",
    "read_log",
    "select_lap",
    "split_laps",
    "track_from_log",
    "write_aim_csv",
    "write_motec_csv",
]
