"""Simulation against measurement: one simulated lap against one logged lap (paper sections 3.1, 4).

Alignment
---------
Both laps are put on one distance grid: the measured lap's distance (``Lap.data.distance``),
``0 .. L_meas`` in ``n = round(L_meas / ds)`` equal steps, both ends included.  The simulated
lap (``LapResult.table``: columns ``t, s, v``; by distance for QSS, by time for the FMU lap, ``s``
increasing) is mapped onto it by scaling its distance with

    distance_scale = L_meas / L_sim

where ``L_sim`` is the simulated track length (``track_length=``, else inferred from the table:
a QSS table of a closed lap stops one step before the line, and the step back to ``s = 0`` is
added with ``t = lap_time`` and the speed at ``s = 0``).  The scale absorbs the small difference
between the logged distance and the circuit model; a difference of more than 3 % means the
wrong track (or the wrong lap) and is a LapsimError.  Times are never scaled: each lap keeps
its own lap time.

Metrics (``Comparison.metrics``, JSON-ready; SI unless the key names another unit)
-------------------------------------------------------------------------------
``speed_error = v_sim - v_meas`` at every grid point (positive: the simulation is faster there).

=============================  ===========================================================
lap_time_measured_s            the logged lap time (``Lap.lap_time``)
lap_time_simulated_s           ``LapResult.lap_time``
lap_time_error_pct             ``100 (sim - meas) / meas``: the paper's sign, +0.17 % means the
                               simulation is slower than the car
speed_rmse_kmh                 RMSE of the speed weighted by the time-step distribution (the
                               paper's error measure): every grid point counts with the time
                               the car spent there, ``w_i = ds_i / v_meas,i`` (``ds_i`` the
                               grid cell of point i, half a step at both ends; ``v_meas``
                               floored at 1 m/s).  This is what the RMSE over the logger's
                               uniform time samples converges to; slow corners count more
                               than on a distance basis.
                               ``sqrt(sum w_i e_i^2 / sum w_i)``
speed_rmse_unweighted_kmh      the same with ``w_i = ds_i`` (every metre counts the same)
max_speed_error_kmh, _at_m     largest ``speed_error`` (sim faster) and its measured distance
min_speed_error_kmh, _at_m     most negative ``speed_error`` (sim slower) and its distance
sector_deltas_s                per sector, ``sim - measured`` sector time; they sum to the lap
                               time difference
sector_boundaries_m            sector limits on the measured distance, 0 and L_meas included
distance_scale                 ``L_meas / L_sim``
lap_length_measured_m          ``L_meas``;  lap_length_simulated_m: ``L_sim``
top_speed_measured_kmh         maximum logged speed over the lap
top_speed_simulated_kmh        maximum simulated speed
method                         ``LapResult.method``
=============================  ===========================================================

Batch cost (estimation)
-----------------------
:func:`measured_on_grid` puts a logged lap on a Track's own grid (the grid of the QSS speed
traces) with the time-step weights, and :func:`speed_rmse_batch` costs N speed traces against
it in one vectorised call: ``speed_rmse_batch(qss_batch(track, car, params,
return_speed=True).speed, *measured_on_grid(lap, track))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import pandas as pd

from lapsim.errors import LapsimError
from lapsim.units import KMH

MAX_LENGTH_MISMATCH = 0.03   # relative; larger means the wrong track
MIN_WEIGHT_SPEED = 1.0       # m/s; floor of v_meas in the time weights
BRAKING_DROP_KMH = 8.0       # a braking phase must lose at least this much speed
MAX_CALIBRATION_GAP_S = 2.0  # s; a longer gap in a required channel is refused for calibration
MIN_CURVATURE_CORRELATION = 0.5   # circuit curvature against a_y / v^2 of the log (the right one: ~0.98)
CURVATURE_MIN_SPEED = 10.0        # m/s; below it a_y / v^2 is noise over a small number
CURVATURE_WINDOW_M = 25.0         # m; moving average of both curvatures before the correlation


@dataclass
class Comparison:
    """A simulated lap against a measured lap on one distance grid.

    ``aligned`` columns (SI): distance (measured), time_measured, time_simulated, time_delta
    (sim - meas), speed_measured, speed_simulated, speed_error (sim - meas), weight (the time-step
    weight ``ds_i / v_meas``, s), and, when logged, the measured lat_acc, lon_acc, latitude,
    longitude; ``simulated_a_x``/``simulated_a_y`` and gear when the table has them.
    """

    metrics: dict
    aligned: pd.DataFrame
    method: str = "qss"
    source: str = ""
    notes: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- helpers
def _increasing(x: np.ndarray, *others: np.ndarray):
    """Keep the first sample of every run where x does not increase (car standing still)."""
    x = np.asarray(x, float)
    if x.size == 0:
        return (x, *others)
    running = np.maximum.accumulate(np.where(np.isfinite(x), x, -np.inf))
    keep = np.concatenate([[True], x[1:] > running[:-1]]) & np.isfinite(x)
    return (x[keep], *(np.asarray(o, float)[keep] for o in others))


def _check_length(l_meas: float, l_sim: float) -> float:
    if not (math.isfinite(l_sim) and l_sim > 0):
        raise LapsimError(f"compare: the simulated lap has no usable length ({l_sim!r} m)")
    scale = l_meas / l_sim
    if abs(scale - 1.0) > MAX_LENGTH_MISMATCH:
        raise LapsimError(f"compare: track and log lengths differ by {100 * (l_sim - l_meas) / l_meas:+.1f} % "
                          f"(track {l_sim:.0f} m, logged lap {l_meas:.0f} m): wrong track or lap?")
    return scale


def _measured_profile(lap) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(distance, time, speed, length) of the logged lap, distance strictly increasing."""
    data = lap.data
    missing = [c for c in ("time", "distance", "speed") if c not in data]
    if missing:
        raise LapsimError(f"compare: lap {getattr(lap, 'number', '?')} has no {', '.join(missing)} channel "
                          f"(lap has: {', '.join(map(str, data.columns))})")
    d, t, v = _increasing(data["distance"].to_numpy(float), data["time"].to_numpy(float),
                          data["speed"].to_numpy(float))
    if d.size < 2 or d[-1] <= d[0]:
        raise LapsimError(f"compare: lap {getattr(lap, 'number', '?')} has no usable distance")
    ok = np.isfinite(v)
    if ok.sum() < 2:
        raise LapsimError(f"compare: lap {getattr(lap, 'number', '?')} has no valid speed samples")
    if not ok.all():
        v = np.interp(d, d[ok], v[ok])   # bridged; compare_lap says so in its notes
    return d, t, v, float(d[-1])


