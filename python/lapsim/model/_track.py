"""Circuits as curvature against distance (paper section 2.6), from arcs, XY lines or GPS.

A Track is sampled on a uniform distance grid. For a closed lap the grid does not repeat the
start point: s runs 0 .. length - ds and every operation wraps around.

This module holds the Track and the arcs-and-straights route; the XY and GPS routes are in
:mod:`lapsim.model._track_lines` (the noisy-GPS smoother in :mod:`lapsim.model._closed_line`,
the projection in :mod:`lapsim.model._geodesy`) and the circuit files in
:mod:`lapsim.model._track_files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from lapsim.errors import TrackError

__all__ = ["Track", "EXAMPLE_TRACK", "track_from_segments"]

EXAMPLE_TRACK = Path(__file__).resolve().parents[1] / "data" / "example_circuit.csv"

SEGMENT_TYPES = {"straight": 0, "left": 1, "right": -1}   # sign of the curvature
MAX_LAP_LENGTH_M = 100_000.0        # longer than any circuit (Isle of Man TT: 60.7 km); a typo beyond
MAX_GRID_POINTS = 1_000_000         # 8 MB an array (the spline fit's is 8 times denser); more helps no one


@dataclass(frozen=True, eq=False)
class Track:
    """Signed curvature (left positive) on a uniform distance grid, plus optional geometry."""

    name: str
    s: np.ndarray
    curvature: np.ndarray
    elevation: np.ndarray | None = None
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    closed: bool = True
    # Curvature in the middle of each step s_i -> s_i + ds, where the geometry there is known
    # (a track resampled from a finer one). The QSS midpoint stages use it: on a coarse grid
    # the mean of two points misses where a corner's curvature bends (bundled circuit at 5 m:
    # 0.0308 1/m for 0.0352 at a hairpin exit). None: the mean of the two points.
    curvature_mid: np.ndarray | None = None

    def __post_init__(self):
        s = _frozen_array(self.s, "s", self.name)
        if s.size < 2:
            raise TrackError(f"track {self.name!r}: needs at least 2 grid points (got {s.size})")
        step = np.diff(s)
        ds = (s[-1] - s[0]) / (s.size - 1)
        if s[0] != 0 or not ds > 0 or not np.allclose(step, ds, rtol=1e-6, atol=1e-9):
            raise TrackError(f"track {self.name!r}: s must be a uniform grid starting at 0")
        object.__setattr__(self, "s", s)
        for field in ("curvature", "elevation", "x", "y", "curvature_mid"):
            value = getattr(self, field)
            if value is None:
                if field == "curvature":
                    raise TrackError(f"track {self.name!r}: curvature is required")
                continue
            value = _frozen_array(value, field, self.name)
            if value.shape != s.shape:
                raise TrackError(f"track {self.name!r}: {field} has {value.size} points, s has {s.size}")
            object.__setattr__(self, field, value)
        if (self.x is None) != (self.y is None):
            raise TrackError(f"track {self.name!r}: give both x and y or neither")

    @property
    def ds(self) -> float:
        """Grid step [m]."""
        return float((self.s[-1] - self.s[0]) / (self.s.size - 1))

    @property
    def length(self) -> float:
        """Lap length [m]: a closed lap includes the step from the last point back to the start."""
        return float(self.s[-1] + self.ds) if self.closed else float(self.s[-1])

    def resampled(self, ds: float) -> "Track":
        """Linear resampling; ds is adjusted slightly so that it divides the lap length."""
        ds = positive_number(ds, "ds", TrackError)
        if self.closed:
            check_grid(self.length, ds, self.name)
            n = max(2, round(self.length / ds))
            s_new = np.arange(n) * (self.length / n)
            period = self.length
        else:
            check_grid(self.length, ds, self.name)
            n = max(1, round(self.length / ds))
            s_new = np.linspace(0.0, self.length, n + 1)
            period = None

        def resample(values):
            return None if values is None else np.interp(s_new, self.s, values, period=period)

        # the curvature in the middle of the new steps, from everything this track knows
        # (its points and its own step middles), so that a coarse grid keeps a corner's shape
        s_known, k_known = self.s, self.curvature
        if self.curvature_mid is not None:
            s_known = np.column_stack([self.s, self.s + 0.5 * self.ds]).ravel()
            k_known = np.column_stack([self.curvature, self.curvature_mid]).ravel()
            if not self.closed:
                s_known, k_known = s_known[:-1], k_known[:-1]
        s_mid = s_new + 0.5 * (s_new[1] - s_new[0])
        k_mid = np.interp(s_mid, s_known, k_known, period=period)
        if not self.closed:
            k_mid[-1] = self.curvature[-1]      # no step after the last point
        return Track(self.name, s_new, resample(self.curvature), resample(self.elevation),
                     resample(self.x), resample(self.y), self.closed, k_mid)

    def grade(self) -> np.ndarray:
        """d(elevation)/ds [-] (tan of the slope); zeros without elevation."""
        if self.elevation is None:
            return np.zeros_like(self.s)
        return _derivative(self.elevation, self.ds, self.closed)

    def heading(self) -> np.ndarray:
        """Direction of travel [rad], continuous: from x, y when known, else the integral of curvature."""
        if self.x is not None:
            dx = _derivative(self.x, self.ds, self.closed)
            dy = _derivative(self.y, self.ds, self.closed)
            return np.unwrap(np.arctan2(dy, dx))
        k = self.curvature
        return np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * self.ds)])


def _frozen_array(values, field: str, name: str) -> np.ndarray:
    try:
        array = np.array(values, dtype=float).reshape(-1) if np.ndim(values) <= 1 else None
    except (TypeError, ValueError):
        array = None
    if array is None:
        raise TrackError(f"track {name!r}: {field} must be a 1-D array of numbers")
    if not np.all(np.isfinite(array)):
        raise TrackError(f"track {name!r}: {field} contains NaN or inf")
    array.setflags(write=False)
    return array


def _derivative(values: np.ndarray, ds: float, closed: bool) -> np.ndarray:
    """Central differences; a closed lap wraps around instead of using one-sided ends."""
    if closed:
        return (np.roll(values, -1) - np.roll(values, 1)) / (2.0 * ds)
    return np.gradient(values, ds)


def positive_number(value, name: str, error=TrackError) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{name} must be a number (got {value!r})")
    if not (math.isfinite(value) and value > 0):
        raise error(f"{name} must be > 0 and finite (got {value!r})")
    return float(value)


def check_grid(length: float, ds: float, name: str) -> None:
    """TrackError for a lap no circuit has, or a grid of ``length / ds`` points too large for memory (a 1e9 m segment used to end in MemoryError or the OOM killer)."""
    if not length <= MAX_LAP_LENGTH_M:
        raise TrackError(f"track {name!r}: lap length {length:.6g} m is longer than any circuit "
                         f"(limit {MAX_LAP_LENGTH_M / 1000:.0f} km): check the lengths and their units")
    n = length / ds
    if not n <= MAX_GRID_POINTS:
        raise TrackError(f"track {name!r}: a {length:.0f} m lap at ds = {ds:g} m needs {n:.3g} grid points "
                         f"(limit {MAX_GRID_POINTS:.0e}): use a larger ds")


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise TrackError(f"{name} must be an integer >= 1 (got {value!r})")
    return int(value)


# --------------------------------------------------------------------------- arcs and straights


def track_from_segments(types, lengths_m, radii_m, *, upsample=16, window=20,
                        straight_radius_m=600.0, base_step_m=16.0, name="") -> Track:
    """The paper's "rolling mean track data": constant-radius arcs and straights, smoothed.

    Each segment is sampled at about ``base_step_m`` (at least once), linearly upsampled
    ``upsample`` times and smoothed by a centred rolling mean of ``window`` samples that wraps
    around the lap. As in the paper the radius magnitude is averaged (straights count as
    ``straight_radius_m``); the left/right sign comes from the averaged turn direction, so a
    left-right flick does not average the radius through zero. x, y are the exact geometry of
    the arcs and straights (without the smoothing), which closes if the layout does.
    """
    upsample, window = _count(upsample, "upsample"), _count(window, "window")
    straight_radius = positive_number(straight_radius_m, "straight_radius_m")
    base_step = positive_number(base_step_m, "base_step_m")
    types, lengths, radii = list(types), list(lengths_m), list(radii_m)
    if not len(types) == len(lengths) == len(radii):
        raise TrackError(f"track {name!r}: types, lengths_m and radii_m differ in length "
                         f"({len(types)}, {len(lengths)}, {len(radii)})")
    if not types:
        raise TrackError(f"track {name!r}: no segments")

    direction, length, radius = [], [], []
    for i, (kind, seg_length, seg_radius) in enumerate(zip(types, lengths, radii), start=1):
        where = f"track {name!r} segment {i}"
        kind_key = str(kind).strip().lower()
        if kind_key not in SEGMENT_TYPES:
            raise TrackError(f"{where}: unknown type {kind!r} (expected straight, left or right)")
        length.append(positive_number(seg_length, f"{where}: length_m"))
        direction.append(SEGMENT_TYPES[kind_key])
        radius.append(straight_radius if kind_key == "straight"
                      else positive_number(seg_radius, f"{where}: radius_m"))
    direction, length, radius = map(np.asarray, (direction, length, radius))
    starts = np.concatenate([[0.0], np.cumsum(length)])
    lap = float(starts[-1])
    check_grid(lap, base_step / upsample, name)

    # Coarse piecewise-constant samples at the centres of equal cells of each segment.
    cells = np.maximum(1, np.round(length / base_step).astype(int))
    coarse_s = np.concatenate([starts[i] + (np.arange(c) + 0.5) * length[i] / c
                               for i, c in enumerate(cells)])
    segment_of = np.repeat(np.arange(length.size), cells)

    n = max(2, round(lap * upsample / base_step))
    s = np.arange(n) * (lap / n)
    fine_radius = np.interp(s, coarse_s, radius[segment_of], period=lap)
    fine_direction = np.interp(s, coarse_s, direction[segment_of].astype(float), period=lap)
    mean_radius = circular_rolling_mean(fine_radius, window)
    sign = np.where(circular_rolling_mean(fine_direction, window) >= 0.0, 1.0, -1.0)

    x, y = _arc_geometry(s, starts, direction / np.where(direction == 0, np.inf, radius))
    return Track(name, s, sign / mean_radius, x=x, y=y, closed=True)


def circular_rolling_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Centred pandas rolling mean on a closed lap: the ends borrow from each other."""
    if window == 1:
        return values.copy()
    pad = window
    padded = np.pad(values, pad, mode="wrap")
    rolled = pd.Series(padded).rolling(window, center=True).mean().to_numpy()
    return rolled[pad:pad + values.size]


