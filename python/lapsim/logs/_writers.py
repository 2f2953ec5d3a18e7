"""The writers: canonical SI channels out as an AiM or a MoTeC CSV export, written atomically."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from lapsim._io import atomic_write_text
from lapsim.errors import LogError
from lapsim.logs._channels import AIM_CHANNELS, MOTEC_CHANNELS

__all__ = ["write_aim_csv", "write_motec_csv"]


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
