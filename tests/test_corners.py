"""lapsim.corners and ``lapsim corners``: the lap corner by corner.

References independent of the code under test: a hand-built speed trace whose minima, and
exits, are known in closed form; the real Fuji log's own samples (its minimum speeds, its lap
time); a simulated lap written as a log, whose measured corners must be the simulated ones.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lapsim.cli import main
from lapsim.analysis import (
    CORNER_KEYS,
    EXIT_RECOVERY,
    corner_report,
    find_corners,
    load_corner_names,
    segment_indices,
)
from lapsim.errors import LapsimError
from lapsim.logs import read_log, select_lap, track_from_log, write_aim_csv
from lapsim.solvers.qss import solve_qss
from lapsim.model import EXAMPLE_TRACK, EXAMPLE_VEHICLE, load_vehicle

ROOT = Path(__file__).resolve().parents[1]
FUJI_DIR = ROOT.parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
FUJI_2 = FUJI_DIR / "fuji_sfj_lap_2m00_433.csv"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"
KMH = 3.6
EARTH_R = 6378137.0
needs_fuji = pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


# ============================================================================ hand-built trace
L_HAND = 3000.0
DECEL = 8.0            # m/s^2, braking and acceleration alike (an envelope of parabolas in v^2)
V_TOP = 70.0           # m/s
CORNERS = [(500.0, 60 / KMH), (1200.0, 120 / KMH), (2000.0, 90 / KMH)]   # (apex m, apex speed m/s)


def _circular_gap(s, c, length):
    d = np.abs(s - c)
    return np.minimum(d, length - d)


def hand_trace(ds: float = 1.0):
    """A closed lap: three corners on an envelope ``v^2 = v_c^2 + 2 a |s - s_c|``, a kink that
    costs 4 km/h (curved, too shallow to be a corner) and a 20 km/h lift on a straight (deep,
    not curved)."""
    s = np.arange(0.0, L_HAND, ds)
    q = np.full(s.size, V_TOP ** 2)
    kappa = np.zeros(s.size)
    for c, vc in CORNERS:
        q = np.minimum(q, vc ** 2 + 2 * DECEL * _circular_gap(s, c, L_HAND))
        kappa[_circular_gap(s, c, L_HAND) < 40] = 1 / 60.0
    v = np.sqrt(q)
    kink, lift = 1600.0, 2600.0
    v_kink = np.interp(kink, s, v) - 4 / KMH
    v = np.minimum(v, np.sqrt(v_kink ** 2 + 2 * DECEL * np.abs(s - kink)))
    kappa[np.abs(s - kink) < 20] = 1 / 250.0
    v_lift = np.interp(lift, s, v) - 20 / KMH
    v = np.minimum(v, np.sqrt(v_lift ** 2 + 2 * DECEL * np.abs(s - lift)))
    return s, v, kappa


def expected_exits():
    """Closed-form exits: after apex c the speed is sqrt(v_c^2 + 2 a (s - s_c)) until the
    straight's top v_M (the highest speed before the next apex), so the exit threshold
    ``max(v_c + r (v_M - v_c), v_next)`` is reached at ``s_c + (thr^2 - v_c^2) / (2 a)``."""
    s, v, _ = hand_trace(ds=0.01)
    out = []
    for k, (c, vc) in enumerate(CORNERS):
        c_next, v_next = CORNERS[(k + 1) % len(CORNERS)]
        ahead = (s - c) % L_HAND
        v_top = v[ahead <= (c_next - c) % L_HAND].max()
        threshold = max(vc + EXIT_RECOVERY * (v_top - vc), v_next)
        out.append((c + (threshold ** 2 - vc ** 2) / (2 * DECEL)) % L_HAND)
    return out


def test_hand_built_trace_corners_at_the_known_minima_only():
    s, v, kappa = hand_trace()
    zones = find_corners(s, v, kappa, closed=True)
    assert len(zones) == 3, "the kink (4 km/h) and the straight-line lift must not be corners"
    assert s[zones.apexes].tolist() == [c for c, _ in CORNERS]
    assert np.allclose(v[zones.apexes], [vc for _, vc in CORNERS])
    # a lower drop threshold than the kink's 4 km/h makes the kink a corner; the lift never
    assert len(find_corners(s, v, kappa, closed=True, min_drop_kmh=3.0)) == 4


def test_hand_built_trace_lift_is_a_corner_only_where_the_track_turns():
    s, v, kappa = hand_trace()
    curved = np.full_like(kappa, 1 / 60.0)
    apexes = s[find_corners(s, v, curved, closed=True).apexes]
    assert 2600.0 in apexes.tolist() and 1600.0 not in apexes.tolist()


def test_hand_built_trace_exits_in_closed_form_and_segments_tile_the_lap():
    s, v, kappa = hand_trace()
    zones = find_corners(s, v, kappa, closed=True)
    for got, want in zip(s[zones.exits], expected_exits()):
        assert got == pytest.approx(want, abs=1.0)
    covered = np.concatenate([segment_indices(zones, k)[1:] for k in range(len(zones))])
    assert np.sort(covered).tolist() == list(range(s.size))     # every point once: a tiling
    for k in range(len(zones)):
        seg = segment_indices(zones, k)
        assert v[seg].min() == v[zones.apexes[k]]               # the apex is its segment's slowest point


def test_hand_built_trace_rotated_start_gives_the_same_corners():
    s, v, kappa = hand_trace()
    shift = 1150                                                 # the line now sits before corner 2
    zones = find_corners(s, np.roll(v, -shift), np.roll(kappa, -shift), closed=True)
    assert sorted(((s[zones.apexes] + shift) % L_HAND).tolist()) == [c for c, _ in CORNERS]
    # numbered from the line: the first corner is the one at 1200 m
    assert (s[zones.apexes[0]] + shift) % L_HAND == 1200.0


def test_open_track_segments_run_from_0_to_the_end():
    s, v, kappa = hand_trace()
    zones = find_corners(s, v, kappa, closed=False)
    assert zones.starts[0] == 0 and zones.exits[-1] == s.size - 1
    assert all(zones.starts[k + 1] == zones.exits[k] for k in range(len(zones) - 1))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.floats(15.0, 60.0)), min_size=1, max_size=8),
       st.floats(0.0, 1.5), st.integers(0, 10_000), st.booleans())
def test_any_trace_segments_tile_and_each_apex_is_its_segments_slowest_point(corners, noise, seed, closed):
    """Random corners on the braking/acceleration envelope, with speed noise (km/h) on top."""
    s = np.arange(0.0, L_HAND, 2.0)
    q = np.full(s.size, V_TOP ** 2)
    kappa = np.zeros(s.size)
    for share, vc in corners:
        gap = _circular_gap(s, share * L_HAND, L_HAND) if closed else np.abs(s - share * L_HAND)
        q = np.minimum(q, vc ** 2 + 2 * DECEL * gap)
        kappa[gap < 30] = 1 / 80.0
    v = np.sqrt(q) + np.random.default_rng(seed).normal(0.0, noise / KMH, s.size)
    zones = find_corners(s, v, kappa, closed=closed)
    assert len(zones) <= len(corners)
    covered = np.concatenate([segment_indices(zones, k)[1:] for k in range(len(zones))] or [np.array([], int)])
    if len(zones):
        expected = range(s.size) if closed else range(1, s.size)
        assert np.sort(covered).tolist() == list(expected)          # every point in exactly one segment
    # (an open track's first segment starts at the start, which may be slower than its first
    # apex - a standing start - and its last ends wherever the track does)
    inner = range(len(zones)) if closed else range(1, len(zones) - 1)
    for k in inner:
        seg = segment_indices(zones, k)
        assert v[seg].min() == v[zones.apexes[k]]
        assert v[seg[-1]] > v[zones.apexes[k]]                      # the exit is faster than the apex
    assert (np.diff(zones.apexes) > 0).all()                         # numbered in lap order


def test_bad_traces_are_errors():
    s, v, kappa = hand_trace()
    with pytest.raises(LapsimError):
        find_corners(s, v[:-1], kappa)
    with pytest.raises(LapsimError):
        find_corners(s, np.where(s > 100, v, np.nan), kappa)
    with pytest.raises(LapsimError):
        find_corners(s, v, kappa, min_drop_kmh=0.0)


# ============================================================================ the real Fuji lap
@pytest.fixture(scope="module")
def fuji():
    lap = select_lap(read_log(FUJI), "fastest")
    track = track_from_log(lap, ds=1.0)
    simulated = solve_qss(track, load_vehicle(SUPERFJ))
    return lap, track, simulated, corner_report([lap], simulated, track)


@needs_fuji
def test_fuji_segments_tile_the_lap(fuji):
    lap, track, _, report = fuji
    table = report.reference_lap.table
    assert len(table) >= 6
    length = report.reference_lap.comparison.metrics["lap_length_measured_m"]
    starts, ends = table["start_m"].to_numpy(), table["end_m"].to_numpy()
    assert np.array_equal(starts, np.roll(ends, 1))                     # each starts where the last ended
    spans = (ends - starts) % length
    assert spans.sum() == pytest.approx(length, abs=1e-6)               # once round the lap, no more
    assert (table["apex_m"].to_numpy() == np.sort(table["apex_m"].to_numpy())).all()   # in lap order


@needs_fuji
def test_fuji_corner_times_add_up_to_both_lap_times(fuji):
    lap, _, simulated, report = fuji
    table = report.reference_lap.table
    assert table["time_measured_s"].sum() == pytest.approx(lap.lap_time, abs=0.05)
    assert table["time_simulated_s"].sum() == pytest.approx(simulated.lap_time, abs=0.05)
    assert lap.lap_time == pytest.approx(117.476, abs=1e-6)             # the logger's own lap time
    assert (table["time_delta_s"] == table["time_simulated_s"] - table["time_measured_s"]).all()


@needs_fuji
def test_fuji_apex_speed_is_the_logs_minimum_in_its_segment(fuji):
    lap, _, _, report = fuji
    table = report.reference_lap.table
    d = lap.data["distance"].to_numpy()
    v = lap.data["speed"].to_numpy() * KMH
    length = report.reference_lap.comparison.metrics["lap_length_measured_m"]
    for row in table.itertuples():
        inside = ((d - row.start_m) % length) <= ((row.end_m - row.start_m) % length)
        raw_min = v[inside].min()
        # the grid (1 m) interpolates the 20 Hz samples: it can miss the lowest sample by at
        # most the speed change between two samples there
        near = np.flatnonzero(inside & (np.abs(d - d[inside][np.argmin(v[inside])]) < 5.0))
        tolerance = np.abs(np.diff(v[near.min() - 1:near.max() + 2])).max()
        assert row.apex_speed_measured_kmh == pytest.approx(raw_min, abs=tolerance), row.number
        assert abs(d[inside][np.argmin(v[inside])] - row.apex_m) < 3.0
    # SOURCE.md: the lap spans 59.6 .. 209.4 km/h; the slowest corner is the lap's slowest point
    assert table["apex_speed_measured_kmh"].min() == pytest.approx(59.6, abs=0.1)


@needs_fuji
def test_fuji_markers_are_ordered_inside_each_segment(fuji):
    _, _, _, report = fuji
    table = report.reference_lap.table
    length = report.reference_lap.comparison.metrics["lap_length_measured_m"]
    for row in table.itertuples():
        def along(m):
            return (m - row.start_m) % length
        for kind, apex in (("measured", row.apex_m), ("simulated", row.apex_simulated_m)):
            assert along(getattr(row, f"braking_point_{kind}_m")) <= along(apex) <= along(row.end_m)
            assert getattr(row, f"entry_speed_{kind}_kmh") >= getattr(row, f"apex_speed_{kind}_kmh")
            assert getattr(row, f"exit_speed_{kind}_kmh") >= getattr(row, f"apex_speed_{kind}_kmh")


# ============================================================================ a simulated lap as the log
def write_simulated_log(path: Path, result, track, *, lead: float = 3.0) -> Path:
    """The QSS lap as a 20 Hz AiM export with GPS from the track's x, y and beacons at the line."""
    s = np.append(result.table["s"].to_numpy(), track.length)
    t = np.append(result.table["t"].to_numpy(), result.lap_time)
    v = np.append(result.table["v"].to_numpy(), result.table["v"].iloc[0])
    L, T = track.length, result.lap_time
    ts = np.arange(0.0, T + 2 * lead, 0.05)
    tl = np.mod(ts - lead, T)
    sk = np.interp(tl, t, s)
    x, y = np.interp(sk, s, np.append(track.x, track.x[0])), np.interp(sk, s, np.append(track.y, track.y[0]))
    lat0, lon0 = 35.37, 138.93
    df = pd.DataFrame({"time": ts, "speed": np.interp(tl, t, v),
                       "latitude": lat0 + np.degrees(y / EARTH_R),
                       "longitude": lon0 + np.degrees(x / (EARTH_R * math.cos(math.radians(lat0))))})
    return write_aim_csv(path, df, {"session": "simulated", "beacon_markers_s": [lead, lead + T]})


