"""The compiled QSS kernel reproduces the pure-Python/numpy kernels it replaced (within 0.01 %).

The reference numbers (tests/data/qss_old_kernels.json) were computed by the old kernels on
the commit the file names, for the cases of tests/qss_cases.py.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from qss_cases import EVERY, TRACES, cases

from lapsim.qss import qss_batch, solve_qss

REFERENCE = json.loads((Path(__file__).parent / "data" / "qss_old_kernels.json").read_text())
TOLERANCE = 1e-4      # 0.01 %
CASES = {name: rest for name, *rest in cases()}


@pytest.mark.parametrize("name", sorted(CASES))
def test_compiled_kernel_reproduces_the_old_kernels(name):
    track, vehicle, params, kwargs = CASES[name]
    ref = REFERENCE["cases"][name]
    if params is None:
        lap = solve_qss(track, vehicle, **kwargs)
        times, speed = np.array([lap.lap_time]), lap.table["v"].to_numpy()[None, ::EVERY]
    else:
        batch = qss_batch(track, vehicle, params, return_speed=True, **kwargs)
        times, speed = batch.lap_time, batch.speed[:TRACES, ::EVERY]
    ref_times, ref_speed = np.array(ref["lap_time"]), np.array(ref["speed"])
    assert times.shape == ref_times.shape
    assert np.max(np.abs(times / ref_times - 1.0)) <= TOLERANCE
    assert speed.shape == ref_speed.shape
    assert np.max(np.abs(speed - ref_speed) / np.maximum(ref_speed, 1.0)) <= TOLERANCE