def channel_gaps(lap, channels: Sequence[str] = ("speed",), min_gap_s: float = 0.0
                 ) -> list[tuple[str, float, float]]:
    """``(channel, t_from, t_to)`` [s of lap time] of every run of missing samples in the lap's
    ``channels`` whose valid neighbours are more than ``min_gap_s`` apart (the ends of the lap
    count as neighbours).  Reading the log already bridged the gaps up to 0.5 s
    (:func:`lapsim.logs.read_log`); what is left is data the logger does not have.
    """
    data = lap.data
    t = data["time"].to_numpy(float)
    out = []
    for channel in channels:
        if channel not in data:
            continue
        missing = ~np.isfinite(data[channel].to_numpy(float))
        if not missing.any():
            continue
        idx = np.flatnonzero(missing)
        for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
            a, b = max(run[0] - 1, 0), min(run[-1] + 1, len(t) - 1)
            if t[b] - t[a] > min_gap_s:
                out.append((channel, float(t[a]), float(t[b])))
    return out


def describe_gaps(gaps, limit: int = 3) -> str:
    """'speed 41.2..51.3 s (10.1 s); ...' for :func:`channel_gaps`' list."""
    text = "; ".join(f"{c} {a:.1f}..{b:.1f} s ({b - a:.1f} s)" for c, a, b in gaps[:limit])
    return text + (f"; +{len(gaps) - limit} more" if len(gaps) > limit else "")


