"""Running the compiled car: the FMU runtime (fmpy) and the driver controller that laps it.
"""

from ._runtime import CarFmu, check_fmu_current, fmu_parameters
from ._driver import accelerate, braking_curve, drive_lap, extended_parameters, select_gear

__all__ = [
    "CarFmu",
    "accelerate",
    "braking_curve",
    "check_fmu_current",
    "drive_lap",
    "extended_parameters",
    "fmu_parameters",
    "select_gear",
]
