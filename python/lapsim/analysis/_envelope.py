"""The grip a car used, by speed band: lateral, braking and traction acceleration envelopes.

One rule for the log (``lat_acc`` / ``lon_acc``), for a simulated lap (its ``a_x`` / ``a_y``) and
for identification (the tyre's longitudinal acceleration): in each speed band the ``quantile``
of ``|a_y|``, of ``-a_x`` where the car decelerates and of ``a_x`` where it accelerates, each
sample weighted by the time it stands for (a log's uniform samples weigh the same; a lap on a
distance grid weighs ``ds / v``).
"""

from __future__ import annotations

import numpy as np

from lapsim.units import G0, KMH

BAND_WIDTH_KMH = 30.0     # speed bands 20-50, 50-80, 80-110, ... km/h
ENVELOPE_QUANTILE = 0.99  # the table: 99th percentile per band
MIN_BAND_SECONDS = 2.0    # a band with less time than this (per side) gives no value


def weighted_quantile(values, weights, q: float) -> float:
    """The ``q`` quantile of ``values`` with sample ``weights`` (inverse of the weighted CDF, midpoints)."""
    values = np.asarray(values, float)
    weights = np.asarray(weights, float)
    if values.size == 0:
        return float("nan")
    order = np.argsort(values)
    v, w = values[order], weights[order]
    cdf = (np.cumsum(w) - 0.5 * w) / w.sum()
    return float(np.interp(q, cdf, v))


def speed_band_edges(speed_max: float, width_kmh: float = BAND_WIDTH_KMH, start_kmh: float = 20.0) -> np.ndarray:
    """Band edges [m/s] every ``width_kmh`` from ``start_kmh`` up past ``speed_max`` [m/s]."""
    top = max(float(speed_max) * KMH, start_kmh + width_kmh)
    count = int(np.ceil((top - start_kmh) / width_kmh))
    return (start_kmh + width_kmh * np.arange(count + 1)) / KMH


def grip_envelope(speed, lon_acc, lat_acc, weights=None, *, edges=None, quantile: float = ENVELOPE_QUANTILE,
                  min_seconds: float = MIN_BAND_SECONDS) -> list[dict]:
    """Lateral, braking and traction envelope [g] per speed band.

    Parameters
    ----------
    speed, lon_acc, lat_acc : array_like
        m/s and m/s^2, one value per sample; non-finite samples are left out.
    weights : array_like, optional
        Seconds each sample stands for (default: equal weights of one).
    edges : array_like, optional
        Band edges in m/s (default :func:`speed_band_edges` of the top speed).
    quantile : float
        The envelope quantile.
    min_seconds : float
        A side of a band with less weight than this gets NaN (too few samples for a high quantile).

    Returns
    -------
    list of dict
        Per band with any samples: ``v_low_kmh``, ``v_high_kmh``, ``seconds``, ``lateral_g``,
        ``braking_g`` (positive), ``traction_g``.
    """
    v = np.asarray(speed, float)
    ax = np.asarray(lon_acc, float)
    ay = np.asarray(lat_acc, float)
    w = np.ones_like(v) if weights is None else np.asarray(weights, float)
    ok = np.isfinite(v) & np.isfinite(ax) & np.isfinite(ay) & np.isfinite(w) & (w > 0)
    v, ax, ay, w = v[ok], ax[ok], ay[ok], w[ok]
    if v.size == 0:
        return []
    edges = speed_band_edges(v.max()) if edges is None else np.asarray(edges, float)
    rows = []
    for low, high in zip(edges[:-1], edges[1:]):
        band = (v >= low) & (v < high)
        if not band.any():
            continue

        def side(values, select):
            sel = band & select
            if w[sel].sum() < min_seconds:
                return float("nan")
            return weighted_quantile(values[sel], w[sel], quantile) / G0

        rows.append({"v_low_kmh": float(low * KMH), "v_high_kmh": float(high * KMH), "seconds": float(w[band].sum()),
                     "lateral_g": side(np.abs(ay), np.ones_like(band)),
                     "braking_g": side(-ax, ax < 0), "traction_g": side(ax, ax > 0)})
    return rows