def _gap_mask(lap, at_distance: np.ndarray, channel: str = "speed") -> np.ndarray:
    """True at the distances that fall inside a gap of ``channel`` (no measurement there)."""
    d = lap.data["distance"].to_numpy(float)
    t = lap.data["time"].to_numpy(float)
    mask = np.zeros(np.shape(at_distance), bool)
    ok = np.isfinite(d)
    for _, t_a, t_b in channel_gaps(lap, (channel,)):
        d_a, d_b = np.interp([t_a, t_b], t[ok], d[ok])
        mask |= (at_distance > d_a) & (at_distance < d_b)
    return mask


def circuit_mismatch(lap, track) -> list[str]:
    """Warnings when ``track`` does not look like the circuit of the logged ``lap``.

    The length is checked by :func:`compare_lap` (more than 3 % apart is an error).  Where the
    log has lat_acc and speed, the circuit's curvature is compared with the lap's a_y / v^2
    (above 10 m/s, both averaged over 25 m, the track's distance scaled to the lap's): their
    correlation is ~0.98 for the Fuji laps against their own GPS circuit and ~0 against the
    bundled example circuit of nearly the same length.  Below 0.5 the circuit, its direction
    or its start line does not match the log.
    """
    data = lap.data
    if not all(c in data for c in ("lat_acc", "speed", "distance")):
        return []
    d, v, ay = (data[c].to_numpy(float) for c in ("distance", "speed", "lat_acc"))
    ok = np.isfinite(d) & np.isfinite(v) & np.isfinite(ay) & (v > CURVATURE_MIN_SPEED)
    if ok.sum() < 10 or not np.all(np.diff(d[np.isfinite(d)]) >= 0):
        return []
    s = np.asarray(track.s, float) * (d[np.isfinite(d)][-1] / float(track.length))
    inside = (s >= d[ok][0]) & (s <= d[ok][-1])
    logged = np.interp(s, d[ok], ay[ok] / v[ok] ** 2)
    window = max(1, int(round(CURVATURE_WINDOW_M / max(float(track.ds), 1e-9))))
    kernel = np.ones(window) / window
    a = np.convolve(logged, kernel, mode="same")[inside]
    b = np.convolve(np.asarray(track.curvature, float), kernel, mode="same")[inside]
    if a.size < 10 or np.std(a) == 0 or np.std(b) == 0:
        return []
    r = float(np.corrcoef(a, b)[0, 1])
    if r >= MIN_CURVATURE_CORRELATION:
        return []
    name = getattr(track, "name", "") or "the circuit"
    why = "a mirror image: the opposite direction?" if r <= -MIN_CURVATURE_CORRELATION else \
        "wrong circuit, direction or start line?"
    return [f"the curvature of {name} does not follow a_y/v^2 of lap {getattr(lap, 'number', '?')} "
            f"(correlation {r:.2f}, expected > {MIN_CURVATURE_CORRELATION}): {why}"]


def _simulated_profile(simulated, track_length: float | None):
    """(s, t, v, L_sim) of a LapResult, s increasing and ending at the line (s = L_sim, t = lap time)."""
    table = simulated.table
    missing = [c for c in ("t", "s", "v") if c not in table]
    if missing:
        raise LapsimError(f"compare: the simulated lap table has no {', '.join(missing)} column")
    s, t, v = _increasing(table["s"].to_numpy(float), table["t"].to_numpy(float), table["v"].to_numpy(float))
    if s.size < 2:
        raise LapsimError("compare: the simulated lap has fewer than 2 points")
    lap_time = float(simulated.lap_time)
    if not (math.isfinite(lap_time) and lap_time > 0):
        raise LapsimError(f"compare: the simulated lap time is not a positive number ({lap_time!r})")
    closing = lap_time > t[-1] * (1 + 1e-12) + 1e-9   # the table stops before the line
    if track_length is None:
        track_length = s[-1] + (s[-1] - s[-2]) if closing else s[-1]
    track_length = float(track_length)
    if s[-1] < track_length - 1e-9:
        # closed-lap QSS table: the last step back to the line, at the speed of s = 0
        s = np.append(s, track_length)
        t = np.append(t, lap_time)
        v = np.append(v, v[0])
    elif s[-1] > track_length + 1e-9:
        # an FMU run that went past the line: cut at the line
        cut = np.searchsorted(s, track_length)
        t_end, v_end = np.interp(track_length, s, t), np.interp(track_length, s, v)
        s = np.append(s[:cut], track_length)
        t = np.append(t[:cut], t_end)
        v = np.append(v[:cut], v_end)
    return s, t, v, track_length


