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

import csv
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from lapsim._io import atomic_write_text
from lapsim.errors import LogError
from lapsim.logs._laps import (  # re-exported: the contract puts them in lapsim.logs._read
    ANGLE_CHANNELS,
    Lap,
    interp_column,
    lap_to_distance_grid,
    select_lap,
    split_laps,
    track_from_log,
)
from lapsim.units import G0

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

MAX_GAP_S = 0.5
MAX_BAD_ROW_FRACTION = 0.20

#: canonical channel -> kind of unit
CANONICAL_CHANNELS: dict[str, str] = {
    "time": "time",
    "speed": "speed",
    "latitude": "coordinate",
    "longitude": "coordinate",
    "altitude": "length",
    "lat_acc": "acceleration",
    "lon_acc": "acceleration",
    "engine_speed": "rotation",
    "throttle": "fraction",
    "brake": "pressure",
    "steering": "angle",
    "heading": "angle",
    "yaw_rate": "angular_rate",
}

#: canonical channel -> source names in priority order (compared case-insensitively)
CHANNEL_ALIASES: dict[str, tuple[str, ...]] = {
    "time": ("Time",),
    "speed": ("GPS Speed", "Ground Speed", "Corr Speed", "Speed", "Vehicle Speed"),
    "latitude": ("GPS Latitude", "Latitude", "GPS Lat", "Lat"),
    "longitude": ("GPS Longitude", "Longitude", "GPS Long", "GPS Lon", "Lon", "Long"),
    "altitude": ("GPS Altitude", "Altitude", "GPS Alt"),
    "lat_acc": ("GPS LatAcc", "LateralAcc", "G Force Lat", "Lateral Acc", "Accel Lat"),
    "lon_acc": ("GPS LonAcc", "InlineAcc", "G Force Long", "Longitudinal Acc", "Accel Long"),
    "engine_speed": ("Engine RPM", "RPM", "Engine Speed"),
    "throttle": ("Throttle Pos", "Throttle-pct", "TPS", "Throttle", "Throttle Position"),
    "brake": ("Brake Pressure", "BRK", "Brake Press", "Brake Pressure Front", "Brake Pres Front"),
    "steering": ("Steered Angle", "steering", "Steering Angle"),
    "heading": ("GPS Heading", "Heading"),
    "yaw_rate": ("YawRate", "Yaw Rate", "Gyro Z", "GyroZ"),
}
_NSAT_ALIASES = ("gps nsat", "gps sats", "gps satellites", "nsat", "satellites")

#: kind -> {unit (casefolded): factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "sec": 1.0},
    "speed": {"km/h": 1 / 3.6, "kph": 1 / 3.6, "kmh": 1 / 3.6, "mph": 0.44704, "m/s": 1.0},
    "coordinate": {"deg": 1.0, "°": 1.0, "degrees": 1.0, "rad": 180.0 / math.pi},
    "length": {"m": 1.0, "ft": 0.3048},
    "acceleration": {"g": G0, "m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0},
    "rotation": {"rpm": 2 * math.pi / 60.0, "rad/s": 1.0},
    "fraction": {"%": 0.01},
    "pressure": {"bar": 1e5, "kpa": 1e3, "psi": 6894.757293168},
    "angle": {"deg": math.pi / 180.0, "°": math.pi / 180.0, "degrees": math.pi / 180.0, "rad": 1.0},
    "angular_rate": {"deg/s": math.pi / 180.0, "°/s": math.pi / 180.0, "rad/s": 1.0},
}

#: format -> canonical channel -> sign applied on reading (and again on writing)
_SIGNS: dict[str, dict[str, float]] = {"aim": {"lat_acc": -1.0, "steering": -1.0, "yaw_rate": -1.0}}

