"""Corner report: the lap read corner by corner, measured against simulated (MoTeC / AiM style).

Terms (every one is computed the same way on the measured and on the simulated speed trace)
-------------------------------------------------------------------------------------------
All of it works on one uniform distance grid per lap (the grid of :func:`lapsim.analysis.
compare_lap`: the measured lap's distance, ``ds`` apart), ``v`` the speed on it, ``kappa`` the
track curvature mapped onto it (track distance scaled to the logged length).  A closed lap is
a circle: the grid point at ``s = L`` is the point at ``s = 0``.

corner
    A speed minimum of the *reference* trace (the measured lap, or the fastest of several)
    that is both

    * deep: its topographic prominence (``scipy.signal.find_peaks`` on ``-v``) is at least
      ``min_drop_kmh`` (default 8 km/h): the speed falls and rises again by that much on both
      sides before any lower speed is reached.  A kink taken with a small lift is not a
      corner, and a chicane whose two parts are less than that apart in speed is one corner;
    * curved: somewhere within ``curvature_window_m`` (75 m) of the minimum the radius is
      below ``max_radius_m`` (400 m).  A lift on a straight is not a corner.

    Corners are numbered 1, 2, ... in lap order of their apexes from the start/finish line.
straight maximum ``M_k``
    The highest speed between the apex of corner k and the apex of corner k+1 (for the last
    corner of a closed lap: of corner 1 on the next lap).
apex (reference trace)
    The lowest speed between ``M_{k-1}`` and ``M_k``; its position is ``apex_m``.
exit (reference trace)
    The first point after the apex from which the speed stays at or above
    ``v_exit = max(v_apex,k + exit_recovery (v(M_k) - v_apex,k), v_apex,k+1)`` up to ``M_k``:
    the car has recovered ``exit_recovery`` (one half) of the speed it gains on the following
    straight, and is at least as fast as the next corner's apex (so that every corner is the
    slowest point of its own segment).  ``end_m`` is the exit's position.
segment
    From the previous corner's exit to this corner's exit, ``(start_m, end_m]``: the straight
    and braking zone before the corner, and the corner.  The segments tile the lap.  On a
    closed lap the segment of corner 1 starts at the last corner's exit and crosses the line
    (``start_m > end_m``); on an open track the first one starts at 0 and the last ends at L
    (so there the start, a standing start, can be slower than the first apex).
    The segment boundaries of the reference lap are used for every other trace: the
    simulated lap (on the same grid) and the other laps (moved by the ratio of the lap
    lengths, then to the nearest point of the other lap's GPS path when both have GPS).

Per corner and per trace (measured, simulated), inside the segment:

apex speed, apex position
    The lowest speed of the trace's valley around the reference apex: between the trace's
    highest speed in the segment before the reference apex and its highest speed after it
    (``apex_m`` is the measured one, ``apex_simulated_m`` the simulated one).  On the
    reference lap this is the apex above, the lowest speed of the whole segment; a faster
    trace may leave the previous corner quicker than it takes this one, and then the
    segment's lowest speed is at its start, which is not this corner's apex.
braking point
    Where the speed starts to fall for the corner: the last point before the apex at which the
    speed is within ``brake_onset_kmh`` (1 km/h) of the highest speed between the segment start
    and the apex (the trace's own apex).  For a corner taken with a lift only this is where the lift begins.
entry speed
    The speed at the braking point.
exit speed
    The speed at the segment end (the reference lap's exit).
time, delta
    The time from the segment start to its end, ``time_delta_s = simulated - measured``
    (positive: the simulation is slower there).  The times of the segments add up to the lap
    time, for the measured and the simulated lap alike.

Several laps: every lap gets the table of the reference lap's corners; the best lap of each
corner is the lap with the shortest time in the segment, and the sum of those times is the
"theoretical best lap" (the loggers' "ideal lap") set against the simulated segment times.
"""

from __future__ import annotations

import html as html_module
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
from matplotlib.collections import LineCollection
from matplotlib.colors import TwoSlopeNorm
from scipy.ndimage import maximum_filter1d
from scipy.signal import find_peaks

from lapsim.errors import LapsimError
from lapsim.model import local_tangent_plane
from lapsim.reporting import html_report, new_figure
from lapsim.units import KMH

from ._compare import compare_lap

