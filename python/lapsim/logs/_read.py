"""Logged data: AiM / MoTeC / plain CSV exports -> canonical SI channels, laps, tracks.

Formats (detected from the first line, or ``read_log(..., fmt="aim"|"motec"|"plain")``)
--------------------------------------------------------------------------------------
* **AiM** (Race Studio CSV export; first line ``"Format","AiM CSV File"``): quoted
  ``"Key","value",...`` metadata lines, a blank line, the channel names row, the units row,
  a blank line, then one quoted row per sample.
* **MoTeC** (i2 CSV export; first line ``"Format","MoTeC CSV File"``): metadata lines that may
  hold several key/value groups separated by empty cells (``"Sample Rate","20.000","Hz",,"End
  Time","119.450","s"``); beacon markers are one space-separated cell; blank line(s), channel
  names, units, blank line(s), data rows.
* **Plain** CSV: one header row, then data (delimiter ``,``, ``;`` or tab, detected from the
  header).  Units come from ``mapping`` -- a dict ``{canonical: (column, unit)}`` (or
  ``{canonical: {"column": ..., "unit": ..., "invert": bool}}``) or a TOML file with a
  ``[columns]`` table (``speed = { column = "Speed", unit = "km/h" }``) -- or from a header
  written ``Speed [km/h]`` / ``Speed (km/h)``.  A mapping may also be given for AiM / MoTeC
  files; it overrides the name aliases (an empty unit there means "the unit in the file").

Metadata keys are snake_case versions of the file's keys (``session``, ``vehicle``, ``racer``,
``venue``, ``driver``, ...) plus ``format`` and typed values: ``sample_rate_hz``,
``duration_s``, ``beacon_markers_s`` (list of session times), ``segment_times_s`` (AiM
``m:ss.sss`` converted to seconds).

Canonical channels (``Log.channels``, SI, index = sample number)
----------------------------------------------------------------
=============  ======  ==========================================================================
name           unit    source names, case-insensitive, first match wins (priority order)
=============  ======  ==========================================================================
time           s       Time
speed          m/s     GPS Speed, Ground Speed, Corr Speed, Speed, Vehicle Speed (GPS first)
latitude       deg     GPS Latitude, Latitude, GPS Lat, Lat
longitude      deg     GPS Longitude, Longitude, GPS Long, GPS Lon, Lon, Long
altitude       m       GPS Altitude, Altitude, GPS Alt
lat_acc        m/s^2   GPS LatAcc, LateralAcc, G Force Lat, Lateral Acc, Accel Lat
lon_acc        m/s^2   GPS LonAcc, InlineAcc, G Force Long, Longitudinal Acc, Accel Long
engine_speed   rad/s   Engine RPM, RPM, Engine Speed
throttle       0..1    Throttle Pos, Throttle-pct, TPS, Throttle, Throttle Position
brake          Pa      Brake Pressure, BRK, Brake Press, Brake Pressure Front, Brake Pres Front
steering       rad     Steered Angle, steering, Steering Angle
heading        rad     GPS Heading, Heading (compass: clockwise from north, as logged)
yaw_rate       rad/s   YawRate, Yaw Rate, Gyro Z, GyroZ (left positive; AiM logs it right positive)
=============  ======  ==========================================================================

GPS-derived channels come first where both exist (GPS speed does not depend on tyre radius or
wheel spin; GPS accelerations are consistent with speed and path).  The canonical name itself
(``speed``, ``engine_speed`` ...) is accepted as a last alias.  Sign convention: ``lat_acc`` and
``steering`` (and ``yaw_rate``) are positive to the LEFT (ISO 8855, same sign as the track
curvature).  AiM logs them positive to the right (checked on the Fuji lap against the GPS path), so AiM values are
negated on reading and writing; MoTeC and plain values are taken as logged (``invert = true``
in a mapping flips a channel).  Channels that are not canonical are kept unconverted in
``Log.raw`` (units in ``Log.raw_units``).

Units (from the units row, case-insensitive; the full table is ``UNITS``): s; km/h, kph, mph,
m/s; g, m/s^2; deg, rad; rpm, rad/s; deg/s; bar, kPa, psi; %; m, ft.  Deliberately absent: units that
a dropped or inserted character could turn into another valid unit of the same kind (ms vs s,
Pa vs kPa), so a damaged units row can only lose a channel, never rescale it.  A canonical channel whose unit is missing or unknown (or of the
wrong kind) is never guessed: the next alias is tried, else the channel is left out and
``Log.require`` names the column and its unit (``Log.rejected``).  A mapping with an unknown
unit, and a time column without a time unit, are a LogError at once.  Units of other channels
(LoggerTemp in degC...) do not matter.

Data quality (every repair is reported in ``Log.warnings``; nothing goes to ``warnings.warn``)
---------------------------------------------------------------------------------------------
* Empty file, no channel row, no units row (AiM/MoTeC), a units row that does not line up with
  the channel row, no time channel, or no data row -> LogError naming the file.
* A data row with the wrong number of fields or broken quoting is dropped.  The last line of a
  file that does not end with a newline is dropped when its last field is not a complete quoted
  field (it may be truncated mid-number).
* A non-numeric cell -> NaN in that row (warning).  If more than 20 % of the data rows are bad
  (dropped or with a non-numeric cell) -> LogError.  A column that is non-numeric in most rows
  is a text channel and is dropped (warning).  Empty cells and ``nan`` are plain missing samples.
* Rows without a time are dropped; repeated timestamps are dropped (first kept); time going
  backwards -> LogError naming the line.
* GPS dropouts (latitude and longitude both 0, either NaN or out of range, or GPS Nsat 0) mask
  every GPS channel (lat/lon and the channels whose name starts with "GPS") of that sample;
  the masked samples are then bridged like any other NaN run (next point).
* NaN runs in a canonical channel are interpolated linearly in time when the gap between the
  valid samples around them is at most 0.5 s; longer gaps and NaN at the ends stay NaN
  (warning).  A channel with no valid sample at all is dropped.
* Throttle above 100 % is clipped to 1.0 (warning, the AiM Throttle-pct reads up to 107 %);
  values below 0 are clipped to 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from lapsim.errors import LogError
from lapsim.logs._channels import (  # the tables re-exported: the contract puts them in lapsim.logs._read
    AIM_CHANNELS,
    CANONICAL_CHANNELS,
    CHANNEL_ALIASES,
    MOTEC_CHANNELS,
    UNITS,
    choose_columns,
    load_channel_mapping,
    names_and_units,
)
from lapsim.logs._formats import MAX_BAD_ROW_FRACTION, decode_text, detect_format, parse_native, parse_plain, parse_rows
from lapsim.logs._laps import (  # re-exported: the contract puts them in lapsim.logs._read
    Lap,
    lap_to_distance_grid,
    select_lap,
    split_laps,
    track_from_log,
)
from lapsim.logs._repairs import MAX_GAP_S, bridge_gaps, clean_time, clip_throttle, mask_gps_dropouts
from lapsim.logs._writers import write_aim_csv, write_motec_csv

__all__ = [
    "Log",
    "Lap",
    "read_log",
    "split_laps",
    "select_lap",
    "lap_to_distance_grid",
    "track_from_log",
    "write_aim_csv",
    "write_motec_csv",
    "CANONICAL_CHANNELS",
    "CHANNEL_ALIASES",
    "UNITS",
    "AIM_CHANNELS",
    "MOTEC_CHANNELS",
    "MAX_GAP_S",
    "MAX_BAD_ROW_FRACTION",
]


# ============================================================================= Log
@dataclass
class Log:
    """One logged session in canonical SI channels (see the module docstring)."""

    channels: pd.DataFrame
    metadata: dict
    source: str
    warnings: list[str] = field(default_factory=list)
    raw: pd.DataFrame | None = None                        # non-canonical channels, as logged
    raw_units: dict[str, str] = field(default_factory=dict)
    sources: dict[str, tuple[str, str]] = field(default_factory=dict)  # canonical -> (column, unit)
    rejected: dict[str, str] = field(default_factory=dict)  # canonical -> why it is not in channels

    @property
    def name(self) -> str:
        return Path(self.source).name if self.source else "<log>"

    def require(self, *names: str) -> None:
        """LogError naming the first missing channel and listing the channels present."""
        for n in names:
            if n in self.channels.columns:
                continue
            present = ", ".join(self.channels.columns)
            why = f"; {self.rejected[n]}" if n in self.rejected else ""
            raise LogError(f"{self.name}: no {n!r} channel{why} (file has: {present})")

    def __repr__(self) -> str:
        return (f"Log(source={self.name!r}, format={self.metadata.get('format')!r}, samples={len(self.channels)}, "
                f"channels={list(self.channels.columns)}, warnings={len(self.warnings)})")


# ============================================================================= read_log
def _read_text(p: Path, fmt: str | None) -> tuple[str, str]:
    """The file's text and its format (detected when ``fmt`` is None); LogError if unreadable or empty."""
    name = p.name
    try:
        data = p.read_bytes()
    except OSError as e:
        raise LogError(f"{name}: cannot read the log ({e.strerror or e})") from None
    if not data.strip():
        raise LogError(f"{name}: empty file")
    text = decode_text(data)
    if fmt is None:
        fmt = detect_format(text)
    fmt = str(fmt).strip().lower()
    if fmt not in ("aim", "motec", "plain"):
        raise LogError(f"{name}: unknown log format {fmt!r} (aim, motec or plain)")
    return text, fmt


