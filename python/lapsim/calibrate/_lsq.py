"""The one least-squares stack of lapsim: estimate and diagnose both use it.

- :func:`fd_jacobian`: central finite differences (one-sided at a bound) of a residual
  vector, all ``2p`` perturbed points evaluated in ONE call of a batched residual function
  (``qss_batch`` costs little more for 2p parameter sets than for one).
- :func:`refine`: ``scipy.optimize.least_squares`` (bounded trust region) with that Jacobian.
- :func:`correlation_length` and :func:`covariance`: ``Cov = s^2 (J^T J)^-1`` with
  ``s^2 = RSS / (n_eff - p)``. Speed residuals along a lap are strongly correlated (an error
  persists through a corner and down the next straight), so the grid points are not
  independent samples: ``n_eff = L / l_c`` with ``l_c = ds (1 + 2 sum_k rho_k)``, the
  integral correlation length of the residual (circular autocorrelation summed up to its first
  zero crossing). With independent residuals ``l_c = ds`` and this is the textbook
  ``RSS / (n - p)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

BatchResiduals = Callable[[np.ndarray], np.ndarray]  # (k, p) points -> (k, n) residual rows


def fd_jacobian(batch: BatchResiduals, z, step, lower, upper) -> np.ndarray:
    """(n, p) Jacobian of ``batch`` at ``z`` by central differences, in one batch call.

    Parameters
    ----------
    batch : callable
        ``batch(Z)`` with ``Z`` of shape (k, p) returns the residual rows, shape (k, n).
    z : array_like, shape (p,)
        The point.
    step : float or array_like, shape (p,)
        Difference step per coordinate.
    lower, upper : array_like, shape (p,)
        Bounds: a step that would cross one is cut there (one-sided difference).
    """
    z = np.asarray(z, float)
    p = z.size
    step = np.broadcast_to(np.asarray(step, float), (p,))
    up = np.minimum(z + step, upper)
    down = np.maximum(z - step, lower)
    points = np.repeat(z[None, :], 2 * p, axis=0)
    for j in range(p):
        points[2 * j, j] = up[j]
        points[2 * j + 1, j] = down[j]
    rows = batch(points)
    jacobian = np.empty((rows.shape[1], p))
    for j in range(p):
        jacobian[:, j] = (rows[2 * j] - rows[2 * j + 1]) / (up[j] - down[j])
    return jacobian


def refine(batch: BatchResiduals, z0, lower, upper, *, step, x_scale=1.0, max_nfev: int = 100,
           ftol: float = 1e-10, xtol: float = 1e-10, gtol: float = 1e-10) -> OptimizeResult:
    """Bounded least squares of ``batch`` from ``z0`` with the batched central-difference Jacobian."""
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)

    def fun(z):
        return batch(np.asarray(z, float)[None, :])[0]

    def jac(z):
        return fd_jacobian(batch, z, step, lower, upper)

    return least_squares(fun, np.clip(np.asarray(z0, float), lower, upper), jac=jac, bounds=(lower, upper),
                         method="trf", x_scale=x_scale, ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev)


def correlation_length(residual: np.ndarray, ds: float) -> float:
    """Integral correlation length [m] of a residual along the (circular) grid of spacing ``ds``."""
    e = np.asarray(residual, float) - float(np.mean(residual))
    n = e.size
    if n < 3 or not np.any(e):
        return float(ds)
    f = np.fft.rfft(e, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    below = np.nonzero(ac <= 0.0)[0]
    k0 = int(below[0]) if below.size else n
    return float(ds * max(1.0, 1.0 + 2.0 * float(np.sum(ac[1:k0]))))


@dataclass
class Covariance:
    """Result of :func:`covariance`, in the coordinates of the Jacobian's columns."""

    cov: np.ndarray            # s^2 (J^T J)^-1; inf rows/columns for unidentifiable coordinates
    information_inverse: np.ndarray  # (J^T J)^-1 (same inf pattern)
    s2: float                  # residual variance per effective sample
    rank_deficient: list[int]  # coordinates in a null direction of J^T J


def covariance(jacobian: np.ndarray, residual: np.ndarray, n_eff: float) -> Covariance:
    """``s^2 (J^T J)^-1`` with ``s^2 = |r|^2 / (n_eff - p)``; null directions are reported, not inverted."""
    jacobian = np.asarray(jacobian, float)
    p = jacobian.shape[1]
    s2 = float(np.sum(np.square(residual))) / max(n_eff - p, 1.0)
    information = jacobian.T @ jacobian
    evals, evecs = np.linalg.eigh(information)
    tiny = evals <= 1e-12 * max(float(evals.max()), 1e-300)
    deficient: list[int] = []
    if tiny.any():
        for vector in evecs[:, tiny].T:
            deficient += [int(i) for i in np.nonzero(np.abs(vector) > 0.3)[0] if int(i) not in deficient]
        inverse = np.full((p, p), np.inf)
        keep = ~np.isin(np.arange(p), deficient)
        if keep.any():
            inverse[np.ix_(keep, keep)] = np.linalg.inv(information[np.ix_(keep, keep)])
    else:
        inverse = np.linalg.inv(information)
    return Covariance(cov=s2 * inverse, information_inverse=inverse, s2=s2, rank_deficient=deficient)