#: canonical -> (column name, unit, decimals, factor SI -> native) written by write_aim_csv
AIM_CHANNELS: dict[str, tuple[str, str, int, float]] = {
    "time": ("Time", "s", 3, 1.0),
    "speed": ("GPS Speed", "km/h", 4, 3.6),
    "latitude": ("GPS Latitude", "deg", 8, 1.0),
    "longitude": ("GPS Longitude", "deg", 8, 1.0),
    "altitude": ("GPS Altitude", "m", 4, 1.0),
    "lat_acc": ("GPS LatAcc", "g", 4, -1.0 / G0),
    "lon_acc": ("GPS LonAcc", "g", 4, 1.0 / G0),
    "engine_speed": ("RPM", "rpm", 0, 60.0 / (2 * math.pi)),
    "throttle": ("Throttle-pct", "%", 2, 100.0),
    "brake": ("BRK", "bar", 2, 1e-5),
    "steering": ("steering", "deg", 2, -180.0 / math.pi),
    "heading": ("GPS Heading", "deg", 4, 180.0 / math.pi),
    "yaw_rate": ("YawRate", "deg/s", 2, -180.0 / math.pi),
}
#: the same for write_motec_csv
MOTEC_CHANNELS: dict[str, tuple[str, str, int, float]] = {
    "time": ("Time", "s", 3, 1.0),
    "speed": ("Ground Speed", "km/h", 4, 3.6),
    "latitude": ("GPS Latitude", "deg", 8, 1.0),
    "longitude": ("GPS Longitude", "deg", 8, 1.0),
    "altitude": ("GPS Altitude", "m", 4, 1.0),
    "lat_acc": ("G Force Lat", "G", 4, 1.0 / G0),
    "lon_acc": ("G Force Long", "G", 4, 1.0 / G0),
    "engine_speed": ("Engine RPM", "rpm", 0, 60.0 / (2 * math.pi)),
    "throttle": ("Throttle Pos", "%", 2, 100.0),
    "brake": ("Brake Pressure", "bar", 2, 1e-5),
    "steering": ("Steered Angle", "deg", 2, 180.0 / math.pi),
    "heading": ("GPS Heading", "deg", 4, 180.0 / math.pi),
    "yaw_rate": ("Yaw Rate", "deg/s", 2, 180.0 / math.pi),
}

