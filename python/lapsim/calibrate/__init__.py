"""Fitting the model to logs: the paper's design exploration (DoE), the OLHS Monte Carlo, least
squares with uncertainties (estimate), and the diagnosis of hidden effects.
"""

from ._doe import coded_design, explore, pareto_figure
from ._montecarlo import (
    boundary_minimum,
    chunk_bounds,
    density_estimate,
    lower_boundary,
    olhs_design,
    check_resumable,
    unit_olhs,
    run_monte_carlo,
)
from ._estimate import (
    DEFAULT_PARAMS,
    LITERATURE_RANGES,
    Objective,
    Uncertainty,
    calibrate,
    canonical_name,
    check_param_names,
    parse_range,
    report_html,
    resolve_ranges,
    result_json,
    tradeoffs,
    train_test_checks,
)
from ._lsq import Covariance, correlation_length, covariance, fd_jacobian
from ._diagnose import circuit_noise_kmh, diagnose, laps_on_grid, track_with_log_elevation
from ._diagnose_report import candidates_figure, diagnosis_html

__all__ = [
    "DEFAULT_PARAMS",
    "LITERATURE_RANGES",
    "Objective",
    "Uncertainty",
    "boundary_minimum",
    "calibrate",
    "candidates_figure",
    "canonical_name",
    "check_param_names",
    "chunk_bounds",
    "coded_design",
    "Covariance",
    "correlation_length",
    "covariance",
    "density_estimate",
    "circuit_noise_kmh",
    "diagnose",
    "diagnosis_html",
    "explore",
    "fd_jacobian",
    "laps_on_grid",
    "lower_boundary",
    "olhs_design",
    "pareto_figure",
    "parse_range",
    "report_html",
    "resolve_ranges",
    "result_json",
    "check_resumable",
    "run_monte_carlo",
    "unit_olhs",
    "track_with_log_elevation",
    "tradeoffs",
    "train_test_checks",
]