MIN_DROP_KMH = 8.0           # a corner's speed minimum is at least this deep (prominence)
MAX_CORNER_RADIUS_M = 400.0  # a corner has a radius below this near its minimum
CURVATURE_WINDOW_M = 75.0    # ... within this distance of the minimum
EXIT_RECOVERY = 0.5          # exit: this share of the speed gained on the next straight
BRAKE_ONSET_KMH = 1.0        # braking point: speed within this of the straight's top speed
GPS_MATCH_WINDOW_M = 150.0   # other laps: corner points matched by GPS within this of the first guess
MEASURED_COLOR = "black"     # the traces' colours of lapsim.reporting's figures
SIMULATED_COLOR = "tab:red"

CORNER_KEYS = ("number", "start_m", "end_m", "apex_m",
               "braking_point_measured_m", "braking_point_simulated_m",
               "entry_speed_measured_kmh", "entry_speed_simulated_kmh",
               "apex_speed_measured_kmh", "apex_speed_simulated_kmh",
               "exit_speed_measured_kmh", "exit_speed_simulated_kmh",
               "time_measured_s", "time_simulated_s", "time_delta_s")


# ----------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class CornerZones:
    """Corners found on one speed trace: grid indices of the apexes and exits, in lap order.

    ``n`` is the number of distinct grid points of the lap (a closed lap's point at L is left
    out, it is point 0); ``starts[k]`` is the previous corner's exit (0 for the first corner of
    an open track), ``exits[-1]`` of an open track is the last point.
    """

    apexes: np.ndarray
    exits: np.ndarray
    starts: np.ndarray
    n: int
    closed: bool

    def __len__(self) -> int:
        return int(self.apexes.size)


def _check_trace(distance, speed, curvature) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(distance, float)
    v = np.asarray(speed, float)
    k = np.asarray(curvature, float)
    if x.ndim != 1 or v.shape != x.shape or k.shape != x.shape or x.size < 4:
        raise LapsimError("corners: distance, speed and curvature must be 1-D arrays of one length (>= 4)")
    if not (np.isfinite(x).all() and np.isfinite(v).all() and np.isfinite(k).all()):
        raise LapsimError("corners: distance, speed and curvature must be finite")
    step = np.diff(x)
    if not (step > 0).all() or not np.allclose(step, step.mean(), rtol=1e-6, atol=1e-9):
        raise LapsimError("corners: the distance grid must be uniform and increasing")
    return x, v, k


def find_corners(distance, speed, curvature, *, closed: bool = True, min_drop_kmh: float = MIN_DROP_KMH,
                 max_radius_m: float = MAX_CORNER_RADIUS_M, curvature_window_m: float = CURVATURE_WINDOW_M,
                 exit_recovery: float = EXIT_RECOVERY) -> CornerZones:
    """Corners of one lap's speed trace [m/s] on a uniform grid (definitions in the module doc).

    ``distance`` [m], ``speed`` [m/s] and ``curvature`` [1/m, signed or not] at the distinct
    points of the lap: for a closed lap leave out the point at ``s = L`` (it is point 0).
    Returns the apex and exit indices; a lap without a corner gives an empty result.
    """
    x, v, kappa = _check_trace(distance, speed, curvature)
    if not (math.isfinite(min_drop_kmh) and min_drop_kmh > 0 and max_radius_m > 0 and curvature_window_m >= 0
            and 0 < exit_recovery < 1):
        raise LapsimError("corners: min_drop_kmh and max_radius_m must be > 0, curvature_window_m >= 0 and "
                          "exit_recovery in (0, 1)")
    n = v.size
    ds = float(x[1] - x[0])
    empty = np.array([], int)
    # Search from the top speed on: no corner straddles it, so a closed lap becomes a line with
    # the top speed at both ends.
    top = int(np.argmax(v)) if closed else 0
    order = (np.arange(n) + top) % n
    if closed:
        order = np.append(order, top)
    vr = v[order]
    minima, _ = find_peaks(-vr, prominence=min_drop_kmh / KMH)
    half = int(round(curvature_window_m / ds))
    near = maximum_filter1d(np.abs(kappa), size=2 * half + 1, mode="wrap" if closed else "nearest")
    minima = minima[near[order[minima]] >= 1.0 / max_radius_m]
    if minima.size == 0:
        return CornerZones(empty, empty, empty, n, closed)
    # the straight maxima between corners, then each apex as the lowest point between two of them
    cuts = np.append(minima, vr.size - 1)
    maxima = np.array([m + int(np.argmax(vr[m:c + 1])) for m, c in zip(minima, cuts[1:])], int)
    before = np.concatenate([[int(np.argmax(vr[:minima[0] + 1]))], maxima[:-1]])
    apexes = np.array([b + int(np.argmin(vr[b:m + 1])) for b, m in zip(before, maxima)], int)
    v_apex = vr[apexes]
    next_apex = np.append(v_apex[1:], v_apex[0] if closed else 0.0)
    exits = np.empty_like(apexes)
    for j, (a, m) in enumerate(zip(apexes, maxima)):
        threshold = max(v_apex[j] + exit_recovery * (vr[m] - v_apex[j]), next_apex[j])
        below = np.flatnonzero(vr[a:m + 1] < threshold)
        exits[j] = min(a + int(below[-1]) + 1, m) if below.size else a
    # back to the lap's own indices, numbered in lap order of the apexes
    apexes, exits = order[apexes], order[exits]
    in_lap_order = np.argsort(apexes, kind="stable")
    apexes, exits = apexes[in_lap_order], exits[in_lap_order]
    if closed:
        starts = np.roll(exits, 1)
    else:
        starts = np.concatenate([[0], exits[:-1]])
        exits[-1] = n - 1
    return CornerZones(apexes, exits, starts, n, closed)