@pytest.fixture(scope="module")
def simulated_as_log(tmp_path_factory, track, car):
    result = solve_qss(track, car)
    return write_simulated_log(tmp_path_factory.mktemp("sim") / "simulated.csv", result, track), result


def test_simulated_lap_as_log_measured_and_simulated_corners_coincide(simulated_as_log, tmp_path, capsys):
    log, result = simulated_as_log
    out = tmp_path / "c.json"
    code, stdout, err = run_cli(["corners", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                                 "--json", out], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["lap_time_measured_s"] == pytest.approx(result.lap_time, abs=1e-3)
    assert len(doc["corners"]) >= 4
    for c in doc["corners"]:
        assert set(CORNER_KEYS) <= set(c)
        assert c["braking_point_measured_m"] == pytest.approx(c["braking_point_simulated_m"], abs=3.0)
        # an apex on a constant-speed arc (the QSS lap at the corner limit) is a flat minimum:
        # the two apexes are the same corner when they are 3 m apart, or when the simulated speed
        # at the measured apex is still the apex speed
        at_measured = np.interp(c["apex_m"], result.table["s"], result.table["v"]) * 3.6
        assert (abs(c["apex_m"] - c["apex_simulated_m"]) <= 3.0
                or at_measured == pytest.approx(c["apex_speed_simulated_kmh"], abs=0.5))
        for what in ("entry", "apex", "exit"):
            assert c[f"{what}_speed_measured_kmh"] == pytest.approx(c[f"{what}_speed_simulated_kmh"], abs=0.5)
        assert abs(c["time_delta_s"]) < 0.02
    # and the corners found on the simulated trace itself are the same corners
    track_s = result.table["s"].to_numpy()
    from lapsim.model import load_track

    own = find_corners(track_s, result.table["v"].to_numpy(), load_track(EXAMPLE_TRACK).curvature)
    assert len(own) == len(doc["corners"])
    assert np.allclose(track_s[own.apexes], [c["apex_m"] for c in doc["corners"]], atol=3.0)


# ============================================================================ several laps
@pytest.mark.slow
@pytest.mark.skipif(not FUJI_2.exists(), reason=f"second Fuji log not found at {FUJI_DIR}")
def test_two_fuji_laps_best_of_each_corner(tmp_path, capsys):
    out, csv, page = tmp_path / "c.json", tmp_path / "c.csv", tmp_path / "c.html"
    code, stdout, err = run_cli(["corners", "--log", FUJI, "--log", FUJI_2, "--vehicle", SUPERFJ,
                                 "--track-from-log", "--json", out, "--csv", csv, "--report", page], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    laps = doc["laps"]
    assert sorted(lap["lap_time_measured_s"] for lap in laps) == pytest.approx([117.476, 120.433], abs=1e-3)
    n = len(doc["corners"])
    for lap in laps:
        assert len(lap["corners"]) == n
        assert sum(c["time_measured_s"] for c in lap["corners"]) == pytest.approx(lap["lap_time_measured_s"], abs=0.05)
        assert sum(c["time_simulated_s"] for c in lap["corners"]) == pytest.approx(lap["lap_time_simulated_s"],
                                                                                 abs=0.05)
    best = doc["best"]
    for k, c in enumerate(best["corners"]):
        assert c["time_best_s"] == pytest.approx(min(lap["corners"][k]["time_measured_s"] for lap in laps))
    assert best["theoretical_best_lap_s"] <= best["fastest_lap_s"] + 1e-9
    assert best["theoretical_best_lap_s"] == pytest.approx(sum(c["time_best_s"] for c in best["corners"]))
    assert len(pd.read_csv(csv)) == 2 * n
    text = page.read_text()
    assert "m3rlin45/libxrk" in text and "MIT" in text          # the data's credit line (SOURCE.md)
    assert "theoretical best lap" in text.lower() and "Corners of lap 8" in text
    assert f"theoretical best lap: {best['theoretical_best_lap_s']:.3f} s" in stdout


# ============================================================================ names, report, bad input
def test_names_file_and_report(simulated_as_log, tmp_path, capsys):
    log, _ = simulated_as_log
    names = tmp_path / "corners.toml"
    names.write_text('1 = "T1"\n2 = "Hairpin"\n')
    out, page, png = tmp_path / "c.json", tmp_path / "c.html", tmp_path / "map.png"
    code, stdout, err = run_cli(["corners", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                                 "--names", names, "--json", out, "--report", page, "--map-plot", png], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert [c["name"] for c in doc["corners"][:3]] == ["T1", "Hairpin", ""]
    text = page.read_text()
    assert text.count("data:image/png;base64,") == 2 and "Hairpin" in text and "braking point" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "corner 2 Hairpin:" in stdout


@pytest.mark.parametrize("text", ['1 = "T1"\n1 = "again"\n', "one = 'T1'\n", '1 = 3\n', '0 = "zero"\n',
                                  'this is not toml'])
def test_malformed_names_file_is_an_error(tmp_path, text):
    path = tmp_path / "names.toml"
    path.write_text(text)
    with pytest.raises(LapsimError):
        load_corner_names(path)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("case", ["unwritable json", "json is the log", "malformed names", "bad lap",
                                  "report is the json"])
def test_cli_bad_input_exit_2_one_line_files_unchanged(simulated_as_log, tmp_path, capsys, case):
    log, _ = simulated_as_log
    before = _digest(log)
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder\n")
    names = tmp_path / "names.toml"
    names.write_text('1 = "T1"\n' if case != "malformed names" else "1 = T1 without quotes\n")
    out_dir = tmp_path / "out"
    json_path = {"unwritable json": blocker / "c.json", "json is the log": log}.get(case, out_dir / "c.json")
    # a second output only where the case needs it (rendering the report takes seconds)
    second = {"report is the json": ["--report", json_path], "unwritable json": ["--csv", out_dir / "c.csv"]}
    args = ["corners", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK, "--names", names,
            "--json", json_path, *second.get(case, []), "--lap", "7" if case == "bad lap" else "all"]
    code, stdout, err = run_cli(args, capsys)
    assert code == 2, (case, stdout, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lapsim corners: error: "), lines
    assert stdout == ""
    assert _digest(log) == before
    assert blocker.read_text() == "a file, not a folder\n"
    assert not out_dir.exists() or not any(out_dir.iterdir())


@pytest.mark.skipif(not FUJI_2.exists(), reason=f"second Fuji log not found at {FUJI_DIR}")
def test_other_laps_are_cut_at_the_same_places_on_the_ground(fuji):
    """Lap 8's logged distance drifts against lap 7's by up to 10 m: its segment ends are matched
    by GPS, so they lie across the track from lap 7's (the two lines a few metres apart)."""
    from lapsim.model import local_tangent_plane

    lap7, track, simulated, _ = fuji
    lap8 = select_lap(read_log(FUJI_2), "fastest")
    report = corner_report([lap7, lap8], simulated, track)
    ref, other = report.laps
    assert ref.lap == 7 and other.lap == 8

    def ground(lc, idx):
        a = lc.comparison.aligned
        lat0, lon0 = float(ref.comparison.aligned["latitude"].iloc[0]), float(ref.comparison.aligned["longitude"].iloc[0])
        e, n = local_tangent_plane(a["latitude"].to_numpy()[idx], a["longitude"].to_numpy()[idx], lat0, lon0)
        return np.column_stack([e, n])

    gap = np.hypot(*(ground(ref, ref.zones.exits) - ground(other, other.zones.exits)).T)
    assert gap.max() < 5.0, gap
    # by the share of the lap length alone the ends would be much further apart
    share = np.rint(ref.zones.exits * (other.zones.n / ref.zones.n)).astype(int) % other.zones.n
    by_share = np.hypot(*(ground(ref, ref.zones.exits) - ground(other, share)).T)
    assert by_share.max() > 2 * gap.max(), (gap, by_share)
    assert other.table["time_measured_s"].sum() == pytest.approx(lap8.lap_time, abs=0.05)



@pytest.mark.slow
def test_synthetic_session_from_the_driver_and_the_fmu(tmp_path, track, car, capsys):
    """Other assumptions than the QSS: ``lapsim synth`` (the driver lapping the FMU, sensor
    noise, dropouts, a driver who uses 97-100 % of the grip), three laps.  Every lap's corners
    are the QSS lap's corners; their speeds, braking points and times agree closely.  (Apex
    positions on the constant-radius arcs are not compared: the speed there is flat.)"""
    log = tmp_path / "synth.csv"
    code, _, err = run_cli(["synth", "--track", EXAMPLE_TRACK, "--vehicle", EXAMPLE_VEHICLE, "--laps", 3,
                            "--seed", 3, "--out", log], capsys)
    assert code == 0, err
    out = tmp_path / "c.json"
    code, _, err = run_cli(["corners", "--log", log, "--vehicle", EXAMPLE_VEHICLE, "--track", EXAMPLE_TRACK,
                            "--json", out], capsys)
    assert code == 0, err
    doc = json.loads(out.read_text())
    qss = solve_qss(track, car)
    own = find_corners(qss.table["s"].to_numpy(), qss.table["v"].to_numpy(), track.curvature)
    assert len(doc["laps"]) == 3
    for lap in doc["laps"]:
        assert len(lap["corners"]) == len(own)
        for c in lap["corners"]:
            assert c["apex_speed_measured_kmh"] == pytest.approx(c["apex_speed_simulated_kmh"], abs=1.5)
            assert c["braking_point_measured_m"] == pytest.approx(c["braking_point_simulated_m"], abs=15.0)
            assert abs(c["time_delta_s"]) < 0.05
        assert sum(c["time_measured_s"] for c in lap["corners"]) == pytest.approx(lap["lap_time_measured_s"],
                                                                                abs=0.05)
