"""Simulation against logs: the comparison by distance (RMSE, sector deltas, markers) and
synthetic measured-like logs.
"""

from ._compare import (
    MAX_LENGTH_MISMATCH,
    Comparison,
    braking_points_and_apexes,
    compare_lap,
    measured_on_grid,
    speed_rmse_batch,
    weighted_rmse,
)
from ._synth import NOISELESS, SENSOR_PRESETS, SensorModel, synthesize, write_synthetic_log

__all__ = [
    "Comparison",
    "MAX_LENGTH_MISMATCH",
    "NOISELESS",
    "SENSOR_PRESETS",
    "SensorModel",
    "braking_points_and_apexes",
    "compare_lap",
    "measured_on_grid",
    "speed_rmse_batch",
    "synthesize",
    "weighted_rmse",
    "write_synthetic_log",
]
