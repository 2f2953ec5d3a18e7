"""The file formats: AiM and MoTeC headers (metadata, channel and units rows), the plain CSV
header, format detection, and the data rows parsed into numbers (malformed rows, non-numeric
cells and text channels reported).

The rules are in the docstring of :mod:`lapsim.logs._read` ("Formats" and "Data quality").
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from lapsim.errors import LogError

MAX_BAD_ROW_FRACTION = 0.20

_NUM = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_MISSING = {"", "nan", "-nan", "+nan", "na", "n/a", "null", "none", "-"}


# ============================================================================= text helpers
def decode_text(data: bytes) -> str:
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


def parse_native(text: str, name: str, fmt: str) -> _Table:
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


def parse_plain(text: str, name: str) -> _Table:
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


def detect_format(text: str) -> str:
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


def format_lines(nums: Iterable[int], limit: int = 5) -> str:
    nums = list(nums)
    text = ", ".join(str(k) for k in nums[:limit])
    return text + (f" (+{len(nums) - limit} more)" if len(nums) > limit else "")


def parse_rows(tab: _Table, name: str, warnings: list[str], time_col: int):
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
        raise LogError(f"{name}: no data rows" + (f" (lines {format_lines(malformed)} are malformed)" if malformed else ""))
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
                        f"lines {format_lines(malformed)}")
    if bad_rows.any():
        where = [linenos[i] for i in np.flatnonzero(bad_rows)]
        chans = sorted({tab.names[c] for c in np.flatnonzero(bad.any(axis=0))})
        warnings.append(f"{int(bad.sum())} non-numeric cells set to NaN (lines {format_lines(where)}; "
                        f"channels {', '.join(chans)})")
    return values, np.asarray(linenos), text_col

