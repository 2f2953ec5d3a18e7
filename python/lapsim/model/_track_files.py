"""Circuit files: a CSV of arcs and straights, of XY points or of a GPS lap, told apart by its
header.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np

from lapsim.errors import TrackError
from lapsim.model._track import SEGMENT_TYPES, Track, track_from_segments
from lapsim.model._track_lines import track_from_latlon, track_from_xy

__all__ = ["load_track"]


def load_track(path: str | os.PathLike) -> Track:
    """Read a circuit CSV, telling the layout by its header.

    ``type,length_m,radius_m``: arcs and straights (:func:`track_from_segments`);
    ``x_m,y_m[,...]``: a closed XY line, e.g. the TUMFTM racetrack-database (``# x_m,y_m,...``);
    ``lat_deg,lon_deg[,altitude_m]``: a GPS lap (:func:`track_from_latlon`).
    Lines starting with ``#`` (other than such a header) and blank lines are ignored.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise TrackError(f"{path}: track file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: cannot read track file ({exc})") from None
    header, rows = _split_csv(text)
    where = path.name
    if header is None:
        raise TrackError(f"{where}: empty track file (expected a header type,length_m,radius_m or x_m,y_m)")
    columns = set(header)
    if "type" in columns or "length_m" in columns or "radius_m" in columns:
        return _segments_from_rows(header, rows, where, name=path.stem)
    if {"x_m", "y_m"} <= columns:
        x, y = _numeric_columns(header, rows, ("x_m", "y_m"), where)
        return track_from_xy(x, y, name=path.stem)
    if {"lat_deg", "lon_deg"} <= columns:
        names = ("lat_deg", "lon_deg") + (("altitude_m",) if "altitude_m" in columns else ())
        values = _numeric_columns(header, rows, names, where)
        return track_from_latlon(*values, name=path.stem)
    raise TrackError(f"{where}: cannot tell the track layout from the header {','.join(header)!r} "
                     f"(expected type,length_m,radius_m or x_m,y_m or lat_deg,lon_deg)")


def _split_csv(text: str):
    """(lower-case header, [(line number, fields)]) skipping blank and comment lines."""
    header, rows = None, []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            # The TUMFTM database writes its header as a comment: "# x_m,y_m,w_tr_right_m,w_tr_left_m".
            candidate = [c.strip().lower() for c in stripped.lstrip("#").split(",")]
            if header is None and {"x_m", "y_m"} <= set(candidate):
                header = candidate
            continue
        fields = [f.strip() for f in next(csv.reader(io.StringIO(stripped)))]
        if header is None:
            header = [f.lower() for f in fields]
        else:
            rows.append((number, fields))
    return header, rows


def _segments_from_rows(header, rows, where, name) -> Track:
    for column in ("type", "length_m", "radius_m"):
        if column not in header:
            raise TrackError(f"{where}: missing column {column!r} (header must be type,length_m,radius_m)")
    if not rows:
        raise TrackError(f"{where}: no segments after the header")
    i_type, i_length, i_radius = (header.index(c) for c in ("type", "length_m", "radius_m"))
    types, lengths, radii = [], [], []
    for row_number, (line, fields) in enumerate(rows, start=1):
        at = f"{where} row {row_number} (line {line})"
        fields = fields + [""] * (len(header) - len(fields))
        kind = fields[i_type].lower()
        if kind not in SEGMENT_TYPES:
            raise TrackError(f"{at}: unknown type {fields[i_type]!r} (expected straight, left or right)")
        length = _parse_float(fields[i_length], f"{at}: length_m")
        if not length > 0:
            raise TrackError(f"{at}: length_m must be > 0 (got {fields[i_length]})")
        radius = math.nan
        if kind != "straight":
            radius = _parse_float(fields[i_radius], f"{at}: radius_m (needed for a {kind} corner)")
            if not radius > 0:
                raise TrackError(f"{at}: radius_m must be > 0 for a corner (got {fields[i_radius]})")
        types.append(kind)
        lengths.append(length)
        radii.append(radius)
    return track_from_segments(types, lengths, radii, name=name)


def _parse_float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TrackError(f"{what} must be a number (got {text!r})") from None
    if not math.isfinite(value):
        raise TrackError(f"{what} must be finite (got {text!r})")
    return value


def _numeric_columns(header, rows, names, where):
    if len(rows) < 5:
        raise TrackError(f"{where}: needs at least 5 points (got {len(rows)})")
    index = [header.index(n) for n in names]
    columns = [np.empty(len(rows)) for _ in names]
    for row_number, (line, fields) in enumerate(rows, start=1):
        for column, i, n in zip(columns, index, names):
            if i >= len(fields):
                raise TrackError(f"{where} row {row_number} (line {line}): missing value for {n}")
            column[row_number - 1] = _parse_float(fields[i], f"{where} row {row_number} (line {line}): {n}")
    return columns
