"""lapsim.calibrate's least-squares stack against closed forms and scipy's curve_fit."""

import numpy as np
import pytest
from scipy.optimize import curve_fit

from lapsim.calibrate import correlation_length, covariance, fd_jacobian
from lapsim.calibrate._lsq import refine


def _decay_batch(t, y):
    def batch(Z):  # rows (amplitude, rate) -> residual rows
        Z = np.atleast_2d(Z)
        return Z[:, :1] * np.exp(-Z[:, 1:2] * t[None, :]) - y[None, :]
    return batch


def test_fd_jacobian_of_a_linear_map_is_exact_and_one_sided_at_bounds():
    A = np.array([[1.0, 2.0], [3.0, -1.0], [0.5, 4.0]])
    batch = lambda Z: np.atleast_2d(Z) @ A.T  # noqa: E731
    J = fd_jacobian(batch, [0.2, 1.0], 1e-3, [0.0, 0.0], [1.0, 1.0])  # second coordinate at its bound
    assert J == pytest.approx(A, rel=1e-9)


def test_refine_and_covariance_match_curve_fit_on_white_noise():
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 5.0, 400)
    y = 3.0 * np.exp(-0.7 * t) + rng.normal(0.0, 0.05, t.size)
    popt, pcov = curve_fit(lambda t, a, k: a * np.exp(-k * t), t, y, p0=(1.0, 0.2))
    batch = _decay_batch(t, y)
    sol = refine(batch, [1.0, 0.2], [0.0, 0.0], [10.0, 10.0], step=1e-6)
    assert sol.x == pytest.approx(popt, rel=1e-6)
    # white residuals: n_eff = n, and s^2 (J^T J)^-1 is curve_fit's covariance
    cov = covariance(sol.jac, sol.fun, n_eff=t.size).cov
    assert cov == pytest.approx(pcov, rel=1e-3)


def test_correlation_length_of_white_and_of_smoothed_noise():
    rng = np.random.default_rng(3)
    white = rng.normal(size=20000)
    assert correlation_length(white, 1.0) < 1.5
    # a moving average over 21 points has the triangular autocorrelation: l_c = 21 samples
    smooth = np.convolve(np.concatenate([white, white[:20]]), np.ones(21) / 21, mode="valid")
    assert correlation_length(smooth, 0.5) == pytest.approx(0.5 * 21, rel=0.1)


def test_covariance_reports_a_null_direction_instead_of_inverting_it():
    J = np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0], [1.0, 2.0, 1.0]])  # col1 = 2 col0
    result = covariance(J, np.ones(4), n_eff=10)
    assert result.rank_deficient == [0, 1]
    assert np.isinf(result.cov[0, 0]) and np.isfinite(result.cov[2, 2])
