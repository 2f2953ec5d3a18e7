"""The repairs of a log's samples after parsing: rows without a time, repeated timestamps and time
going backwards; GPS dropouts masked; NaN gaps bridged; throttle clipped to 0..1.  Every repair
is reported in the log's warnings.

The rules are in the docstring of :mod:`lapsim.logs._read` ("Data quality").
"""

from __future__ import annotations

import numpy as np

from lapsim.errors import LogError
from lapsim.logs._channels import NSAT_ALIASES
from lapsim.logs._formats import format_lines
from lapsim.logs._interp import ANGLE_CHANNELS, interp_column

MAX_GAP_S = 0.5


def clean_time(values: np.ndarray, linenos: np.ndarray, t: np.ndarray, name: str, warnings: list[str]):
    """Drop the rows without a valid time and repeated timestamps; LogError when time goes backwards.

    Returns (values, linenos, t) of the rows kept.
    """
    keep = np.isfinite(t)
    if not keep.all():
        warnings.append(f"{int((~keep).sum())} rows without a valid time dropped (lines "
                        f"{format_lines(linenos[~keep])})")
    values, linenos, t = values[keep], linenos[keep], t[keep]
    if len(t) == 0:
        raise LogError(f"{name}: no data row with a valid time")
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        k = int(back[0])
        raise LogError(f"{name}: line {linenos[k + 1]}: time goes backwards ({t[k + 1]:.6g} s after {t[k]:.6g} s)")
    dup = np.concatenate([[False], dt == 0])
    if dup.any():
        warnings.append(f"{int(dup.sum())} repeated timestamps dropped (first kept): "
                        f"lines {format_lines(linenos[dup])}")
        values, linenos, t = values[~dup], linenos[~dup], t[~dup]
    return values, linenos, t


def mask_gps_dropouts(channels: dict[str, np.ndarray], values: np.ndarray, folded: list[str],
                      sources: dict[str, tuple[str, str]], linenos: np.ndarray, warnings: list[str]) -> set[str]:
    """Set every GPS channel to NaN in the samples without a fix (in place).

    Returns the GPS channels emptied because the receiver never had a fix.
    """
    never_fixed: set[str] = set()
    if "latitude" in channels and "longitude" in channels:
        lat, lon = channels["latitude"], channels["longitude"]
        nofix = (~np.isfinite(lat) | ~np.isfinite(lon) | ((lat == 0) & (lon == 0))
                 | (np.abs(lat) > 90) | (np.abs(lon) > 180))
        nsat_col = next((folded.index(a) for a in NSAT_ALIASES if a in folded), None)
        if nsat_col is not None:
            nofix |= values[:, nsat_col] == 0
        if nofix.any():
            gps = {"latitude", "longitude"} | {c for c, (col, _) in sources.items() if col.casefold().startswith("gps")}
            gps.discard("time")
            for c in gps:
                channels[c] = np.where(nofix, np.nan, channels[c])
            if nofix.all():
                never_fixed = gps
            real = nofix & np.isfinite(lat) & np.isfinite(lon)
            if real.any():
                warnings.append(f"{int(nofix.sum())} samples without GPS fix masked in "
                                f"{', '.join(sorted(gps))} (lines {format_lines(linenos[nofix])})")
    return never_fixed


def bridge_gaps(channels: dict[str, np.ndarray], t: np.ndarray, sources: dict[str, tuple[str, str]],
                rejected: dict[str, str], never_fixed: set[str], warnings: list[str]) -> None:
    """Interpolate NaN runs of at most ``MAX_GAP_S``; drop a channel without a valid sample (in place)."""
    for canon in list(channels):
        if canon == "time":
            continue
        y = channels[canon]
        ok = np.isfinite(y)
        if ok.all():
            continue
        if not ok.any():
            del channels[canon]
            rejected[canon] = f"column {sources[canon][0]!r} has no valid sample"
            if canon in never_fixed:
                rejected[canon] += (": the GPS has no fix in any sample (latitude/longitude all 0 or out of "
                                    "range, or no satellites)")
            warnings.append(f"{canon} dropped: column {sources[canon][0]!r} has no valid sample")
            sources.pop(canon)
            continue
        y = y.copy()
        filled, left = 0, []
        idx = np.flatnonzero(~ok)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        for run in runs:
            a, b = run[0] - 1, run[-1] + 1
            if a >= 0 and b < len(y) and t[b] - t[a] <= MAX_GAP_S + 1e-9:
                y[run] = interp_column(t[run], t[[a, b]], y[[a, b]], angle=canon in ANGLE_CHANNELS)
                filled += len(run)
            else:
                t_a = t[a] if a >= 0 else t[run[0]]
                t_b = t[b] if b < len(y) else t[run[-1]]
                left.append((t_a, t_b, len(run)))
        channels[canon] = y
        if filled:
            warnings.append(f"{canon}: {filled} missing samples interpolated (gaps <= {MAX_GAP_S} s)")
        if left:
            desc = "; ".join(f"{n} samples {a:.3f}..{b:.3f} s" for a, b, n in left[:3])
            warnings.append(f"{canon}: {sum(n for _, _, n in left)} missing samples left NaN "
                            f"(gaps longer than {MAX_GAP_S} s or at the ends: {desc}"
                            + (f"; +{len(left) - 3} more" if len(left) > 3 else "") + ")")


def clip_throttle(channels: dict[str, np.ndarray], sources: dict[str, tuple[str, str]],
                  warnings: list[str]) -> None:
    """Throttle above 100 % to 1.0 and below 0 % to 0 (in place)."""
    if "throttle" in channels:
        thr = channels["throttle"]
        high, low = thr > 1.0, thr < 0.0
        if high.any() or low.any():
            parts = []
            if high.any():
                parts.append(f"{int(high.sum())} samples above 100 % (max {np.nanmax(thr) * 100:.1f} %) clipped to 1.0")
            if low.any():
                parts.append(f"{int(low.sum())} below 0 % (min {np.nanmin(thr) * 100:.1f} %) clipped to 0")
            warnings.append(f"throttle ({sources['throttle'][0]}): " + "; ".join(parts))
            channels["throttle"] = np.where(high, 1.0, np.where(low, 0.0, thr))