def _sector_bounds(sectors, length: float) -> np.ndarray:
    if isinstance(sectors, (int, np.integer)) and not isinstance(sectors, bool):
        if sectors < 1:
            raise LapsimError(f"compare: sectors must be >= 1 (got {sectors})")
        return np.linspace(0.0, length, int(sectors) + 1)
    try:
        inner = np.asarray([float(b) for b in sectors], float)
    except (TypeError, ValueError):
        raise LapsimError(f"compare: sectors must be a count or a list of boundaries in m (got {sectors!r})") \
            from None
    tol = 1e-9 * max(length, 1.0)
    inner = inner[(np.abs(inner) > tol) & (np.abs(inner - length) > tol)]   # 0 and L may be given
    if not np.all(np.isfinite(inner)) or np.any(np.diff(inner) <= 0) or np.any(inner <= 0) \
            or np.any(inner >= length):
        raise LapsimError(f"compare: sector boundaries must increase strictly inside the lap, 0 .. {length:.1f} m "
                          f"(got {[float(b) for b in sectors]!r})")
    return np.concatenate([[0.0], inner, [length]])


def _cell_widths(x: np.ndarray) -> np.ndarray:
    """Distance owned by each grid point: half the steps either side (trapezoid)."""
    step = np.diff(x)
    w = np.empty_like(x)
    w[0] = 0.5 * step[0]
    w[-1] = 0.5 * step[-1]
    w[1:-1] = 0.5 * (step[:-1] + step[1:])
    return w


def weighted_rmse(error, weights) -> float:
    """``sqrt(sum_j w_j e_j^2 / sum_j w_j)``: the one RMSE of lapsim (batched: :func:`speed_rmse_batch`).

    With the time-step weights ``w_j = ds / v_j`` of :func:`measured_on_grid` it is the RMSE over
    time, as the logger sampled it, not over distance.
    """
    error = np.asarray(error, float)
    weights = np.asarray(weights, float)
    return float(np.sqrt(np.sum(weights * error * error) / np.sum(weights)))


