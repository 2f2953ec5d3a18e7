"""Running the compiled car: the FMU runtime (fmpy) and the driver controller that laps it.
"""

from ._runtime import CarFmu, check_fmu_current, fmu_parameters
from ._driver import (
    AGREEMENT_TOLERANCE,
    FmuDisagreementError,
    StuckLapError,
    accelerate,
    braking_curve,
    checked_fmu_lap,
    drive_lap,
    extended_parameters,
    select_gear,
)

__all__ = [
    "AGREEMENT_TOLERANCE",
    "CarFmu",
    "FmuDisagreementError",
    "StuckLapError",
    "accelerate",
    "braking_curve",
    "checked_fmu_lap",
    "check_fmu_current",
    "drive_lap",
    "extended_parameters",
    "fmu_parameters",
    "select_gear",
]