def _arc_geometry(s: np.ndarray, starts: np.ndarray, curvature: np.ndarray):
    """Exact x, y at distances s along consecutive constant-curvature pieces, starting east at 0, 0."""
    x0 = np.zeros(curvature.size)
    y0 = np.zeros(curvature.size)
    h0 = np.zeros(curvature.size)
    x = y = h = 0.0
    for i, k in enumerate(curvature):
        x0[i], y0[i], h0[i] = x, y, h
        x, y, h = _advance(x, y, h, k, starts[i + 1] - starts[i])
    i = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, curvature.size - 1)
    return _advance(x0[i], y0[i], h0[i], curvature[i], s - starts[i])[:2]


def _advance(x, y, heading, k, distance):
    """Position and heading after ``distance`` along a constant curvature k (0 = straight)."""
    k = np.asarray(k, dtype=float)
    turn = k * distance
    straight = np.abs(turn) < 1e-12
    k_safe = np.where(straight, 1.0, k)
    dx = np.where(straight, distance * np.cos(heading), (np.sin(heading + turn) - np.sin(heading)) / k_safe)
    dy = np.where(straight, distance * np.sin(heading), (np.cos(heading) - np.cos(heading + turn)) / k_safe)
    if np.ndim(dx) == 0:
        return float(x + dx), float(y + dy), float(heading + turn)
    return x + dx, y + dy, heading + turn