_NUM = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_MISSING = {"", "nan", "-nan", "+nan", "na", "n/a", "null", "none", "-"}
_UNIT_IN_NAME = re.compile(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$")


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


# ============================================================================= text helpers
def _decode(data: bytes) -> str:
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _csv_fields(line: str, delimiter: str = ",") -> list[str] | None:
    """Proper CSV parsing of one line (header lines); None if the csv module refuses it."""
    try:
        rows = list(csv.reader([line], delimiter=delimiter, skipinitialspace=True))
    except csv.Error:
        return None
    if len(rows) != 1:
        return None
    return [f.strip() for f in rows[0]]


def _data_fields(line: str, delimiter: str) -> tuple[list[str], bool] | None:
    """Fast strict split of a data row: each field is ``"text"`` or bare text, no stray quotes.

    Returns (fields, last_field_quoted) or None if the quoting is broken.
    """
    parts = line.split(delimiter)
    out = []
    quoted = False
    for p in parts:
        q = p.strip()
        if q.startswith('"'):
            if len(q) < 2 or not q.endswith('"') or '"' in q[1:-1]:
                return None
            q = q[1:-1].strip()
            quoted = True
        else:
            if '"' in q:
                return None
            quoted = False
        out.append(q)
    return out, quoted


def _is_blank(line: str) -> bool:
    return line.strip().strip(",;\t").strip() == ""


def _snake(key: str) -> str:
    s = re.sub(r"[^0-9a-zA-Z]+", "_", key.strip()).strip("_").lower()
    return s or "unnamed"


def _parse_clock(text: str) -> float:
    """'1:57.476' / '0:10:00.000' / '117.476' -> seconds (ValueError if not a time)."""
    text = text.strip()
    parts = text.split(":")
    if not 1 <= len(parts) <= 3 or not all(_NUM.fullmatch(p.strip()) for p in parts):
        raise ValueError(text)
    total = 0.0
    for p in parts:
        total = total * 60.0 + float(p)
    if not math.isfinite(total):
        raise ValueError(text)
    return total


# ============================================================================= header parsing
@dataclass
class _Table:
    names: list[str]
    units: list[str] | None
    lines: list[str]          # all lines of the file
    first_data: int           # index of the first line after the header
    metadata: dict
    notes: list[str]
    delimiter: str
    ends_with_newline: bool


def _metadata_from_lines(lines: list[str], fmt: str, notes: list[str]) -> dict:
    meta: dict[str, Any] = {"format": fmt}
    for line in lines:
        fields = _csv_fields(line)
        if fields is None:
            notes.append(f"metadata line {line[:40]!r} could not be parsed; ignored")
            continue
        # groups of cells separated by empty cells: key, values...
        groups: list[list[str]] = []
        cur: list[str] = []
        for f in fields:
            if f == "":
                if cur:
                    groups.append(cur)
                cur = []
            else:
                cur.append(f)
        if cur:
            groups.append(cur)
        for g in groups:
            key = _snake(g[0])
            values = g[1:]
            if key in ("beacon_markers", "segment_times"):
                meta[key] = " ".join(values)
                items = [v for cell in values for v in cell.split()]
                try:
                    parsed = [_parse_clock(v) for v in items]
                except ValueError:
                    notes.append(f"{g[0]} {' '.join(items)[:60]!r} could not be parsed; ignored")
                    continue
                if key == "beacon_markers" and any(b <= a for a, b in zip(parsed, parsed[1:])):
                    notes.append(f"beacon markers are not increasing ({' '.join(items)[:60]}); ignored")
                    continue
                meta[key + "_s"] = parsed
            else:
                meta.setdefault(key, " ".join(values))
    if "sample_rate" in meta:
        try:
            meta["sample_rate_hz"] = float(meta["sample_rate"].split()[0])
        except (ValueError, IndexError):
            notes.append(f"sample rate {meta['sample_rate']!r} is not a number; ignored")
    if "duration" in meta:
        try:
            meta["duration_s"] = _parse_clock(meta["duration"].split()[0])
        except (ValueError, IndexError):
            notes.append(f"duration {meta['duration']!r} is not a time; ignored")
    if fmt == "aim" and "racer" in meta:
        meta.setdefault("driver", meta["racer"])
    return meta


def _parse_native(text: str, name: str, fmt: str) -> _Table:
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    ends_nl = text.endswith("\n")
    if ends_nl:
        lines = lines[:-1]
    notes: list[str] = []
    i = 0
    n = len(lines)
    while i < n and not _is_blank(lines[i]):
        i += 1
    if i >= n:
        raise LogError(f"{name}: {fmt} header but no channel row (no blank line after the metadata)")
    meta = _metadata_from_lines(lines[:i], fmt, notes)
    while i < n and _is_blank(lines[i]):
        i += 1
    if i >= n:
        raise LogError(f"{name}: {fmt} header but no channel row")
    names = _csv_fields(lines[i])
    if not names or len(names) < 2:
        raise LogError(f"{name}: line {i + 1}: cannot read the channel row")
    while names and names[-1] == "":
        names.pop()
    if i + 1 >= n or _is_blank(lines[i + 1]):
        raise LogError(f"{name}: line {i + 2}: no units row after the channel row")
    units = _csv_fields(lines[i + 1])
    if units is None:
        raise LogError(f"{name}: line {i + 2}: cannot read the units row")
    if len(units) > len(names) and all(u == "" for u in units[len(names):]):
        units = units[:len(names)]
    if len(units) != len(names):
        raise LogError(f"{name}: line {i + 2}: units row has {len(units)} fields, the channel row {len(names)}")
    return _Table(names, units, lines, i + 2, meta, notes, ",", ends_nl)


def _parse_plain(text: str, name: str) -> _Table:
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    ends_nl = text.endswith("\n")
    if ends_nl:
        lines = lines[:-1]
    i = 0
    while i < len(lines) and _is_blank(lines[i]):
        i += 1
    if i >= len(lines):
        raise LogError(f"{name}: empty file")
    header = lines[i]
    counts = {d: header.count(d) for d in (",", ";", "\t")}
    delim = max(counts, key=counts.get) if max(counts.values()) > 0 else ","
    names = _csv_fields(header, delim)
    if not names:
        raise LogError(f"{name}: line {i + 1}: cannot read the header row")
    while names and names[-1] == "":
        names.pop()
    return _Table(names, None, lines, i + 1, {"format": "plain"}, [], delim, ends_nl)


def _detect(text: str) -> str:
    for line in text.split("\n")[:5]:
        if _is_blank(line):
            continue
        fields = _csv_fields(line.rstrip("\r")) or []
        if len(fields) >= 2 and fields[0].casefold() == "format":
            kind = fields[1].casefold()
            if "aim" in kind:
                return "aim"
            if "motec" in kind:
                return "motec"
        return "plain"
    return "plain"


# ============================================================================= data rows
def _parse_cell(s: str) -> tuple[float, bool]:
    """(value, ok): empty / nan -> (nan, True); a number -> (value, True); else (nan, False)."""
    if _NUM.fullmatch(s):
        v = float(s)
        return (v, True) if math.isfinite(v) else (math.nan, False)
    if s.casefold() in _MISSING:
        return math.nan, True
    return math.nan, False


def _fmt_lines(nums: Iterable[int], limit: int = 5) -> str:
    nums = list(nums)
    text = ", ".join(str(k) for k in nums[:limit])
    return text + (f" (+{len(nums) - limit} more)" if len(nums) > limit else "")


def _parse_rows(tab: _Table, name: str, warnings: list[str], time_col: int):
    """-> (values [rows, cols], file line numbers, text-column mask)."""
    ncol = len(tab.names)
    rows: list[list[str]] = []
    linenos: list[int] = []
    malformed: list[int] = []
    truncated_last = None
    total = 0
    last_idx = len(tab.lines) - 1
    for k in range(tab.first_data, len(tab.lines)):
        line = tab.lines[k]
        if _is_blank(line):
            continue
        parsed = _data_fields(line, tab.delimiter)
        fields = None
        if parsed is not None:
            fields, last_quoted = parsed
            if len(fields) > ncol and all(f == "" for f in fields[ncol:]):
                fields = fields[:ncol]
            if len(fields) != ncol:
                fields = None
            elif k == last_idx and not tab.ends_with_newline and not last_quoted:
                fields = None  # unterminated last line: the last number may be cut short
        if fields is None:
            if k == last_idx and not tab.ends_with_newline:
                truncated_last = k + 1
            else:
                total += 1
                malformed.append(k + 1)
            continue
        total += 1
        rows.append(fields)
        linenos.append(k + 1)
    if truncated_last is not None:
        warnings.append(f"line {truncated_last}: truncated last line dropped")
    if not rows:
        raise LogError(f"{name}: no data rows" + (f" (lines {_fmt_lines(malformed)} are malformed)" if malformed else ""))
    values = np.full((len(rows), ncol), np.nan)
    bad = np.zeros((len(rows), ncol), dtype=bool)
    for r, fields in enumerate(rows):
        for c, s in enumerate(fields):
            v, ok = _parse_cell(s)
            values[r, c] = v
            if not ok:
                bad[r, c] = True
    # text channels: non-numeric in most rows (they are not data, never count as bad cells)
    text_col = bad.sum(axis=0) > 0.5 * len(rows)
    text_col[time_col] = False
    if text_col.any():
        warnings.append("text channels dropped: " + ", ".join(tab.names[c] for c in np.flatnonzero(text_col)))
    bad[:, text_col] = False
    bad_rows = bad.any(axis=1)
    n_bad = int(bad_rows.sum()) + len(malformed)
    if total and n_bad > MAX_BAD_ROW_FRACTION * total:
        raise LogError(f"{name}: {n_bad} of {total} data rows are malformed or non-numeric "
                       f"(more than {MAX_BAD_ROW_FRACTION:.0%}; first at line "
                       f"{min(malformed + [linenos[i] for i in np.flatnonzero(bad_rows)])})")
    if malformed:
        warnings.append(f"{len(malformed)} malformed data rows dropped (wrong field count or quoting): "
                        f"lines {_fmt_lines(malformed)}")
    if bad_rows.any():
        where = [linenos[i] for i in np.flatnonzero(bad_rows)]
        chans = sorted({tab.names[c] for c in np.flatnonzero(bad.any(axis=0))})
        warnings.append(f"{int(bad.sum())} non-numeric cells set to NaN (lines {_fmt_lines(where)}; "
                        f"channels {', '.join(chans)})")
    return values, np.asarray(linenos), text_col


# ============================================================================= mapping
def _load_mapping(mapping: Any, name: str) -> dict[str, tuple[str, str | None, bool]]:
    src = "mapping"
    if isinstance(mapping, (str, os.PathLike)):
        p = Path(mapping)
        src = p.name
        try:
            mapping = tomllib.loads(p.read_text(encoding="utf-8"))
        except OSError as e:
            raise LogError(f"{src}: cannot read the channel mapping ({e.strerror or e})") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise LogError(f"{src}: not a valid TOML channel mapping ({str(e).splitlines()[0]})") from None
    if not isinstance(mapping, Mapping):
        raise LogError(f"{name}: mapping must be a dict or a TOML file, not {type(mapping).__name__}")
    if "columns" in mapping and isinstance(mapping["columns"], Mapping):
        mapping = mapping["columns"]
    out: dict[str, tuple[str, str | None, bool]] = {}
    for canon, spec in mapping.items():
        if canon not in CANONICAL_CHANNELS:
            raise LogError(f"{src}: unknown channel {canon!r} (known: {', '.join(CANONICAL_CHANNELS)})")
        invert = False
        if isinstance(spec, str):
            column, unit = spec, None
        elif isinstance(spec, Mapping):
            column, unit, invert = spec.get("column"), spec.get("unit"), bool(spec.get("invert", False))
        elif isinstance(spec, (tuple, list)) and len(spec) in (2, 3):
            column, unit = spec[0], spec[1]
            invert = bool(spec[2]) if len(spec) == 3 else False
        else:
            raise LogError(f"{src}: channel {canon!r}: expected (column, unit), got {spec!r}")
        if not isinstance(column, str) or not column.strip():
            raise LogError(f"{src}: channel {canon!r}: 'column' must be a column name")
        if unit is not None and not isinstance(unit, str):
            raise LogError(f"{src}: channel {canon!r}: 'unit' must be a string")
        kind = CANONICAL_CHANNELS[canon]
        if unit and unit.strip().casefold() not in UNITS[kind]:
            raise LogError(f"{src}: channel {canon!r} (column {column!r}): unknown {kind} unit {unit!r} "
                           f"(known: {', '.join(UNITS[kind])})")
        out[canon] = (column.strip(), unit.strip() if unit else None, invert)
    return out


# ============================================================================= read_log
def read_log(path: str | os.PathLike, *, mapping: Any = None, fmt: str | None = None) -> Log:
    """Read an AiM / MoTeC / plain CSV export into canonical SI channels (see the module docstring)."""
    p = Path(path)
    name = p.name
    try:
        data = p.read_bytes()
    except OSError as e:
        raise LogError(f"{name}: cannot read the log ({e.strerror or e})") from None
    if not data.strip():
        raise LogError(f"{name}: empty file")
    text = _decode(data)
    if fmt is None:
        fmt = _detect(text)
    fmt = str(fmt).strip().lower()
    if fmt not in ("aim", "motec", "plain"):
        raise LogError(f"{name}: unknown log format {fmt!r} (aim, motec or plain)")
    maps = _load_mapping(mapping, name) if mapping is not None else {}
    tab = _parse_native(text, name, fmt) if fmt in ("aim", "motec") else _parse_plain(text, name)
    warnings = list(tab.notes)

    # split "Speed [km/h]" headers of plain files into name and unit
    names = list(tab.names)
    units = list(tab.units) if tab.units is not None else [""] * len(names)
    if tab.units is None:
        for c, nm in enumerate(names):
            m = _UNIT_IN_NAME.match(nm)
            if m and m.group(1).strip():
                names[c], units[c] = m.group(1).strip(), m.group(2).strip()
    folded = [nm.casefold() for nm in names]

    # ---------------------------------------------------------------- choose columns
    chosen: dict[str, tuple[int, str, float]] = {}   # canonical -> (column index, unit, factor)
    rejected: dict[str, str] = {}
    signs = _SIGNS.get(fmt, {})
    for canon, kind in CANONICAL_CHANNELS.items():
        table = UNITS[kind]
        sign = signs.get(canon, 1.0)
        if canon in maps:
            column, unit, invert = maps[canon]
            try:
                col = folded.index(column.casefold())
            except ValueError:
                raise LogError(f"{name}: mapped column {column!r} for {canon!r} not in the file "
                               f"(columns: {', '.join(names)})") from None
            unit = unit or units[col]
            if unit.strip().casefold() not in table:
                raise LogError(f"{name}: column {names[col]!r} for {canon!r}: "
                               f"{'unknown' if unit.strip() else 'missing'} unit {unit!r} "
                               f"(known {kind} units: {', '.join(table)})")
            chosen[canon] = (col, unit, table[unit.strip().casefold()] * sign * (-1.0 if invert else 1.0))
            continue
        aliases = [a.casefold() for a in CHANNEL_ALIASES[canon]] + [canon]
        problems = []
        for alias in aliases:
            if alias not in folded:
                continue
            col = folded.index(alias)
            if any(col == v[0] for v in chosen.values()):
                continue
            unit = units[col].strip()
            if unit.casefold() in table:
                chosen[canon] = (col, unit, table[unit.casefold()] * sign)
                if problems:
                    warnings.append(f"{canon}: {problems[0]}; used column {names[col]!r} instead")
                break
            problems.append(f"column {names[col]!r} has {'unknown' if unit else 'no'} {kind} unit"
                            + (f" {unit!r}" if unit else "") + f" (known: {', '.join(table)})")
        if canon not in chosen and problems:
            rejected[canon] = problems[0]
            warnings.append(f"{canon} not read: {problems[0]}")
    if "time" not in chosen:
        why = rejected.get("time", "no 'Time' column" + ("" if fmt != "plain" else
                                                         " (give a mapping: {'time': (column, 's')})"))
        raise LogError(f"{name}: no usable time channel: {why} (columns: {', '.join(names) or 'none'})")

    # ---------------------------------------------------------------- data
    values, linenos, text_col = _parse_rows(tab, name, warnings, chosen["time"][0])
    tcol = chosen["time"][0]
    t = values[:, tcol] * chosen["time"][2]
    keep = np.isfinite(t)
    if not keep.all():
        warnings.append(f"{int((~keep).sum())} rows without a valid time dropped (lines "
                        f"{_fmt_lines(linenos[~keep])})")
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
        warnings.append(f"{int(dup.sum())} repeated timestamps dropped (first kept): lines {_fmt_lines(linenos[dup])}")
        values, linenos, t = values[~dup], linenos[~dup], t[~dup]

    channels: dict[str, np.ndarray] = {"time": t}
    sources = {canon: (names[c], u) for canon, (c, u, _) in chosen.items()}
    for canon, (c, _, factor) in chosen.items():
        if canon != "time":
            channels[canon] = values[:, c] * factor

    # ---------------------------------------------------------------- GPS dropouts
    never_fixed: set[str] = set()   # GPS channels emptied because the receiver never had a fix
    if "latitude" in channels and "longitude" in channels:
        lat, lon = channels["latitude"], channels["longitude"]
        nofix = (~np.isfinite(lat) | ~np.isfinite(lon) | ((lat == 0) & (lon == 0))
                 | (np.abs(lat) > 90) | (np.abs(lon) > 180))
        nsat_col = next((folded.index(a) for a in _NSAT_ALIASES if a in folded), None)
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
                                f"{', '.join(sorted(gps))} (lines {_fmt_lines(linenos[nofix])})")

    # ---------------------------------------------------------------- NaN gaps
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

    # ---------------------------------------------------------------- throttle range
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

    # ---------------------------------------------------------------- assemble
    order = [c for c in CANONICAL_CHANNELS if c in channels]
    frame = pd.DataFrame({c: channels[c] for c in order})
    used = {c for c, _, _ in chosen.values()}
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
    raw = pd.DataFrame(raw_cols, index=frame.index)
    meta = dict(tab.metadata)
    if "sample_rate_hz" not in meta and len(t) > 1:
        step = float(np.median(np.diff(t)))
        if step > 0:
            meta["sample_rate_hz"] = 1.0 / step
    meta["channel_sources"] = {c: f"{col} [{u}]" for c, (col, u) in sources.items()}
    return Log(channels=frame, metadata=meta, source=str(p), warnings=warnings, raw=raw,
               raw_units=raw_units, sources=sources, rejected=rejected)