def _whole_lap(zones: CornerZones) -> bool:
    """One corner on a closed lap: its segment runs from its exit once round the lap."""
    return zones.closed and len(zones) == 1


def segment_indices(zones: CornerZones, k: int) -> np.ndarray:
    """Grid indices of segment k (0-based), from its start to its end, in the order driven."""
    a, b = int(zones.starts[k]), int(zones.exits[k])
    if b > a or (b == a and not _whole_lap(zones)):
        return np.arange(a, b + 1)
    return np.concatenate([np.arange(a, zones.n), np.arange(0, b + 1)])


def segment_time(zones: CornerZones, k: int, time: np.ndarray, lap_time: float) -> float:
    """Time [s] in segment k; ``time`` at the lap's grid points, ``time[0]`` at the line."""
    a, b = int(zones.starts[k]), int(zones.exits[k])
    if b > a or (b == a and not _whole_lap(zones)):
        return float(time[b] - time[a])
    return float(lap_time - time[a] + time[b] - time[0])


# ----------------------------------------------------------------------------- one trace
def _braking_point(v: np.ndarray, seg: np.ndarray, apex_pos: int, onset: float) -> int:
    """Index (into seg) of the braking point: last point before the apex within ``onset`` of the top."""
    head = v[seg[:apex_pos + 1]]
    top = float(head.max())
    return int(np.flatnonzero(head >= top - onset)[-1])


def trace_measures(zones: CornerZones, distance: np.ndarray, speed: np.ndarray, time: np.ndarray,
                   lap_time: float, *, brake_onset_kmh: float = BRAKE_ONSET_KMH) -> pd.DataFrame:
    """Per corner of ``zones``: braking point, entry, apex and exit speed and segment time of one trace.

    ``distance``, ``speed`` [m/s] and ``time`` [s] at the lap's ``zones.n`` distinct grid points.
    Columns (SI): braking_point_m, entry_speed, apex_m, apex_speed, exit_speed, time.
    """
    onset = brake_onset_kmh / KMH
    rows = []
    for k in range(len(zones)):
        seg = segment_indices(zones, k)
        vs = speed[seg]
        # the valley of this trace around the corner's apex: between its highest speeds before
        # and after the reference apex (a faster trace may leave the previous corner quicker
        # than it takes this one, so the segment's lowest speed need not be this corner's)
        at = np.flatnonzero(seg == zones.apexes[k])
        ref = int(at[0]) if at.size else int(np.argmin(vs))
        top_before = int(np.argmax(vs[:ref + 1]))
        top_after = ref + int(np.argmax(vs[ref:]))
        apex_pos = top_before + int(np.argmin(vs[top_before:top_after + 1]))
        brake_pos = _braking_point(speed, seg, apex_pos, onset)
        rows.append({"braking_point_m": float(distance[seg[brake_pos]]), "entry_speed": float(vs[brake_pos]),
                     "apex_m": float(distance[seg[apex_pos]]), "apex_speed": float(vs[apex_pos]),
                     "exit_speed": float(vs[-1]), "time": segment_time(zones, k, time, lap_time)})
    return pd.DataFrame(rows, columns=["braking_point_m", "entry_speed", "apex_m", "apex_speed", "exit_speed",
                                       "time"])


