"""Interpolation of logged channels, shared by the reader's gap repairs and the laps: NaN-aware,
and angles (``ANGLE_CHANNELS``) interpolated on their unwrapped series.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ANGLE_CHANNELS", "interp_column"]

ANGLE_CHANNELS = ("heading",)



def _wrap_like(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Wrap angles into the range the reference uses: [0, 2pi) if it has no negative values, else (-pi, pi]."""
    ref = reference[np.isfinite(reference)]
    if ref.size and ref.min() >= 0.0:
        return np.mod(values, 2.0 * np.pi)
    return np.pi - np.mod(np.pi - values, 2.0 * np.pi)


def interp_column(x_new, x, y, *, angle: bool = False) -> np.ndarray:
    """np.interp that tolerates NaN in y (NaN where a neighbour is NaN) and angles."""
    x_new = np.asarray(x_new, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.size == 0:
        return np.full(x_new.shape, np.nan)
    ok = np.isfinite(y)
    if angle and ok.any():
        work = y.copy()
        work[ok] = np.unwrap(y[ok])
        out = np.interp(x_new, x, np.where(ok, work, 0.0))
        out = _wrap_like(out, y)
    else:
        out = np.interp(x_new, x, np.where(ok, y, 0.0))
    bad = np.interp(x_new, x, (~ok).astype(float))
    out[bad > 1e-12] = np.nan
    # exact hits on a valid sample are always that sample
    return out