# ============================================================================= writers
def _q(text: Any) -> str:
    return '"' + str(text).replace('"', "'") + '"'


def _fmt_num(v: float, decimals: int) -> str:
    if not math.isfinite(v):
        return ""
    s = f"{v:.{decimals}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s


def _clock(seconds: float) -> str:
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}:{s:06.3f}"


def _columns(df: pd.DataFrame, spec: dict, fmt: str):
    if not isinstance(df, pd.DataFrame):
        raise LogError(f"write_{fmt}_csv: expected a DataFrame of canonical channels, got {type(df).__name__}")
    if "time" not in df.columns:
        raise LogError(f"write_{fmt}_csv: the DataFrame has no 'time' column (has: {', '.join(map(str, df.columns))})")
    cols = []
    for c in df.columns:
        c = str(c)
        try:
            values = pd.to_numeric(df[c], errors="raise").to_numpy(float)
        except (TypeError, ValueError):
            raise LogError(f"write_{fmt}_csv: column {c!r} is not numeric") from None
        if c in spec:
            nm, unit, dec, factor = spec[c]
            cols.append((nm, unit, dec, values * factor))
        else:
            cols.append((c, "", 6, values))
    order = sorted(range(len(cols)), key=lambda i: (cols[i][0] != "Time", i))
    return [cols[i] for i in order]