def _raw_channels(names: list[str], units: list[str], values: np.ndarray, used: set[int], text_col: np.ndarray,
                  index: pd.Index) -> tuple[pd.DataFrame, dict[str, str]]:
    """The columns that are not canonical channels (nor text), as logged, with their units."""
    raw_cols: dict[str, np.ndarray] = {}
    raw_units: dict[str, str] = {}
    for c, nm in enumerate(names):
        if c in used or text_col[c]:
            continue
        key = nm or f"column_{c + 1}"
        base, k = key, 1
        while key in raw_cols:
            k += 1
            key = f"{base} ({k})"
        raw_cols[key] = values[:, c]
        raw_units[key] = units[c]
    return pd.DataFrame(raw_cols, index=index), raw_units


def read_log(path: str | os.PathLike, *, mapping: Any = None, fmt: str | None = None) -> Log:
    """Read an AiM / MoTeC / plain CSV export into canonical SI channels (see the module docstring)."""
    p = Path(path)
    name = p.name
    text, fmt = _read_text(p, fmt)
    maps = load_channel_mapping(mapping, name) if mapping is not None else {}
    tab = parse_native(text, name, fmt) if fmt in ("aim", "motec") else parse_plain(text, name)
    warnings = list(tab.notes)
    names, units = names_and_units(tab.names, tab.units)
    folded = [nm.casefold() for nm in names]
    chosen, rejected = choose_columns(names, units, maps, fmt, name, warnings)

    values, linenos, text_col = parse_rows(tab, name, warnings, chosen["time"][0])
    tcol = chosen["time"][0]
    values, linenos, t = clean_time(values, linenos, values[:, tcol] * chosen["time"][2], name, warnings)
    channels: dict[str, np.ndarray] = {"time": t}
    sources = {canon: (names[c], u) for canon, (c, u, _) in chosen.items()}
    for canon, (c, _, factor) in chosen.items():
        if canon != "time":
            channels[canon] = values[:, c] * factor
    never_fixed = mask_gps_dropouts(channels, values, folded, sources, linenos, warnings)
    bridge_gaps(channels, t, sources, rejected, never_fixed, warnings)
    clip_throttle(channels, sources, warnings)

    order = [c for c in CANONICAL_CHANNELS if c in channels]
    frame = pd.DataFrame({c: channels[c] for c in order})
    raw, raw_units = _raw_channels(names, units, values, {c for c, _, _ in chosen.values()}, text_col, frame.index)
    meta = dict(tab.metadata)
    if "sample_rate_hz" not in meta and len(t) > 1:
        step = float(np.median(np.diff(t)))
        if step > 0:
            meta["sample_rate_hz"] = 1.0 / step
    meta["channel_sources"] = {c: f"{col} [{u}]" for c, (col, u) in sources.items()}
    return Log(channels=frame, metadata=meta, source=str(p), warnings=warnings, raw=raw,
               raw_units=raw_units, sources=sources, rejected=rejected)