# ----------------------------------------------------------------------------- compare_lap
def compare_lap(lap, simulated, *, sectors: int | Sequence[float] = 3, ds: float = 1.0,
                track_length: float | None = None) -> Comparison:
    """Align ``simulated`` (a LapResult) with the logged ``lap`` by distance; metrics as in the module doc.

    ``sectors``: a number of equal-length sectors, or the sector boundaries [m of measured
    distance] between the start and the finish line.  ``ds``: grid step [m].  ``track_length``:
    the simulated track's lap length (``Track.length``); inferred from the table if omitted.
    """
    if not (isinstance(ds, (int, float)) and math.isfinite(ds) and ds > 0):
        raise LapsimError(f"compare: ds must be > 0 m (got {ds!r})")
    d_m, t_m, v_m, l_meas = _measured_profile(lap)
    gaps = channel_gaps(lap, ("speed",))
    notes = [f"measured speed bridged linearly over {len(gaps)} gap(s) in the comparison: {describe_gaps(gaps)}"] \
        if gaps else []
    s_s, t_s, v_s, l_sim = _simulated_profile(simulated, track_length)
    scale = _check_length(l_meas, l_sim)
    s_s = s_s * scale

    n = max(int(round(l_meas / ds)), 2)
    x = np.linspace(0.0, l_meas, n + 1)
    speed_meas = np.interp(x, d_m, v_m)
    time_meas = np.interp(x, d_m, t_m)
    time_meas[-1] = float(lap.lap_time)          # the lap time is the logger's
    speed_sim = np.interp(x, s_s, v_s)
    time_sim = np.interp(x, s_s, t_s)
    time_sim[-1] = float(simulated.lap_time)
    err = speed_sim - speed_meas

    cell = _cell_widths(x)
    weight = cell / np.maximum(speed_meas, MIN_WEIGHT_SPEED)

    bounds = _sector_bounds(sectors, l_meas)
    tb_m = np.interp(bounds, x, time_meas)
    tb_s = np.interp(bounds, x, time_sim)
    deltas = np.diff(tb_s) - np.diff(tb_m)

    i_max, i_min = int(np.argmax(err)), int(np.argmin(err))
    lt_m, lt_s = float(lap.lap_time), float(simulated.lap_time)
    metrics: dict[str, Any] = {
        "lap_time_measured_s": lt_m,
        "lap_time_simulated_s": lt_s,
        "lap_time_error_pct": 100.0 * (lt_s - lt_m) / lt_m,
        "speed_rmse_kmh": KMH * weighted_rmse(err, weight),
        "speed_rmse_unweighted_kmh": KMH * weighted_rmse(err, cell),
        "max_speed_error_kmh": KMH * float(err[i_max]),
        "max_speed_error_at_m": float(x[i_max]),
        "min_speed_error_kmh": KMH * float(err[i_min]),
        "min_speed_error_at_m": float(x[i_min]),
        "sector_deltas_s": [float(dv) for dv in deltas],
        "sector_boundaries_m": [float(b) for b in bounds],
        "distance_scale": float(scale),
        "lap_length_measured_m": float(l_meas),
        "lap_length_simulated_m": float(l_sim),
        "top_speed_measured_kmh": KMH * float(np.nanmax(lap.data["speed"].to_numpy(float))),
        "top_speed_simulated_kmh": KMH * float(np.nanmax(simulated.table["v"].to_numpy(float))),
        "method": str(getattr(simulated, "method", "")),
    }

    aligned = {
        "distance": x, "time_measured": time_meas, "time_simulated": time_sim,
        "time_delta": time_sim - time_meas, "speed_measured": speed_meas, "speed_simulated": speed_sim,
        "speed_error": err, "weight": weight,
    }
    d_all = lap.data["distance"].to_numpy(float)
    for col in ("lat_acc", "lon_acc", "latitude", "longitude", "engine_speed", "throttle"):
        if col in lap.data:
            dk, yk = _increasing(d_all, lap.data[col].to_numpy(float))
            ok = np.isfinite(yk)
            if ok.sum() >= 2:
                aligned[col] = np.interp(x, dk[ok], yk[ok])
    table = simulated.table
    s_all = table["s"].to_numpy(float) * scale
    for col in ("a_x", "a_y", "gear", "throttle"):
        if col in table:
            sk, yk = _increasing(s_all, table[col].to_numpy(float))
            y = np.interp(x, sk, yk)
            aligned["simulated_" + col] = np.round(y) if col == "gear" else y
    return Comparison(metrics=metrics, aligned=pd.DataFrame(aligned), method=metrics["method"],
                      source=str(getattr(lap, "source", "")), notes=notes)


# ----------------------------------------------------------------------------- batch cost
def measured_on_grid(lap, track) -> tuple[np.ndarray, np.ndarray]:
    """The logged lap's speed [m/s] at the points of ``track.s``, and the time-step weights [s].

    The track grid is scaled to the measured lap length (3 % at most, as in :func:`compare_lap`);
    the weight of point i is the time spent in its cell, ``ds_i / v_meas,i``: ``ds`` (scaled) for
    a closed track (every point owns one step), the trapezoid cells of an open one.  Points inside
    a gap of the logged speed (:func:`channel_gaps`) weigh 0: there is nothing measured to fit.
    """
    d_m, _, v_m, l_meas = _measured_profile(lap)
    scale = _check_length(l_meas, float(track.length))
    s = np.asarray(track.s, float) * scale
    speed = np.interp(s, d_m, v_m)
    if getattr(track, "closed", True):
        cell = np.full(s.shape, float(track.ds) * scale)
    else:
        cell = _cell_widths(s)
    cell = np.where(_gap_mask(lap, s), 0.0, cell)
    return speed, cell / np.maximum(speed, MIN_WEIGHT_SPEED)


