"""The seed textbook's vehicle and engine models, checked against its worked examples.

``run_examples()`` runs Ex. 4.1, Problem 4.1, Ex. 4.3, 4.5, 4.6, 4.8, 4.9 and 3.2 through the FMUs built from
``LapSim.Longitudinal``, ``LapSim.Lateral``, ``LapSim.Vertical``, ``LapSim.Engine`` (and the
point-mass car for the coast-down); ``summary_lines``, ``results_json`` and ``report_html``
present them. The command is ``lapsim textbook [--json FILE] [--report FILE]``.
"""

from ._examples import (
    ExampleResult,
    axle_cornering_stiffness,
    example_3_2,
    example_4_1,
    example_4_3,
    example_4_5,
    example_4_6,
    example_4_8,
    example_4_9,
    problem_4_1,
    quarter_car_matrices,
    run_examples,
)
from ._fmu import ExampleFmu
from ._report import (
    braking_figure,
    engine_figure,
    handling_figure,
    quarter_car_figure,
    report_html,
    results_json,
    summary_lines,
)

__all__ = [
    "ExampleFmu",
    "ExampleResult",
    "axle_cornering_stiffness",
    "braking_figure",
    "engine_figure",
    "example_3_2",
    "example_4_1",
    "example_4_3",
    "example_4_5",
    "example_4_6",
    "example_4_8",
    "example_4_9",
    "handling_figure",
    "problem_4_1",
    "quarter_car_figure",
    "quarter_car_matrices",
    "report_html",
    "results_json",
    "run_examples",
    "summary_lines",
]
