"""Damaged AiM / MoTeC files: a clean parse with the right numbers, or a LogError. Nothing else.

Every example writes a valid export (a small synthetic session, or the head of the real Fuji
AiM lap), damages it, and reads it back.  When the reader accepts the file, every value in a
row whose line was not touched must equal the original (to the written precision): damage may
remove data, never change it.
"""

from __future__ import annotations

import atexit
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lapsim.errors import LogError
from lapsim.logs import AIM_CHANNELS, CANONICAL_CHANNELS, MOTEC_CHANNELS, UNITS, read_log, write_aim_csv, write_motec_csv

FUJI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"

FUZZ = settings(deadline=None, max_examples=60, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SPECS = {"aim": AIM_CHANNELS, "motec": MOTEC_CHANNELS}
WRITERS = {"aim": write_aim_csv, "motec": write_motec_csv}
_WORK = Path(tempfile.mkdtemp(prefix="lapsim-fuzz-"))
atexit.register(shutil.rmtree, _WORK, ignore_errors=True)


def _original() -> pd.DataFrame:
    rng = np.random.default_rng(42)
    n = 60
    t = np.arange(n) * 0.05
    return pd.DataFrame({
        "time": t,
        "speed": 30 + rng.normal(0, 2, n),
        "latitude": 35.37 + np.cumsum(rng.uniform(0, 1e-5, n)),
        "longitude": 138.93 + np.cumsum(rng.uniform(0, 1e-5, n)),
        "altitude": 600 + rng.normal(0, 1, n),
        "lat_acc": rng.normal(0, 8, n),
        "lon_acc": rng.normal(0, 5, n),
        "engine_speed": rng.uniform(300, 750, n),
        "throttle": rng.uniform(0, 1, n),
        "brake": rng.uniform(0, 40e5, n),
        "steering": rng.normal(0, 0.3, n),
        "heading": rng.uniform(-math.pi, math.pi, n),
        "gear": rng.integers(1, 6, n).astype(float),
    })


ORIGINAL = _original()
FILES = {}
for _fmt, _writer in WRITERS.items():
    FILES[_fmt] = _writer(_WORK / f"orig_{_fmt}.csv", ORIGINAL, {"beacon_markers_s": [1.0, 2.0]}).read_bytes()


def _layout(data: bytes, spec) -> tuple[list[bytes], int, int]:
    """Lines (with their newline), index of the channel row, index of the first data row."""
    lines = data.splitlines(keepends=True)
    first_channel = spec["speed"][0].encode()
    names = next(i for i, ln in enumerate(lines) if ln.startswith(b'"Time","') and first_channel in ln)
    first = names + 2
    while not lines[first].strip():
        first += 1
    return lines, names, first


def _tolerance(spec, channel: str) -> float:
    if channel not in spec:
        return 0.5e-6 + 1e-12
    _, _, decimals, factor = spec[channel]
    return 0.5 * 10.0 ** (-decimals) / abs(factor) * (1 + 1e-9) + 1e-12


def _read(data: bytes, name: str):
    path = _WORK / name
    path.write_bytes(data)
    try:
        return read_log(path)
    except LogError as e:
        msg = str(e)
        assert msg.startswith(f"{name}: ") and "\n" not in msg, msg
        return None


def _check(log, reference: pd.DataFrame, ref_raw: pd.DataFrame | None, spec, damaged_rows: set[int],
           allow_new_times: bool, ref_sources: dict | None = None) -> None:
    """Rows of the parse whose time is an undamaged original row must carry the original values.

    With ``ref_sources`` a canonical channel read from another column than in the reference
    (a damaged name let a lower-priority alias win, e.g. LateralAcc for GPS LatAcc) is skipped.
    """
    times = np.round(reference["time"].to_numpy(float), 6)
    row_of = {t: j for j, t in enumerate(times)}
    got_t = np.round(log.channels["time"].to_numpy(float), 6)
    assert np.all(np.diff(got_t) > 0)
    for r, t in enumerate(got_t):
        j = row_of.get(t)
        if j is None:
            assert allow_new_times, f"row with time {t} that is not in the original"
            continue
        if j in damaged_rows:
            continue
        for c in log.channels.columns:
            assert c in reference.columns, c
            if ref_sources is not None and log.sources[c][0] != ref_sources[c][0]:
                continue
            got, want = log.channels[c].iloc[r], reference[c].iloc[j]
            assert np.isfinite(got), (c, t)
            diff = got - want
            if c == "heading":
                diff = math.remainder(diff, 2 * math.pi)
            assert abs(diff) <= _tolerance(spec, c), (c, t, got, want)
        if ref_raw is not None and log.raw is not None:
            for c in log.raw.columns:
                if c in ref_raw.columns:
                    got, want = log.raw[c].iloc[r], ref_raw[c].iloc[j]
                    assert got == want or abs(got - want) <= 0.5e-6, (c, t, got, want)


# ------------------------------------------------------------------------- synthetic files
fmts = st.sampled_from(["aim", "motec"])


@FUZZ
@given(fmt=fmts, data=st.data())
def test_truncated_anywhere(fmt, data):
    blob = FILES[fmt]
    cut = data.draw(st.integers(0, len(blob)), label="cut")
    log = _read(blob[:cut], f"trunc_{fmt}.csv")
    if log is not None:
        _check(log, ORIGINAL, ORIGINAL[["gear"]], SPECS[fmt], set(), allow_new_times=False)


@FUZZ
@given(fmt=fmts, data=st.data())
@pytest.mark.slow
def test_random_bytes_inserted_in_a_line(fmt, data):
    blob = FILES[fmt]
    lines, names, first = _layout(blob, SPECS[fmt])
    k = data.draw(st.integers(0, len(lines) - 1), label="line")
    pos = data.draw(st.integers(0, len(lines[k].rstrip(b"\n"))), label="pos")
    junk = data.draw(st.binary(min_size=1, max_size=6), label="junk")
    lines = list(lines)
    lines[k] = lines[k][:pos] + junk + lines[k][pos:]
    log = _read(b"".join(lines), f"corrupt_{fmt}.csv")
    if log is not None:
        damaged = {k - first} if k >= first else set()
        _check(log, ORIGINAL, ORIGINAL[["gear"]], SPECS[fmt], damaged, allow_new_times=k >= first)


@FUZZ
@given(fmt=fmts, data=st.data())
def test_deleted_column(fmt, data):
    blob = FILES[fmt]
    lines, names, first = _layout(blob, SPECS[fmt])
    ncol = len(lines[names].split(b","))
    j = data.draw(st.integers(0, ncol - 1), label="column")
    out = []
    for i, ln in enumerate(lines):
        if i in (names, names + 1) or (i >= first and ln.strip()):
            fields = ln.rstrip(b"\n").split(b",")
            del fields[j]
            ln = b",".join(fields) + b"\n"
        out.append(ln)
    deleted = lines[names].rstrip(b"\n").split(b",")[j].strip(b'"').decode()
    log = _read(b"".join(out), f"delcol_{fmt}.csv")
    if deleted == "Time":
        assert log is None
        return
    assert log is not None, "deleting a channel must not make the file unreadable"
    canon = next((c for c, v in SPECS[fmt].items() if v[0] == deleted), None)
    if canon is not None:
        assert canon not in log.channels
    _check(log, ORIGINAL, ORIGINAL[["gear"]], SPECS[fmt], set(), allow_new_times=False)


@FUZZ
@given(fmt=fmts, data=st.data())
@pytest.mark.slow
def test_unit_replaced_by_random_string(fmt, data):
    blob = FILES[fmt]
    spec = SPECS[fmt]
    lines, names, first = _layout(blob, spec)
    channel_names = [f.strip(b'"').decode() for f in lines[names].rstrip(b"\n").split(b",")]
    units = lines[names + 1].rstrip(b"\n").split(b",")
    j = data.draw(st.integers(0, len(units) - 1), label="column")
    text = data.draw(st.text(min_size=0, max_size=12), label="unit")
    canon = next((c for c, v in spec.items() if v[0] == channel_names[j]), None)
    if canon is not None:
        assume(text.strip().casefold() not in UNITS[CANONICAL_CHANNELS[canon]])
    units[j] = b'"' + text.encode("utf-8") + b'"'
    lines = list(lines)
    lines[names + 1] = b",".join(units) + b"\n"
    log = _read(b"".join(lines), f"unit_{fmt}.csv")
    if log is None:
        return
    if canon is not None:
        assert canon not in log.channels, f"{canon} read with unit {text!r}"
    _check(log, ORIGINAL, ORIGINAL[["gear"]], spec, set(), allow_new_times=False)


# ------------------------------------------------------------------------- the real AiM layout
@pytest.fixture(scope="module")
def fuji_head():
    if not FUJI_DIR.is_dir():
        pytest.skip(f"real AiM data folder {FUJI_DIR} is absent")
    lines = FUJI.read_bytes().splitlines(keepends=True)
    head = b"".join(lines[:17 + 60])          # metadata, header and the first 60 samples
    path = _WORK / "fuji_head.csv"
    path.write_bytes(head)
    ref = read_log(path)
    assert len(ref.channels) == 60
    return head, ref


@FUZZ
@given(data=st.data())
@pytest.mark.slow
def test_real_aim_head_truncated_or_corrupted(fuji_head, data):
    head, ref = fuji_head
    lines = head.splitlines(keepends=True)
    first = 17
    if data.draw(st.booleans(), label="truncate"):
        blob, damaged, new_times = head[:data.draw(st.integers(0, len(head)), label="cut")], set(), False
    else:
        k = data.draw(st.integers(0, len(lines) - 1), label="line")
        pos = data.draw(st.integers(0, len(lines[k].rstrip(b"\n"))), label="pos")
        junk = data.draw(st.binary(min_size=1, max_size=6), label="junk")
        lines[k] = lines[k][:pos] + junk + lines[k][pos:]
        blob, damaged, new_times = b"".join(lines), ({k - first} if k >= first else set()), k >= first
    log = _read(blob, "fuji_fuzz.csv")
    if log is not None:
        exact = {c: (c, "", 12, 1.0) for c in CANONICAL_CHANNELS}
        _check(log, ref.channels, ref.raw, exact, damaged, allow_new_times=new_times, ref_sources=ref.sources)