# ----------------------------------------------------------------------------- the report
@dataclass
class LapCorners:
    """One logged lap, corner by corner, against the simulated lap (``table``: CORNER_KEYS + name,
    apex_simulated_m; km/h, m, s as the column names say)."""

    lap: int
    source: str                        # the log file's name
    lap_time_measured: float
    lap_time_simulated: float
    comparison: object                 # lapsim.analysis.Comparison of this lap
    zones: CornerZones                 # this lap's grid indices of the corners
    table: pd.DataFrame


@dataclass
class CornerReport:
    """Corners of one or more laps of one circuit against one simulated lap."""

    laps: list[LapCorners]
    reference: int                     # index into laps of the lap the corners were found on
    names: dict[int, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    @property
    def reference_lap(self) -> LapCorners:
        return self.laps[self.reference]

    def best(self) -> pd.DataFrame | None:
        """Per corner the lap with the shortest segment time, against the simulation (None for one lap)."""
        if len(self.laps) < 2:
            return None
        times = np.array([lc.table["time_measured_s"].to_numpy() for lc in self.laps])
        best = np.argmin(times, axis=0)
        ref = self.reference_lap.table
        t_best = times[best, np.arange(times.shape[1])]
        return pd.DataFrame({"number": ref["number"], "name": ref["name"],
                             "best_lap": [self.laps[i].lap for i in best],
                             "best_log": [self.laps[i].source for i in best],
                             "time_best_s": t_best, "time_simulated_s": ref["time_simulated_s"],
                             "time_delta_s": ref["time_simulated_s"].to_numpy() - t_best})

    def to_json(self) -> dict:
        """The JSON document of ``lapsim corners`` (module doc; keys as in the issue)."""
        ref = self.reference_lap
        doc = {"lap": ref.lap, "lap_time_measured_s": ref.lap_time_measured,
               "lap_time_simulated_s": ref.lap_time_simulated, "corners": _records(ref.table)}
        if len(self.laps) > 1:
            doc["laps"] = [{"lap": lc.lap, "log": lc.source, "lap_time_measured_s": lc.lap_time_measured,
                            "lap_time_simulated_s": lc.lap_time_simulated, "corners": _records(lc.table)}
                           for lc in self.laps]
            best = self.best()
            doc["best"] = {"theoretical_best_lap_s": float(best["time_best_s"].sum()),
                           "lap_time_simulated_s": ref.lap_time_simulated,
                           "fastest_lap_s": float(min(lc.lap_time_measured for lc in self.laps)),
                           "corners": _records(best)}
        doc["settings"] = dict(self.settings)
        doc["notes"] = list(self.notes)
        return doc

    def csv_table(self) -> pd.DataFrame:
        """Every lap's table stacked, with a ``lap`` column first."""
        return pd.concat([lc.table.assign(log=lc.source, lap=lc.lap)[["log", "lap", *lc.table.columns]]
                          for lc in self.laps],
                         ignore_index=True)


def _records(df: pd.DataFrame) -> list[dict]:
    out = []
    for row in df.to_dict(orient="records"):
        out.append({k: (int(v) if isinstance(v, (np.integer,)) else float(v) if isinstance(v, np.floating) else v)
                    for k, v in row.items()})
    return out


def _lap_grid(comparison, track, closed: bool):
    """(distance, measured speed, simulated speed, measured time, simulated time, curvature) at the
    distinct grid points of a compared lap (a closed lap's point at L left out)."""
    a = comparison.aligned
    cut = slice(0, len(a) - 1) if closed else slice(0, len(a))
    x = a["distance"].to_numpy(float)
    scale = float(comparison.metrics["distance_scale"])
    s_track = np.asarray(track.s, float)
    period = float(track.length) if closed else None
    kappa = np.interp(x / scale, s_track, np.asarray(track.curvature, float), period=period)
    return (x[cut], a["speed_measured"].to_numpy(float)[cut], a["speed_simulated"].to_numpy(float)[cut],
            a["time_measured"].to_numpy(float)[cut], a["time_simulated"].to_numpy(float)[cut], kappa[cut])


def _gps_xy(comparison, n: int, origin: tuple[float, float] | None):
    """East, north [m] of a compared lap's first n grid points from its logged GPS, or None."""
    a = comparison.aligned
    if "latitude" not in a or "longitude" not in a or origin is None:
        return None
    lat, lon = a["latitude"].to_numpy(float)[:n], a["longitude"].to_numpy(float)[:n]
    if not (np.isfinite(lat).all() and np.isfinite(lon).all()):
        return None
    east, north = local_tangent_plane(lat, lon, *origin)
    return np.column_stack([east, north])


def _zones_on(zones: CornerZones, n: int, xy_from=None, xy_to=None) -> CornerZones:
    """The corners of one lap moved onto another lap's grid of ``n`` distinct points.

    First by the share of the lap length (both grids are uniform from 0 to each lap's own
    length); then, when both laps have GPS positions, each point moves to the other lap's
    point nearest to it within ``GPS_MATCH_WINDOW_M`` of that first guess: logged distances
    drift against each other (up to 10 m at Fuji between two laps), which moves a quarter of a
    second between segments at 150 km/h.
    """
    steps_from = zones.n if zones.closed else zones.n - 1
    steps_to = n if zones.closed else n - 1
    window = None
    if xy_from is not None and xy_to is not None:
        step_m = float(np.median(np.hypot(*np.diff(xy_to, axis=0).T))) or 1.0
        window = max(1, int(round(GPS_MATCH_WINDOW_M / step_m)))

    def move(idx):
        at = np.rint(np.asarray(idx, float) * (steps_to / steps_from)).astype(int)
        at = at % n if zones.closed else np.clip(at, 0, n - 1)
        if window is None:
            return at
        out = np.empty_like(at)
        for j, (i_from, guess) in enumerate(zip(np.asarray(idx, int), at)):
            cand = guess + np.arange(-window, window + 1)
            cand = cand % n if zones.closed else cand[(cand >= 0) & (cand < n)]
            gap = np.sum((xy_to[cand] - xy_from[i_from]) ** 2, axis=1)
            out[j] = cand[int(np.argmin(gap))]
        return out

    exits = move(zones.exits)
    if not zones.closed and exits.size:
        exits[-1] = n - 1
    starts = np.roll(exits, 1) if zones.closed else np.concatenate([[0], exits[:-1]]).astype(int)
    return CornerZones(move(zones.apexes), exits, starts, n, zones.closed)


def load_corner_names(path) -> dict[int, str]:
    """Corner names from a TOML file: ``1 = "T1"`` lines (or the same in a ``[corners]`` table).

    Keys are corner numbers (1, 2, ...), values non-empty strings; anything else is a LapsimError.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise LapsimError(f"corner names {path}: cannot read it ({error.strerror or error})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise LapsimError(f"corner names {path}: not valid TOML ({str(error).splitlines()[0]})") from None
    if set(data) == {"corners"} and isinstance(data["corners"], dict):
        data = data["corners"]
    names: dict[int, str] = {}
    for key, value in data.items():
        if not key.strip().isdigit() or int(key) < 1:
            raise LapsimError(f"corner names {path}: key {key!r} is not a corner number (1, 2, ...)")
        if not isinstance(value, str) or not value.strip():
            raise LapsimError(f"corner names {path}: corner {key} must be named by a non-empty string "
                              f"(got {value!r})")
        names[int(key)] = value.strip()
    return names


def corner_report(laps: Sequence, simulated, track, *, reference: int | None = None, ds: float = 1.0,
                  names: dict[int, str] | None = None, min_drop_kmh: float = MIN_DROP_KMH,
                  max_radius_m: float = MAX_CORNER_RADIUS_M, exit_recovery: float = EXIT_RECOVERY,
                  brake_onset_kmh: float = BRAKE_ONSET_KMH) -> CornerReport:
    """Corner tables of logged ``laps`` against the ``simulated`` LapResult on ``track``.

    The corners are found on lap ``reference`` (index into ``laps``; default the fastest)
    from its measured speed and the track curvature (:func:`find_corners`); every lap and the
    simulation are then cut at the same segment boundaries (by the share of the lap length).
    """
    laps = list(laps)
    if not laps:
        raise LapsimError("corners: no lap to analyse")
    if reference is None:
        reference = int(np.argmin([float(lap.lap_time) for lap in laps]))
    closed = bool(getattr(track, "closed", True))
    comparisons = [compare_lap(lap, simulated, ds=ds, track_length=track.length) for lap in laps]
    grids = [_lap_grid(c, track, closed) for c in comparisons]
    x, v_meas, _, _, _, kappa = grids[reference]
    zones = find_corners(x, v_meas, kappa, closed=closed, min_drop_kmh=min_drop_kmh, max_radius_m=max_radius_m,
                         exit_recovery=exit_recovery)
    a_ref = comparisons[reference].aligned
    origin = ((float(a_ref["latitude"].iloc[0]), float(a_ref["longitude"].iloc[0]))
              if "latitude" in a_ref and "longitude" in a_ref and np.isfinite(a_ref["latitude"].iloc[0])
              and np.isfinite(a_ref["longitude"].iloc[0]) else None)
    ref_xy = _gps_xy(comparisons[reference], zones.n, origin)
    names = dict(names or {})
    notes = []
    if len(zones) == 0:
        notes.append(f"no corner found: no speed minimum {min_drop_kmh:g} km/h deep with a radius below "
                     f"{max_radius_m:g} m")
    unknown = sorted(k for k in names if k > len(zones))
    if unknown:
        notes.append(f"corner names for {', '.join(map(str, unknown))} not used: the lap has {len(zones)} corners")
    out = []
    for i, (lap, comp, grid) in enumerate(zip(laps, comparisons, grids)):
        xg, vm, vs, tm, ts, _ = grid
        lap_zones = zones if i == reference else _zones_on(zones, xg.size, ref_xy,
                                                           _gps_xy(comp, xg.size, origin))
        lt_m, lt_s = float(comp.metrics["lap_time_measured_s"]), float(comp.metrics["lap_time_simulated_s"])
        meas = trace_measures(lap_zones, xg, vm, tm, lt_m, brake_onset_kmh=brake_onset_kmh)
        sim = trace_measures(lap_zones, xg, vs, ts, lt_s, brake_onset_kmh=brake_onset_kmh)
        numbers = np.arange(1, len(lap_zones) + 1)
        table = pd.DataFrame({
            "number": numbers,
            "name": [names.get(int(k), "") for k in numbers],
            "start_m": xg[lap_zones.starts] if len(lap_zones) else [],
            "end_m": xg[lap_zones.exits] if len(lap_zones) else [],
            "apex_m": meas["apex_m"],
            "apex_simulated_m": sim["apex_m"],
            "braking_point_measured_m": meas["braking_point_m"],
            "braking_point_simulated_m": sim["braking_point_m"],
            "entry_speed_measured_kmh": KMH * meas["entry_speed"],
            "entry_speed_simulated_kmh": KMH * sim["entry_speed"],
            "apex_speed_measured_kmh": KMH * meas["apex_speed"],
            "apex_speed_simulated_kmh": KMH * sim["apex_speed"],
            "exit_speed_measured_kmh": KMH * meas["exit_speed"],
            "exit_speed_simulated_kmh": KMH * sim["exit_speed"],
            "time_measured_s": meas["time"],
            "time_simulated_s": sim["time"],
            "time_delta_s": sim["time"] - meas["time"],
        })
        out.append(LapCorners(lap=int(getattr(lap, "number", i + 1)), source=Path(str(getattr(lap, "source", ""))).name,
                              lap_time_measured=lt_m, lap_time_simulated=lt_s,
                              comparison=comp, zones=lap_zones, table=table))
    settings = {"min_drop_kmh": min_drop_kmh, "max_radius_m": max_radius_m, "curvature_window_m": CURVATURE_WINDOW_M,
                "exit_recovery": exit_recovery, "brake_onset_kmh": brake_onset_kmh, "ds_m": ds,
                "reference_lap": out[reference].lap}
    return CornerReport(laps=out, reference=reference, names=names, notes=notes, settings=settings)


# ----------------------------------------------------------------------------- figures and page
def _track_path(track):
    """x, y [m] at the track's grid points: its own when it has them, else the integral of the heading."""
    if getattr(track, "x", None) is not None and getattr(track, "y", None) is not None:
        return np.asarray(track.x, float), np.asarray(track.y, float)
    heading = np.asarray(track.heading(), float)
    ds = float(track.ds)
    return (np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * ds)]),
            np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * ds)]))