def _body(cols) -> list[str]:
    n = len(cols[0][3])
    out = []
    for r in range(n):
        out.append(",".join(_q(_fmt_num(float(c[3][r]), c[2])) for c in cols))
    return out


def _rate_duration(df: pd.DataFrame, metadata: Mapping) -> tuple[float, float]:
    t = pd.to_numeric(df["time"]).to_numpy(float)
    rate = metadata.get("sample_rate_hz")
    if rate is None:
        step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        rate = 1.0 / step if step > 0 else 0.0
    duration = metadata.get("duration_s")
    if duration is None:
        duration = float(t[-1]) if len(t) else 0.0
    return float(rate), float(duration)


def write_aim_csv(path: str | os.PathLike, df: pd.DataFrame, metadata: Mapping | None = None) -> Path:
    """Write canonical SI channels as an AiM CSV export (km/h, g, deg, rpm, %, bar), atomically.

    ``metadata`` keys used: session, vehicle, racer (or driver), championship, comment, date,
    time, sample_rate_hz, duration_s, segment, beacon_markers_s (session times, s).
    Non-canonical columns are written as they are with an empty unit.
    """
    metadata = dict(metadata or {})
    cols = _columns(df, AIM_CHANNELS, "aim")
    rate, duration = _rate_duration(df, metadata)
    markers = [float(m) for m in metadata.get("beacon_markers_s") or []]
    lines = [
        ",".join([_q("Format"), _q("AiM CSV File")]),
        ",".join([_q("Session"), _q(metadata.get("session", ""))]),
        ",".join([_q("Vehicle"), _q(metadata.get("vehicle", ""))]),
        ",".join([_q("Racer"), _q(metadata.get("racer", metadata.get("driver", "")))]),
        ",".join([_q("Championship"), _q(metadata.get("championship", ""))]),
        ",".join([_q("Comment"), _q(metadata.get("comment", ""))]),
        ",".join([_q("Date"), _q(metadata.get("date", ""))]),
        ",".join([_q("Time"), _q(metadata.get("time", ""))]),
        ",".join([_q("Sample Rate"), _q(f"{rate:g}" if rate else "")]),
        ",".join([_q("Duration"), _q(_fmt_num(duration, 3))]),
        ",".join([_q("Segment"), _q(metadata.get("segment", "Session"))]),
    ]
    if markers:
        starts = [0.0] + markers[:-1]
        lines.append(",".join([_q("Beacon Markers")] + [_q(f"{m:.3f}") for m in markers]))
        lines.append(",".join([_q("Segment Times")] + [_q(_clock(b - a)) for a, b in zip(starts, markers)]))
    lines += ["", ",".join(_q(c[0]) for c in cols), ",".join(_q(c[1]) for c in cols), ""]
    lines += _body(cols)
    return atomic_write_text(path, "\n".join(lines) + "\n")


