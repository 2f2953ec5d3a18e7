"""Channel names and units: the canonical channels, the source names that map to them, the unit
table, the sign conventions of each format, the columns the writers use, the user's channel
mapping, and the choice of a file's column for each canonical channel.

The rules are in the docstring of :mod:`lapsim.logs._read` ("Canonical channels" and "Units").
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any, Mapping

from lapsim.errors import LogError
from lapsim.units import G0, KMH, RPM

__all__ = ["AIM_CHANNELS", "CANONICAL_CHANNELS", "CHANNEL_ALIASES", "MOTEC_CHANNELS", "UNITS"]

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
NSAT_ALIASES = ("gps nsat", "gps sats", "gps satellites", "nsat", "satellites")

#: kind -> {unit (casefolded): factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "sec": 1.0},
    "speed": {"km/h": 1 / KMH, "kph": 1 / KMH, "kmh": 1 / KMH, "mph": 0.44704, "m/s": 1.0},
    "coordinate": {"deg": 1.0, "°": 1.0, "degrees": 1.0, "rad": 180.0 / math.pi},
    "length": {"m": 1.0, "ft": 0.3048},
    "acceleration": {"g": G0, "m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0},
    "rotation": {"rpm": RPM, "rad/s": 1.0},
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
    "speed": ("GPS Speed", "km/h", 4, KMH),
    "latitude": ("GPS Latitude", "deg", 8, 1.0),
    "longitude": ("GPS Longitude", "deg", 8, 1.0),
    "altitude": ("GPS Altitude", "m", 4, 1.0),
    "lat_acc": ("GPS LatAcc", "g", 4, -1.0 / G0),
    "lon_acc": ("GPS LonAcc", "g", 4, 1.0 / G0),
    "engine_speed": ("RPM", "rpm", 0, 1 / RPM),
    "throttle": ("Throttle-pct", "%", 2, 100.0),
    "brake": ("BRK", "bar", 2, 1e-5),
    "steering": ("steering", "deg", 2, -180.0 / math.pi),
    "heading": ("GPS Heading", "deg", 4, 180.0 / math.pi),
    "yaw_rate": ("YawRate", "deg/s", 2, -180.0 / math.pi),
}
#: the same for write_motec_csv
MOTEC_CHANNELS: dict[str, tuple[str, str, int, float]] = {
    "time": ("Time", "s", 3, 1.0),
    "speed": ("Ground Speed", "km/h", 4, KMH),
    "latitude": ("GPS Latitude", "deg", 8, 1.0),
    "longitude": ("GPS Longitude", "deg", 8, 1.0),
    "altitude": ("GPS Altitude", "m", 4, 1.0),
    "lat_acc": ("G Force Lat", "G", 4, 1.0 / G0),
    "lon_acc": ("G Force Long", "G", 4, 1.0 / G0),
    "engine_speed": ("Engine RPM", "rpm", 0, 1 / RPM),
    "throttle": ("Throttle Pos", "%", 2, 100.0),
    "brake": ("Brake Pressure", "bar", 2, 1e-5),
    "steering": ("Steered Angle", "deg", 2, 180.0 / math.pi),
    "heading": ("GPS Heading", "deg", 4, 180.0 / math.pi),
    "yaw_rate": ("Yaw Rate", "deg/s", 2, 180.0 / math.pi),
}

_UNIT_IN_NAME = re.compile(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$")


def load_channel_mapping(mapping: Any, name: str) -> dict[str, tuple[str, str | None, bool]]:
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



def names_and_units(names: list[str], units: list[str] | None) -> tuple[list[str], list[str]]:
    """The columns' names and units; a plain file's ``Speed [km/h]`` header is split into both."""
    names = list(names)
    if units is not None:
        return names, list(units)
    units = [""] * len(names)
    for c, nm in enumerate(names):
        m = _UNIT_IN_NAME.match(nm)
        if m and m.group(1).strip():
            names[c], units[c] = m.group(1).strip(), m.group(2).strip()
    return names, units


def choose_columns(names: list[str], units: list[str], maps: dict, fmt: str, name: str,
                   warnings: list[str]) -> tuple[dict[str, tuple[int, str, float]], dict[str, str]]:
    """The file's column for every canonical channel: (chosen, rejected).

    ``chosen`` maps a canonical channel to (column index, unit, factor to SI with the format's
    sign), ``rejected`` to why no column was taken.  LogError when a mapped column or its unit
    is wrong, or when no column gives the time.
    """
    folded = [nm.casefold() for nm in names]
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
    return chosen, rejected
