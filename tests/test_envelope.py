"""The grip envelope by speed band (lapsim.analysis.grip_envelope)."""

from pathlib import Path

import numpy as np
import pytest

from lapsim.analysis import grip_envelope, speed_band_edges, weighted_quantile
from lapsim.units import G0

FUJI = Path(__file__).resolve().parents[2] / "shared" / "data" / "aim_sfj_fuji"


def test_weighted_quantile_equals_the_quantile_of_repeated_samples():
    rng = np.random.default_rng(3)
    values = rng.normal(size=400)
    counts = rng.integers(1, 6, size=400)
    repeated = np.repeat(values, counts)
    for q in (0.5, 0.9, 0.99):
        # the weighted CDF at midpoints is the "hazen" plotting position of the repeated samples
        assert weighted_quantile(values, counts, q) == pytest.approx(
            np.quantile(repeated, q, method="hazen"), abs=0.02)


def test_envelope_of_a_known_distribution():
    """Uniform lateral 0..1.5 g, braking 0..1.2 g and traction 0..0.4 g in one band: the 99th percentiles."""
    rng = np.random.default_rng(7)
    n = 40000
    v = np.full(n, 100.0 / 3.6)
    ay = rng.uniform(-1.5, 1.5, n) * G0
    braking = rng.random(n) < 0.5
    ax = np.where(braking, -rng.uniform(0, 1.2, n), rng.uniform(0, 0.4, n)) * G0
    (row,) = grip_envelope(v, ax, ay, np.full(n, 0.05), edges=np.array([80.0, 110.0]) / 3.6)
    assert row["lateral_g"] == pytest.approx(0.99 * 1.5, abs=0.01)
    assert row["braking_g"] == pytest.approx(0.99 * 1.2, abs=0.01)
    assert row["traction_g"] == pytest.approx(0.99 * 0.4, abs=0.005)
    assert row["seconds"] == pytest.approx(n * 0.05)


def test_band_edges_cover_the_top_speed():
    edges = speed_band_edges(215.0 / 3.6) * 3.6
    assert edges[0] == pytest.approx(20.0) and edges[-1] >= 215.0 and np.allclose(np.diff(edges), 30.0)


def test_fuji_lateral_envelope_matches_the_issue_table():
    """Issue 18's table (99th percentile of lat_acc by speed band on the 1:57.476 lap): 1.54 g at
    80-110 km/h and 1.61 g at 140-170 km/h."""
    if not FUJI.is_dir():
        pytest.skip(f"{FUJI} is absent")
    from lapsim.logs import read_log, split_laps

    (lap,) = split_laps(read_log(FUJI / "fuji_sfj_lap_1m57_476.csv"))
    d = lap.data
    rows = grip_envelope(d["speed"], d["lon_acc"], d["lat_acc"], np.full(len(d), 0.05),
                         edges=np.array([80.0, 110.0, 140.0, 170.0]) / 3.6)
    assert rows[0]["lateral_g"] == pytest.approx(1.54, abs=0.02)
    assert rows[2]["lateral_g"] == pytest.approx(1.61, abs=0.02)
    # braking is the envelope of the braking samples: at least the issue's all-sample percentile
    assert rows[0]["braking_g"] >= 1.06 - 0.02 and rows[2]["braking_g"] >= 1.14 - 0.02
