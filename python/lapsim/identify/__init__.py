"""A vehicle file from a log: gears, full-load torque, coast-down, grip envelope and brakes, each
with its source and uncertainty.
"""

from ._samples import Samples, prepare_samples
from ._fits import CoastFit, GearFit, LongitudinalFit, fit_coastdown, fit_gears, fit_longitudinal
from ._grip import BrakeFit, GripFit, fit_brakes, fit_grip
from ._vehicle import identify_log, identify_vehicle
from ._report import identification_report_html

__all__ = [
    "BrakeFit",
    "CoastFit",
    "GearFit",
    "GripFit",
    "LongitudinalFit",
    "Samples",
    "fit_brakes",
    "fit_coastdown",
    "fit_gears",
    "fit_grip",
    "fit_longitudinal",
    "identification_report_html",
    "identify_log",
    "identify_vehicle",
    "prepare_samples",
]