def write_motec_csv(path: str | os.PathLike, df: pd.DataFrame, metadata: Mapping | None = None) -> Path:
    """Write canonical SI channels as a MoTeC i2 CSV export (km/h, G, deg, rpm, %, bar), atomically.

    ``metadata`` keys used: venue, vehicle, driver, device, comment, session, log_date, log_time,
    sample_rate_hz, duration_s, beacon_markers_s.
    """
    metadata = dict(metadata or {})
    cols = _columns(df, MOTEC_CHANNELS, "motec")
    rate, duration = _rate_duration(df, metadata)
    t = pd.to_numeric(df["time"]).to_numpy(float)
    t0 = float(t[0]) if len(t) else 0.0
    t1 = float(t[-1]) if len(t) else 0.0
    markers = [float(m) for m in metadata.get("beacon_markers_s") or []]
    md = lambda k: _q(metadata.get(k, ""))  # noqa: E731
    lines = [
        '"Format","MoTeC CSV File",,,"Workbook",""',
        f'"Venue",{md("venue")},,,"Worksheet",""',
        f'"Vehicle",{md("vehicle")},,,"Vehicle Desc",""',
        f'"Driver",{md("driver")},,,"Engine ID",""',
        f'"Device",{md("device")}',
        f'"Comment",{md("comment")},,,"Session",{md("session")}',
        f'"Log Date",{md("log_date")},,,"Origin Time","0.000","s"',
        f'"Log Time",{md("log_time")},,,"Start Time","{t0:.3f}","s"',
        f'"Sample Rate","{rate:.3f}","Hz",,"End Time","{t1:.3f}","s"',
        f'"Duration","{duration:.3f}","s",,"Start Distance","0","m"',
        '"Range","entire outing",,,"End Distance","0","m"',
        '"Beacon Markers",' + _q(" ".join(f"{m:.3f}" for m in markers)),
        "",
        "",
        ",".join(_q(c[0]) for c in cols),
        ",".join(_q(c[1]) for c in cols),
        "",
        "",
    ]
    lines += _body(cols)
    return atomic_write_text(path, "\n".join(lines) + "\n")
