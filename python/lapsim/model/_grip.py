"""The tyres' grip rule: how much longitudinal force is left when the tyres carry a lateral force.

Without effects it is the friction circle of the paper (Eqs. 4-7), one mu for every direction::

    F_x,max = sqrt((mu F_z)^2 - F_y^2)

With the ``friction_ellipse`` effect the lateral, braking and traction grip differ (a car on
slicks corners harder than a beginner brakes it, and a small engine never reaches the
traction grip)::

    (F_x / (mu_x F_z))^n + (F_y / (mu F_z))^n = 1,   mu_x = mu_braking or mu_traction

``mu`` is ``friction_coefficient`` (the lateral grip), ``n`` the ellipse's exponent (2: an
ellipse; larger: squarer, the tyre keeps more of its longitudinal grip in a corner).  With
``mu_braking = mu_traction = mu`` and ``n = 2`` it is the circle.

The compiled QSS kernel (``lapsim.solvers.qss._forces.grip``) carries a copy of this rule in
numba; the tests hold the two equal.  Everything else (the FMU driver, the QSS table, the
reports' G-G envelope) calls :func:`longitudinal_grip`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["GripCoefficients", "grip_coefficients", "longitudinal_grip", "with_grip_scaled"]


class GripCoefficients(NamedTuple):
    """A vehicle's friction coefficients in the three directions and the ellipse's exponent."""

    lateral: float
    braking: float
    traction: float
    exponent: float


def grip_coefficients(vehicle) -> GripCoefficients:
    """The vehicle's grip: its ``friction_coefficient`` in every direction, or the
    ``friction_ellipse`` effect's braking and traction mu and exponent when it is on (a
    parameter not given takes the neutral value: the lateral mu, exponent 2)."""
    mu = float(vehicle.friction_coefficient)
    ellipse = dict(getattr(vehicle, "effects", {}) or {}).get("friction_ellipse")
    if ellipse is None:
        return GripCoefficients(mu, mu, mu, 2.0)
    return GripCoefficients(mu, float(ellipse.get("mu_braking", mu)), float(ellipse.get("mu_traction", mu)),
                            float(ellipse.get("exponent", 2.0)))


def with_grip_scaled(vehicle, factor: float):
    """``vehicle`` with every friction coefficient (lateral, and the ellipse's braking and traction
    mu when it is on) times ``factor``: a driver who uses that fraction of the grip."""
    grip = grip_coefficients(vehicle)
    changes = {"friction_coefficient": grip.lateral * factor}
    if "friction_ellipse" in (getattr(vehicle, "effects", {}) or {}):
        changes["friction_ellipse.mu_braking"] = grip.braking * factor
        changes["friction_ellipse.mu_traction"] = grip.traction * factor
    return vehicle.with_params(**changes)


def longitudinal_grip(normal_load, lateral_force, mu, mu_longitudinal=None, exponent=2.0):
    """Longitudinal tyre force left when the tyres carry ``lateral_force``.

    Parameters
    ----------
    normal_load : float or ndarray
        ``F_z`` [N] (weight and downforce on the tyres).
    lateral_force : float or ndarray
        ``|F_y|`` [N].
    mu : float or ndarray
        Lateral friction coefficient.
    mu_longitudinal : float or ndarray, optional
        Braking or traction friction coefficient; default ``mu`` (the circle).
    exponent : float
        Exponent ``n`` of the ellipse (2: the ellipse; with equal mu, the circle).

    Returns
    -------
    float or ndarray
        ``mu_x F_z (1 - (F_y / (mu F_z))^n)^(1/n)``, 0 where the lateral force uses all the grip.
    """
    fz = np.asarray(normal_load, dtype=float)
    fy = np.abs(np.asarray(lateral_force, dtype=float))
    mux = mu if mu_longitudinal is None else mu_longitudinal
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(fz > 0, fy / (mu * fz), np.inf)
        left = np.where(ratio < 1.0, np.maximum(1.0 - ratio ** exponent, 0.0) ** (1.0 / exponent), 0.0)
    out = mux * np.maximum(fz, 0.0) * left
    return float(out) if out.ndim == 0 else out