def speed_rmse_batch(speeds, measured_speed, weights, *, chunk_rows: int | None = None) -> np.ndarray:
    """Weighted speed RMSE of each row of ``speeds`` (N, n_points) against ``measured_speed`` (n_points,).

    ``sqrt(sum_j w_j (speeds_ij - measured_j)^2 / sum_j w_j)``, in the unit of the speeds (m/s from
    qss_batch: multiply by 3.6 for km/h).  Rows are processed in blocks of about 4 M values so the
    temporaries stay small; a 1-D ``speeds`` gives a 0-d result.
    """
    S = np.asarray(speeds, float)
    m = np.asarray(measured_speed, float)
    w = np.asarray(weights, float)
    one = S.ndim == 1
    if one:
        S = S[None, :]
    if S.ndim != 2 or m.shape != (S.shape[1],) or w.shape != m.shape:
        raise LapsimError(f"speed_rmse_batch: speeds {np.shape(speeds)}, measured {m.shape} and weights "
                          f"{w.shape} do not match (need (N, n), (n,), (n,))")
    total = float(w.sum())
    if not (math.isfinite(total) and total > 0) or np.any(w < 0):
        raise LapsimError("speed_rmse_batch: weights must be >= 0 with a positive sum")
    wn = w / total
    rows = chunk_rows or max(1, (1 << 22) // max(1, S.shape[1]))
    out = np.empty(S.shape[0])
    buf = np.empty((min(rows, S.shape[0]), S.shape[1]))
    for a in range(0, S.shape[0], rows):
        b = min(S.shape[0], a + rows)
        d = np.subtract(S[a:b], m, out=buf[:b - a])
        np.multiply(d, d, out=d)
        out[a:b] = d @ wn
    np.sqrt(out, out=out)
    return out[0] if one else out


# ----------------------------------------------------------------------------- markers
def braking_points_and_apexes(distance, speed, *, min_drop_kmh: float = BRAKING_DROP_KMH
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the braking points and of the apexes of a speed trace [m/s] over distance.

    A zig-zag over the trace with a hysteresis of ``min_drop_kmh``: a braking point is a speed
    maximum followed by a drop of more than ``min_drop_kmh`` before the speed rises again by as
    much; an apex is the speed minimum between a braking point and the next such rise.  Wiggles
    smaller than the threshold are ignored; the first and last samples are never markers.
    Returns ``(braking_idx, apex_idx)``, increasing integer arrays.
    """
    d = np.asarray(distance, float)
    v = np.asarray(speed, float)
    if d.shape != v.shape or v.ndim != 1:
        raise LapsimError("braking_points_and_apexes: distance and speed must be 1-D and the same length")
    drop = float(min_drop_kmh) / KMH
    braking: list[int] = []
    apexes: list[int] = []
    n = v.size
    if n < 3:
        return np.array([], int), np.array([], int)
    hi = lo = 0
    state = 0        # 0 unknown, +1 rising (looking for a maximum), -1 falling (looking for a minimum)
    for i in range(1, n):
        vi = v[i]
        if not np.isfinite(vi):
            continue
        if state >= 0:
            if vi > v[hi]:
                hi = i
            if state == 0 and vi < v[lo]:
                lo = i
            if vi < v[hi] - drop:
                if 0 < hi < n - 1:
                    braking.append(hi)
                state, lo = -1, i
            elif state == 0 and vi > v[lo] + drop:
                if 0 < lo < n - 1:
                    apexes.append(lo)
                state, hi = 1, i
        else:
            if vi < v[lo]:
                lo = i
            if vi > v[lo] + drop:
                if 0 < lo < n - 1:
                    apexes.append(lo)
                state, hi = 1, i
    return np.asarray(braking, int), np.asarray(apexes, int)
