"""Quasi-steady-state lap solver on the point-mass G-G envelope (paper Eqs. 1-11), one lap or
a batch of parameter sets.
"""

from ._params import EFFECT_PARAMETERS, FLOAT_FIELDS
from ._solver import BatchResult, LapResult, qss_batch, solve_qss

__all__ = [
    "BatchResult",
    "EFFECT_PARAMETERS",
    "FLOAT_FIELDS",
    "LapResult",
    "qss_batch",
    "solve_qss",
]