def _positions(lap_corners: LapCorners, track, distance):
    """x, y of measured distances of a lap (track distance = measured / distance_scale)."""
    tx, ty = _track_path(track)
    ts = np.asarray(track.s, float)
    if getattr(track, "closed", True):
        ts, tx, ty = np.append(ts, track.length), np.append(tx, tx[0]), np.append(ty, ty[0])
    s = np.asarray(distance, float) / float(lap_corners.comparison.metrics["distance_scale"])
    return np.interp(s, ts, tx), np.interp(s, ts, ty)


def _label(row) -> str:
    return f"{int(row['number'])}" + (f" {row['name']}" if row.get("name") else "")


def corner_map_figure(report: CornerReport, track):
    """The track with the reference lap's corner segments coloured by the time delta (sim - meas)
    and the corners numbered at their apexes."""
    lc = report.reference_lap
    a = lc.comparison.aligned
    x_all = a["distance"].to_numpy(float)[:lc.zones.n]
    px, py = _positions(lc, track, x_all)
    delta = np.full(lc.zones.n, np.nan)
    for k in range(len(lc.zones)):
        delta[segment_indices(lc.zones, k)[1:]] = lc.table["time_delta_s"].iloc[k]
    lim = max(float(np.nanmax(np.abs(delta))) if np.isfinite(delta).any() else 0.1, 0.05)
    fig = new_figure(figsize=(8.5, 7.5))
    ax = fig.add_subplot(1, 1, 1)
    every = np.append(np.arange(0, px.size, max(1, px.size // 1000)), 0 if lc.zones.closed else px.size - 1)
    pts = np.column_stack([px[every], py[every]])          # about 1000 pieces draw as well as 5000, faster
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    line = LineCollection(segs, cmap="RdBu_r", norm=TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim),
                          linewidths=5.0, capstyle="round")
    line.set_array(delta[every[1:]])
    ax.add_collection(line)
    ax.plot(px, py, color="0.6", lw=0.4, zorder=0)
    for k, row in lc.table.iterrows():
        i = int(lc.zones.apexes[k])
        ax.annotate(_label(row), (px[i], py[i]), textcoords="offset points", xytext=(8, 8), fontsize=9,
                    fontweight="bold", bbox=dict(boxstyle="circle,pad=0.25" if not row.get("name") else
                                                 "round,pad=0.25", fc="white", ec="black", lw=0.8))
        ax.plot(px[i], py[i], "o", ms=4, color="black")
        e = int(lc.zones.exits[k])
        ax.plot(px[e], py[e], "|", ms=12, mew=2, color="black")
    ax.plot(px[0], py[0], "s", ms=9, mfc="gold", mec="black", ls="none", label="start/finish")
    k = min(px.size - 1, max(3, px.size // 100))
    ax.annotate("", xy=(px[k], py[k]), xytext=(px[0], py[0]), arrowprops=dict(arrowstyle="->", lw=1.2))
    cb = fig.colorbar(line, ax=ax, shrink=0.8)
    cb.set_label("segment time, simulated - measured [s]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Corners of lap {lc.lap} (bars: segment ends at the corner exits; blue: simulation faster)",
                 fontsize=10)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.2)
    return fig


def corner_traces_figure(report: CornerReport, *, columns: int = 4):
    """Per corner of the reference lap: measured and simulated speed over its segment, with the
    braking points (v), apexes (^) of both traces."""
    lc = report.reference_lap
    count = max(len(lc.zones), 1)
    rows = -(-count // columns)
    fig = new_figure(figsize=(3.2 * columns, 2.6 * rows))
    a = lc.comparison.aligned
    n = lc.zones.n
    vm = a["speed_measured"].to_numpy(float)[:n] * KMH
    vs = a["speed_simulated"].to_numpy(float)[:n] * KMH
    length = float(lc.comparison.metrics["lap_length_measured_m"])
    ds = length / n if lc.zones.closed else length / (n - 1)
    for k, row in lc.table.iterrows():
        ax = fig.add_subplot(rows, columns, k + 1)
        seg = segment_indices(lc.zones, k)
        along = np.arange(seg.size) * ds + float(row["start_m"])   # continuous across the line
        ax.plot(along, vm[seg], color=MEASURED_COLOR, lw=1.1)
        ax.plot(along, vs[seg], color=SIMULATED_COLOR, lw=1.1)

        def unwrap(m):
            return m if m >= row["start_m"] - 1e-9 else m + length

        for kind, color, fill in (("measured", MEASURED_COLOR, MEASURED_COLOR), ("simulated", SIMULATED_COLOR, "none")):
            bp = unwrap(row[f"braking_point_{kind}_m"])
            ap = unwrap(row["apex_m" if kind == "measured" else "apex_simulated_m"])
            ax.plot([bp], [row[f"entry_speed_{kind}_kmh"]], "v", ms=6, mec=color, mfc=fill)
            ax.plot([ap], [row[f"apex_speed_{kind}_kmh"]], "^", ms=6, mec=color, mfc=fill)
        ax.set_title(f"{_label(row)}: {row['time_delta_s']:+.2f} s", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
        if k % columns == 0:
            ax.set_ylabel("speed [km/h]", fontsize=8)
    fig.suptitle(f"Speed per corner segment, lap {lc.lap}: measured (black) and simulated (red); "
                 "v braking point, ^ apex (filled: measured); x: lap distance [m], past the lap length across the line", fontsize=9)
    fig.tight_layout()
    return fig


def _shown(df: pd.DataFrame) -> pd.DataFrame:
    out = df.copy()
    for c in out.columns:
        if out[c].dtype.kind == "f":
            out[c] = out[c].round(3 if c.endswith("_s") else 1)
    if "name" in out and not out["name"].astype(bool).any():
        out = out.drop(columns="name")
    return out


def corners_html(report: CornerReport, track, *, title: str, parameters: dict | None = None,
                 notes: Sequence[str] = (), map_figure=None, credit: str | None = None) -> str:
    """The ``lapsim corners --report`` page: tables, the map, the per-corner traces, the definitions.

    ``map_figure``: the :func:`corner_map_figure` of the report if it is drawn already.
    """
    lc = report.reference_lap
    intro = (f"<p>Lap {lc.lap}: measured {lc.lap_time_measured:.3f} s, simulated {lc.lap_time_simulated:.3f} s "
             f"({len(lc.zones)} corners).  Each segment runs from the previous corner's exit to this "
             f"corner's exit; delta = simulated - measured.</p>")
    if credit:
        intro += f'<p class="note">Data: {html_module.escape(credit)}</p>'
    sections: list = [(f"Corners of lap {lc.lap}", _shown(lc.table))]
    if len(lc.zones):
        sections += [("Track map: segments coloured by time delta", map_figure or corner_map_figure(report, track)),
                     ("Speed traces per corner", corner_traces_figure(report))]
    best = report.best()
    if best is not None:
        sections.append(("Best of each corner across laps (theoretical best lap) against the simulation",
                         [f"<p>Theoretical best lap {best['time_best_s'].sum():.3f} s, fastest lap "
                          f"{min(x.lap_time_measured for x in report.laps):.3f} s, simulated "
                          f"{lc.lap_time_simulated:.3f} s.</p>", _shown(best)]))
        for other in report.laps:
            if other is not lc:
                sections.append((f"Corners of lap {other.lap} ({other.lap_time_measured:.3f} s)",
                                 _shown(other.table)))
    doc = __doc__.split("Terms", 1)[1].split("\n", 2)[2]
    sections.append(("Definitions", f"<pre>{html_module.escape(doc.strip())}</pre>"))
    if parameters:
        sections.append(("Run parameters", {**parameters, **{f"setting: {k}": v for k, v in report.settings.items()}}))
    all_notes = [*report.notes, *notes]
    if all_notes:
        sections.append(("Notes", "<ul>" + "".join(f"<li>{html_module.escape(str(m))}</li>" for m in all_notes)
                         + "</ul>"))
    return html_report(title, sections, intro=intro)
