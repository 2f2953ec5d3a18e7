"""lapsim.logs._read: readers, data quality, laps, distance grid, tracks, writers."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from lapsim.errors import LapsimError, LogError
from lapsim.logs import (
    AIM_CHANNELS,
    MOTEC_CHANNELS,
    Lap,
    Log,
    lap_to_distance_grid,
    read_log,
    select_lap,
    split_laps,
    track_from_log,
    write_aim_csv,
    write_motec_csv,
)

FUJI_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
KMH = 1 / 3.6
G0 = 9.80665


# ============================================================================ synthetic session
def synthetic_session(n_laps: int = 3, radius: float = 120.0, rate: float = 20.0, seed: int = 7,
                      extra_s: float = 4.0):
    """A car driving counter-clockwise round a circle: canonical SI channels + lap end times."""
    rng = np.random.default_rng(seed)
    lat0, lon0 = 35.37, 138.93
    v_mean = 30.0
    circumference = 2 * math.pi * radius
    duration = n_laps * circumference / v_mean + extra_s
    t = np.arange(0.0, duration, 1.0 / rate)
    phase = rng.uniform(0, 2 * math.pi)
    v = v_mean + 4.0 * np.sin(2 * math.pi * t / 17.0 + phase)
    # distance, exact integral of v
    s = v_mean * t - 4.0 * 17.0 / (2 * math.pi) * (np.cos(2 * math.pi * t / 17.0 + phase) - math.cos(phase))
    theta = s / radius                                   # angle travelled, CCW from the start point
    # start at the southern point of the circle heading east
    x = radius * np.sin(theta)
    y = radius * (1 - np.cos(theta)) - radius
    y -= y[0]
    earth = 6371000.0
    lat = lat0 + np.degrees(y / earth)
    lon = lon0 + np.degrees(x / (earth * math.cos(math.radians(lat0))))
    heading = np.arctan2(np.cos(theta), np.sin(theta))  # compass: clockwise from north; east = pi/2
    heading = np.pi - np.mod(np.pi - heading, 2 * np.pi)
    df = pd.DataFrame({
        "time": t,
        "speed": v,
        "latitude": lat,
        "longitude": lon,
        "altitude": 600.0 + 5.0 * np.sin(theta),
        "lat_acc": v ** 2 / radius,
        "lon_acc": 4.0 * 2 * math.pi / 17.0 * np.cos(2 * math.pi * t / 17.0 + phase),
        "engine_speed": v * 20.0 + rng.normal(0, 3.0, t.size),
        "throttle": np.clip(0.6 + 0.4 * np.sin(t / 3.0), 0, 1),
        "brake": np.clip(30e5 * np.sin(t / 5.0), 0, None),
        "steering": np.full(t.size, 0.05) + rng.normal(0, 0.002, t.size),
        "heading": heading,
    })
    lap_ends = [float(np.interp(k * circumference, s, t)) for k in range(1, n_laps + 1)]
    return df, lap_ends, circumference


def tolerance(spec, channel: str) -> float:
    """Half a unit of the last written digit, in SI."""
    _, _, decimals, factor = spec[channel]
    return 0.5 * 10.0 ** (-decimals) / abs(factor) * (1 + 1e-9) + 1e-12


def assert_channels_close(log: Log, df: pd.DataFrame, spec) -> None:
    assert len(log.channels) == len(df)
    for c in df.columns:
        assert c in log.channels, c
        got = log.channels[c].to_numpy(float)
        want = df[c].to_numpy(float)
        diff = got - want
        if c == "heading":
            diff = np.angle(np.exp(1j * diff))
        assert np.nanmax(np.abs(diff)) <= tolerance(spec, c), c


def write_text(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# ============================================================================ the real Fuji lap
@pytest.fixture(scope="module")
def fuji_log() -> Log:
    if not FUJI_DIR.is_dir():
        pytest.skip(f"real AiM data folder {FUJI_DIR} is absent")
    return read_log(FUJI)


def test_fuji_reads_as_aim(fuji_log):
    log = fuji_log
    assert log.metadata["format"] == "aim"
    assert log.metadata["session"] == "Fuji GP Sh"
    assert log.metadata["vehicle"] == "SFJ"
    assert log.metadata["racer"] == "CMD"
    assert log.metadata["date"] == "Tuesday, December 16, 2025"
    assert log.metadata["sample_rate_hz"] == 20.0
    assert log.metadata["duration_s"] == 1135.0
    assert log.metadata["beacon_markers_s"][5:7] == [754.547, 872.023]
    assert log.metadata["segment_times_s"][6] == pytest.approx(117.476)
    assert len(log.channels) == 2390
    assert list(log.channels.index) == list(range(2390))
    for c in ("time", "speed", "latitude", "longitude", "altitude", "lat_acc", "lon_acc",
              "engine_speed", "throttle", "brake", "steering", "heading"):
        assert c in log.channels, c
    assert log.sources["speed"] == ("GPS Speed", "km/h")          # GPS speed preferred
    assert log.sources["lat_acc"] == ("GPS LatAcc", "g")
    assert log.channels["time"].iloc[0] == pytest.approx(753.55)
    assert log.channels["time"].iloc[-1] == pytest.approx(873.0)
    assert np.allclose(np.diff(log.channels["time"]), 0.05)
    # irrelevant channels are kept as logged
    assert "LoggerTemp" in log.raw and log.raw_units["LoggerTemp"] == "°C"
    assert log.raw["LoggerTemp"].iloc[0] == pytest.approx(14.8)


def test_fuji_units_and_ranges(fuji_log):
    ch = fuji_log.channels
    lat, lon = ch["latitude"], ch["longitude"]
    assert abs(lat.mean() - 35.37) < 0.01 and abs(lon.mean() - 138.93) < 0.01
    assert ch["engine_speed"].max() == pytest.approx(7050 * 2 * math.pi / 60)
    assert ch["engine_speed"].min() == pytest.approx(2970 * 2 * math.pi / 60)
    assert ch["brake"].max() == pytest.approx(39.7e5)
    assert ch["altitude"].min() == pytest.approx(588.5518)
    assert 0.0 <= ch["throttle"].min() and ch["throttle"].max() == 1.0
    # lateral acceleration positive to the left: Fuji runs clockwise, so right turns dominate
    assert ch["lat_acc"].mean() < 0
    assert ch["lat_acc"].abs().max() == pytest.approx(1.6584 * G0, rel=1e-6)
    assert ch["heading"].abs().max() <= math.pi


def test_fuji_warns_about_throttle_clip(fuji_log):
    clip = [w for w in fuji_log.warnings if "throttle" in w and "clipped to 1.0" in w]
    assert clip and "107.4 %" in clip[0]


def test_fuji_one_lap(fuji_log):
    laps = split_laps(fuji_log)
    assert len(laps) == 1
    lap = laps[0]
    assert isinstance(lap, Lap)
    assert lap.number == 7            # seventh segment of the session, as in Race Studio
    assert lap.lap_time == pytest.approx(117.476, abs=0.05)
    assert lap.lap_time == pytest.approx(117.476, abs=1e-9)   # interpolated, not snapped
    assert lap.t_start == pytest.approx(754.547) and lap.t_end == pytest.approx(872.023)
    d = lap.data
    assert d["time"].iloc[0] == 0.0 and d["time"].iloc[-1] == pytest.approx(117.476)
    assert np.all(np.diff(d["time"]) > 0)
    assert d["speed"].min() == pytest.approx(59.6 * KMH, abs=0.1 * KMH)
    assert d["speed"].max() == pytest.approx(209.4 * KMH, abs=0.1 * KMH)
    assert abs(d["latitude"].mean() - 35.37) < 0.01 and abs(d["longitude"].mean() - 138.93) < 0.01
    assert 4450 < lap.length < 4600                       # the 4.563 km racing course
    # the distance is integrated GPS speed; the smoothed GPS line agrees, so it is not rescaled
    assert lap.distance_source == "speed" and lap.distance_scale == 1.0
    assert lap.length == pytest.approx(lap.integrated_distance)
    assert abs(lap.integrated_distance / lap.gps_path_length - 1) < 0.002
    assert lap.gps_noise_m < 0.05                         # AiM filters its positions
    assert np.all(np.diff(d["distance"]) >= 0)
    assert not any("scaled" in w for w in lap.warnings)


def test_fuji_select_lap(fuji_log):
    assert select_lap(fuji_log).number == 7
    assert select_lap(fuji_log, 7).lap_time == pytest.approx(117.476)
    with pytest.raises(LogError, match=r"no lap 1 .*laps in the log: 7"):
        select_lap(fuji_log, 1)
    with pytest.raises(LogError):
        select_lap(fuji_log, "slowest")


def test_fuji_distance_grid(fuji_log):
    lap = select_lap(fuji_log)
    g = lap_to_distance_grid(lap, ds=2.0)
    assert np.allclose(np.diff(g["distance"]), 2.0)
    assert g["distance"].iloc[0] == 0.0 and g["distance"].iloc[-1] <= lap.length
    assert np.all(np.diff(g["time"]) > 0)
    assert g["time"].iloc[-1] == pytest.approx(lap.lap_time, abs=0.1)
    assert set(lap.data.columns) == set(g.columns)
    assert g["speed"].max() <= lap.data["speed"].max() + 1e-9
    with pytest.raises(LogError):
        lap_to_distance_grid(lap, ds=0)


def test_fuji_gps_split_matches_beacons(fuji_log):
    """Start/finish line at the beacon position gives the same lap within a sample."""
    ch = fuji_log.channels
    lat = np.interp(754.547, ch["time"], ch["latitude"])
    lon = np.interp(754.547, ch["time"], ch["longitude"])
    laps = split_laps(fuji_log, use_beacons=False, start_finish=(lat, lon))
    assert len(laps) == 1
    assert laps[0].lap_time == pytest.approx(117.476, abs=0.05)


# ============================================================================ round trips
@pytest.fixture(scope="module")
def session():
    return synthetic_session()


def test_aim_round_trip(tmp_path, session):
    df, ends, circ = session
    meta = {"session": "Test", "vehicle": "Car", "racer": "Me", "beacon_markers_s": ends}
    path = write_aim_csv(tmp_path / "s.csv", df, meta)
    text = path.read_text()
    assert text.startswith('"Format","AiM CSV File"\n')
    assert '"GPS Speed","' in text and '"km/h"' in text and '"rpm"' in text
    log = read_log(path)
    assert log.metadata["format"] == "aim"
    assert log.metadata["session"] == "Test" and log.metadata["racer"] == "Me"
    assert log.metadata["beacon_markers_s"] == pytest.approx(ends, abs=5e-4)
    assert log.metadata["segment_times_s"][0] == pytest.approx(ends[0], abs=1e-3)
    assert_channels_close(log, df, AIM_CHANNELS)
    assert log.warnings == []
    laps = split_laps(log)
    assert [lap.number for lap in laps] == [2, 3]
    for lap, (a, b) in zip(laps, zip(ends[:-1], ends[1:])):
        assert lap.lap_time == pytest.approx(b - a, abs=1e-3)
        assert lap.length == pytest.approx(circ, rel=0.01)
    # the native sign convention is AiM's (right positive): the file holds negative lateral g
    raw_lat = [ln for ln in text.splitlines() if ln.startswith('"0.000"')][0].split(",")
    names = [ln for ln in text.splitlines() if '"GPS LatAcc"' in ln][0].split(",")
    assert float(raw_lat[names.index('"GPS LatAcc"')].strip('"')) < 0


def test_motec_round_trip(tmp_path, session):
    df, ends, circ = session
    meta = {"venue": "Circle", "driver": "Me", "beacon_markers_s": ends, "sample_rate_hz": 20.0}
    path = write_motec_csv(tmp_path / "m.csv", df, meta)
    text = path.read_text()
    assert text.startswith('"Format","MoTeC CSV File"')
    log = read_log(path)
    assert log.metadata["format"] == "motec"
    assert log.metadata["venue"] == "Circle" and log.metadata["driver"] == "Me"
    assert log.metadata["sample_rate_hz"] == 20.0
    assert log.metadata["workbook"] == ""      # written empty, read back as the empty string
    assert log.metadata["beacon_markers_s"] == pytest.approx(ends, abs=5e-4)
    assert log.sources["speed"][0] == "Ground Speed"
    assert_channels_close(log, df, MOTEC_CHANNELS)
    assert log.warnings == []
    laps = split_laps(log)
    assert len(laps) == 2 and laps[0].lap_time == pytest.approx(ends[1] - ends[0], abs=1e-3)


def test_motec_real_layout_header(tmp_path):
    """The i2 export layout: several key/value groups a line, markers in one cell, G units."""
    text = "\n".join([
        '"Format","MoTeC CSV File",,,"Workbook","Lap analysis"',
        '"Venue","Phillip Island",,,"Worksheet","Speed"',
        '"Vehicle","GT3",,,"Vehicle Desc",""',
        '"Driver","A. Driver",,,"Engine ID",""',
        '"Device","ADL3"',
        '"Comment","",,,"Session","Race 1"',
        '"Log Date","05/05/2025",,,"Origin Time","0.000","s"',
        '"Log Time","10:00:00",,,"Start Time","0.000","s"',
        '"Sample Rate","10.000","Hz",,"End Time","0.400","s"',
        '"Duration","0:00:00.400",,,"Start Distance","0","m"',
        '"Range","entire outing",,,"End Distance","0","m"',
        '"Beacon Markers","0.100 0.300 "',
        "", "",
        '"Time","Ground Speed","Corr Speed","G Force Lat","Engine RPM","Brake Pressure","Throttle Pos","Gear"',
        '"s","km/h","km/h","G","rpm","kPa","%",""',
        "", "",
        '"0.000","100.0","90.0","0.50","6000","100","50.0","3"',
        '"0.100","101.0","91.0","0.60","6100","200","60.0","3"',
        '"0.200","102.0","92.0","0.70","6200","300","70.0","4"',
        '"0.300","103.0","93.0","0.80","6300","400","80.0","4"',
        '"0.400","104.0","94.0","0.90","6400","500","90.0","4"',
    ]) + "\n"
    log = read_log(write_text(tmp_path, "i2.csv", text))
    md = log.metadata
    assert md["format"] == "motec" and md["venue"] == "Phillip Island" and md["session"] == "Race 1"
    assert md["workbook"] == "Lap analysis" and md["device"] == "ADL3"
    assert md["sample_rate_hz"] == 10.0 and md["duration_s"] == pytest.approx(0.4)
    assert md["beacon_markers_s"] == [0.1, 0.3]
    ch = log.channels
    assert ch["speed"].tolist() == pytest.approx(np.array([100, 101, 102, 103, 104]) * KMH)  # Ground first
    assert ch["lat_acc"].iloc[0] == pytest.approx(0.5 * G0)
    assert ch["brake"].iloc[-1] == pytest.approx(500e3)
    assert ch["throttle"].iloc[2] == pytest.approx(0.7)
    assert ch["engine_speed"].iloc[0] == pytest.approx(6000 * math.pi / 30)
    assert log.raw["Gear"].tolist() == [3, 3, 4, 4, 4] and log.raw_units["Gear"] == ""
    laps = split_laps(log)
    assert len(laps) == 1 and laps[0].number == 2 and laps[0].lap_time == pytest.approx(0.2)


def test_plain_csv_with_toml_mapping(tmp_path, session):
    df, ends, circ = session
    plain = pd.DataFrame({
        "t_ms": df["time"] * 1000.0,   # not a supported unit: must be mapped from a seconds column instead
        "Zeit": df["time"],
        "Tempo": df["speed"] / 0.44704,          # mph
        "Lat": df["latitude"], "Lon": df["longitude"],
        "Hoehe": df["altitude"] / 0.3048,        # ft
        "QuerG": df["lat_acc"] / G0,
        "Drehzahl": df["engine_speed"] * 30 / math.pi,
        "Gas": df["throttle"] * 100,
        "Bremse": df["brake"] / 6894.757293168,  # psi
        "Lenkung": -df["steering"],              # logged right-positive: invert
        "Kurs": df["heading"],                   # rad
    })
    csv_path = tmp_path / "plain.csv"
    plain.to_csv(csv_path, index=False, float_format="%.10g")
    toml = tmp_path / "map.toml"
    toml.write_text("\n".join([
        "[columns]",
        'time = { column = "Zeit", unit = "s" }',
        'speed = { column = "Tempo", unit = "mph" }',
        'latitude = { column = "Lat", unit = "deg" }',
        'longitude = { column = "Lon", unit = "deg" }',
        'altitude = { column = "Hoehe", unit = "ft" }',
        'lat_acc = { column = "QuerG", unit = "g" }',
        'engine_speed = { column = "Drehzahl", unit = "rpm" }',
        'throttle = { column = "Gas", unit = "%" }',
        'brake = { column = "Bremse", unit = "psi" }',
        'steering = { column = "Lenkung", unit = "rad", invert = true }',
        'heading = { column = "Kurs", unit = "rad" }',
    ]) + "\n")
    log = read_log(csv_path, mapping=toml)
    assert log.metadata["format"] == "plain"
    for c in ("time", "speed", "latitude", "longitude", "altitude", "lat_acc", "engine_speed",
              "throttle", "brake", "steering", "heading"):
        assert np.allclose(log.channels[c], df[c], rtol=1e-8, atol=1e-9), c
    assert "lon_acc" not in log.channels and "t_ms" in log.raw
    # the same with a dict mapping
    log2 = read_log(csv_path, mapping={"time": ("Zeit", "s"), "speed": ("Tempo", "mph")})
    assert np.allclose(log2.channels["speed"], df["speed"])
    # no beacons: laps from the start/finish line at the first GPS point
    laps = split_laps(log)
    assert len(laps) == 3
    assert laps[0].t_start == pytest.approx(0.0)
    for lap, (a, b) in zip(laps, zip([0.0] + ends[:-1], ends)):
        assert lap.lap_time == pytest.approx(b - a, abs=0.01)
        assert lap.length == pytest.approx(circ, rel=0.005)


def test_plain_units_in_header(tmp_path):
    text = "Time [s],Speed (km/h),RPM [rpm],Note\n0,36,3000,a\n0.5,72,3100,b\n1.0,108,3200,c\n"
    log = read_log(write_text(tmp_path, "p.csv", text))
    assert log.channels["speed"].tolist() == pytest.approx([10, 20, 30])
    assert log.channels["engine_speed"].iloc[0] == pytest.approx(100 * math.pi)
    assert any("text channels dropped: Note" in w for w in log.warnings)


def test_plain_semicolon(tmp_path):
    text = "time;speed\n0;1\n1;2\n2;3\n"
    log = read_log(write_text(tmp_path, "p.csv", text), mapping={"time": ("time", "s"), "speed": ("speed", "m/s")})
    assert log.channels["speed"].tolist() == [1, 2, 3]


# ============================================================================ errors
AIM_HEAD = '"Format","AiM CSV File"\n"Session","x"\n"Beacon Markers","1.0","3.0"\n\n'


def aim_text(names, units, rows, head=AIM_HEAD) -> str:
    q = lambda cells: ",".join(f'"{c}"' for c in cells)  # noqa: E731
    return head + q(names) + "\n" + q(units) + "\n\n" + "\n".join(q(r) for r in rows) + "\n"


def small_rows(n=20, rate=10.0):
    return [[f"{i / rate:.3f}", f"{100 + i:.1f}", "0.5"] for i in range(n)]


def test_missing_channel_lists_present(tmp_path):
    p = write_text(tmp_path, "fuji.csv", aim_text(["Time", "GPS Speed", "GPS LatAcc"], ["s", "km/h", "g"], small_rows()))
    log = read_log(p)
    log.require("time", "speed")
    with pytest.raises(LogError) as e:
        log.require("speed", "engine_speed")
    msg = str(e.value)
    assert msg.startswith("fuji.csv: no 'engine_speed' channel") and "(file has: time, speed, lat_acc)" in msg
    assert "\n" not in msg and isinstance(e.value, LapsimError)


def test_unknown_unit_names_channel_and_unit(tmp_path):
    p = write_text(tmp_path, "f.csv", aim_text(["Time", "GPS Speed", "GPS LatAcc"], ["s", "furlongs", "g"], small_rows(40)))
    log = read_log(p)
    assert "speed" not in log.channels
    assert any("furlongs" in w for w in log.warnings)
    with pytest.raises(LogError, match=r"f\.csv: no 'speed' channel; column 'GPS Speed' has unknown speed unit 'furlongs'"):
        log.require("speed")
    with pytest.raises(LogError, match="furlongs"):
        split_laps(log)
    # a second speed source with a proper unit is used instead, with a warning
    p2 = write_text(tmp_path, "g.csv", aim_text(["Time", "GPS Speed", "Speed"], ["s", "furlongs", "mph"],
                                                [r[:2] + ["10"] for r in small_rows()]))
    log2 = read_log(p2)
    assert log2.sources["speed"] == ("Speed", "mph") and log2.channels["speed"].iloc[0] == pytest.approx(4.4704)
    assert any("furlongs" in w and "'Speed' instead" in w for w in log2.warnings)


def test_missing_unit_is_not_guessed(tmp_path):
    p = write_text(tmp_path, "f.csv", aim_text(["Time", "GPS Speed"], ["s", ""], [r[:2] for r in small_rows()]))
    log = read_log(p)
    with pytest.raises(LogError, match="'GPS Speed' has no speed unit"):
        log.require("speed")
    # the time channel needs its unit at once
    p = write_text(tmp_path, "g.csv", aim_text(["Time", "GPS Speed"], ["min", "km/h"], [r[:2] for r in small_rows()]))
    with pytest.raises(LogError, match=r"g\.csv: no usable time channel.*'min'"):
        read_log(p)


def test_mapping_errors(tmp_path):
    p = write_text(tmp_path, "p.csv", "a,b\n0,1\n1,2\n")
    with pytest.raises(LogError, match=r"channel 'speed' \(column 'b'\): unknown speed unit 'furlongs'"):
        read_log(p, mapping={"time": ("a", "s"), "speed": ("b", "furlongs")})
    with pytest.raises(LogError, match="unknown channel 'velocity'"):
        read_log(p, mapping={"velocity": ("b", "m/s")})
    with pytest.raises(LogError, match=r"mapped column 'c' for 'speed' not in the file \(columns: a, b\)"):
        read_log(p, mapping={"time": ("a", "s"), "speed": ("c", "m/s")})
    with pytest.raises(LogError, match=r"p\.csv: no usable time channel"):
        read_log(p)  # plain without a mapping: no units, so no time
    bad = write_text(tmp_path, "m.toml", "[columns\nspeed = 1")
    with pytest.raises(LogError, match=r"m\.toml: not a valid TOML"):
        read_log(p, mapping=bad)
    with pytest.raises(LogError, match="missing.toml"):
        read_log(p, mapping=tmp_path / "missing.toml")


@pytest.mark.parametrize("content, pattern", [
    (b"", r"empty\.csv: empty file"),
    (b"  \n\n \r\n", r"empty\.csv: empty file"),
    (b'"Format","AiM CSV File"\n"Session","x"\n', r"empty\.csv: aim header but no channel row"),
    (b'"Format","AiM CSV File"\n"Session","x"\n\n', r"empty\.csv: aim header but no channel row"),
    (b'"Format","MoTeC CSV File"\n\n"Time","Speed"\n', r"empty\.csv: line 4: no units row"),
    (b'"Format","AiM CSV File"\n\n"Time","Speed"\n"s","km/h"\n\n', r"empty\.csv: no data rows"),
    (b'"Format","AiM CSV File"\n\n"Time","Speed"\n"s"\n\n"0","1"\n', r"units row has 1 fields, the channel row 2"),
    (b"\x00\xff\xfe garbage \x13\x37\n\x89PNG\r\n", r"empty\.csv: no usable time channel"),
    (bytes(range(256)) * 4, r"empty\.csv: "),
    (b"Time,Speed\n", r"empty\.csv: no usable time channel"),
])
def test_broken_files(tmp_path, content, pattern):
    p = tmp_path / "empty.csv"
    p.write_bytes(content)
    with pytest.raises(LogError, match=pattern) as e:
        read_log(p)
    assert "\n" not in str(e.value)


def test_missing_file_and_bad_format(tmp_path):
    with pytest.raises(LogError, match=r"nope\.csv: cannot read"):
        read_log(tmp_path / "nope.csv")
    p = write_text(tmp_path, "a.csv", aim_text(["Time", "Speed"], ["s", "km/h"], [r[:2] for r in small_rows()]))
    with pytest.raises(LogError, match="unknown log format 'xrk'"):
        read_log(p, fmt="xrk")
    assert read_log(p, fmt="AIM").metadata["format"] == "aim"


def test_time_backwards_is_an_error(tmp_path):
    rows = small_rows()
    rows[5][0] = "0.100"
    p = write_text(tmp_path, "b.csv", aim_text(["Time", "GPS Speed", "GPS LatAcc"], ["s", "km/h", "g"], rows))
    with pytest.raises(LogError, match=r"b\.csv: line 13: time goes backwards"):
        read_log(p)


def test_too_many_bad_rows(tmp_path):
    rows = small_rows()
    for r in rows[:6]:
        r[1] = "x1"
    p = write_text(tmp_path, "b.csv", aim_text(["Time", "GPS Speed", "GPS LatAcc"], ["s", "km/h", "g"], rows))
    with pytest.raises(LogError, match=r"6 of 20 data rows"):
        read_log(p)


# ============================================================================ data quality
def test_quality_repairs(tmp_path):
    rows = small_rows(40)
    rows[3][1] = "abc"              # non-numeric cell -> NaN, interpolated
    rows[10][1] = ""                # short gap (0.2 s) -> interpolated
    rows[11][1] = ""
    for k in range(20, 30):         # 1.1 s gap -> left NaN
        rows[k][2] = ""
    rows.insert(15, list(rows[14]))  # repeated timestamp -> dropped
    text = aim_text(["Time", "GPS Speed", "GPS LatAcc"], ["s", "km/h", "g"], rows)
    text += '"4.000","140.0"\n'     # wrong field count -> dropped
    text += '"4.100","141.0","0.5'  # truncated last line -> dropped
    log = read_log(write_text(tmp_path, "q.csv", text))
    ch = log.channels
    assert len(ch) == 40
    assert ch["speed"].iloc[3] == pytest.approx(103 * KMH)
    assert ch["speed"].iloc[10] == pytest.approx(110 * KMH) and ch["speed"].iloc[11] == pytest.approx(111 * KMH)
    assert ch["lat_acc"].iloc[20:30].isna().all() and ch["lat_acc"].iloc[19] == pytest.approx(-0.5 * G0)  # AiM: right positive
    assert ch["time"].iloc[-1] == pytest.approx(3.9)
    w = " | ".join(log.warnings)
    assert "1 non-numeric cells set to NaN (lines 11; channels GPS Speed)" in w
    assert "speed: 3 missing samples interpolated" in w
    assert "lat_acc: 10 missing samples left NaN" in w
    assert "1 repeated timestamps dropped" in w
    assert "1 malformed data rows dropped" in w
    assert "truncated last line dropped" in w


def test_gps_dropouts_masked_and_interpolated(tmp_path):
    names = ["Time", "GPS Speed", "GPS Latitude", "GPS Longitude", "GPS Nsat", "RPM"]
    units = ["s", "km/h", "deg", "deg", "", "rpm"]
    rows = [[f"{i / 10:.3f}", "100.0", f"{35.0 + i * 1e-5:.8f}", f"{139.0 + i * 1e-5:.8f}", "9", "5000"]
            for i in range(30)]
    rows[5][2:4] = ["0.00000000", "0.00000000"]       # no fix
    rows[8][4] = "0"                                  # no satellites
    rows[8][1] = "0.0"                                # GPS speed of that sample is garbage too
    log = read_log(write_text(tmp_path, "g.csv", aim_text(names, units, rows)))
    ch = log.channels
    assert ch["latitude"].iloc[5] == pytest.approx(35.0 + 5e-5)
    assert ch["longitude"].iloc[8] == pytest.approx(139.0 + 8e-5)
    assert ch["speed"].iloc[8] == pytest.approx(100 * KMH)           # GPS channel: masked too
    assert ch["engine_speed"].iloc[8] == pytest.approx(5000 * math.pi / 30)
    assert any("2 samples without GPS fix masked" in w for w in log.warnings)


def test_throttle_clipped(tmp_path):
    rows = [[f"{i / 10:.1f}", v] for i, v in enumerate(["-0.4", "50", "101.7", "107.4", "20"])]
    log = read_log(write_text(tmp_path, "t.csv", aim_text(["Time", "Throttle-pct"], ["s", "%"], rows)))
    assert log.channels["throttle"].tolist() == pytest.approx([0.0, 0.5, 1.0, 1.0, 0.2])
    assert any("2 samples above 100 % (max 107.4 %) clipped to 1.0" in w for w in log.warnings)


def test_crlf_bom_and_latin1(tmp_path):
    text = aim_text(["Time", "GPS Speed", "WT"], ["s", "km/h", "°C"], [r[:2] + ["50"] for r in small_rows()])
    p = tmp_path / "w.csv"
    p.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode("utf-8"))
    log = read_log(p)
    assert log.metadata["format"] == "aim" and log.raw_units["WT"] == "°C"
    p.write_bytes(text.encode("latin-1"))
    assert read_log(p).channels["speed"].iloc[0] == pytest.approx(100 * KMH)


# ============================================================================ laps
def test_distance_scaled_to_gps_with_warning(tmp_path, session):
    df, ends, circ = session
    bad = df.copy()
    bad["speed"] *= 1.10                      # wheel speed reading 10 % high
    log = read_log(write_aim_csv(tmp_path / "s.csv", bad, {"beacon_markers_s": ends}))
    lap = split_laps(log)[0]
    assert lap.length == pytest.approx(circ, rel=0.005)
    assert lap.distance_scale == pytest.approx(1 / 1.1, rel=0.005)
    assert any("scaled by 0.90" in w for w in lap.warnings)


def test_no_laps_and_no_gps(tmp_path):
    p = write_text(tmp_path, "n.csv", aim_text(["Time", "GPS Speed"], ["s", "km/h"], [r[:2] for r in small_rows()],
                                               head='"Format","AiM CSV File"\n\n'))
    log = read_log(p)
    with pytest.raises(LogError, match=r"n\.csv: .*no GPS position"):
        split_laps(log)
    with pytest.raises(LogError):
        select_lap(log)


def test_beacons_outside_data_fall_back_to_gps(tmp_path, session):
    df, ends, circ = session
    log = read_log(write_aim_csv(tmp_path / "s.csv", df, {"beacon_markers_s": [1000.0, 2000.0]}))
    laps = split_laps(log)
    assert len(laps) == 3 and "do not bracket" in laps[0].warnings[0]


def test_distance_grid_synthetic(session):
    df, ends, circ = session
    log = Log(channels=df, metadata={"beacon_markers_s": ends}, source="mem.csv")
    lap = split_laps(log)[0]
    g = lap_to_distance_grid(lap, ds=0.5)
    assert np.allclose(np.diff(g["distance"]), 0.5)
    assert g["distance"].iloc[-1] > lap.length - 0.5
    # speed on the grid agrees with speed interpolated at the grid times
    v_at_t = np.interp(g["time"] + lap.t_start, df["time"], df["speed"])
    assert np.allclose(g["speed"], v_at_t, atol=0.02)
    assert np.all(np.abs(g["heading"]) <= math.pi)


# ============================================================================ tracks
@dataclass(frozen=True)
class _FakeTrack:
    name: str
    s: np.ndarray
    curvature: np.ndarray
    elevation: np.ndarray | None = None


@pytest.fixture
def fake_track_module(monkeypatch):
    """Replace the Track class that lapsim.logs builds its lat_acc-only circuit with."""
    import lapsim.logs._laps as laps_module
    monkeypatch.setattr(laps_module, "Track", _FakeTrack)


def test_track_from_log_gps_route(session):
    # the circle of the synthetic session: every lap of the log shapes one line
    df, ends, circ = session
    laps = split_laps(Log(channels=df, metadata={"beacon_markers_s": ends}, source="c.csv"))
    assert len(laps) == 2 and all(lap.session is laps[0].session for lap in laps)
    tr = track_from_log(laps[0], ds=2.0)
    assert tr.name == "c lap 2" and tr.ds == pytest.approx(2.0, rel=0.01)
    assert tr.length == pytest.approx(circ, rel=0.002)
    np.testing.assert_allclose(tr.curvature, 1 / 120.0, rtol=0.02)
    assert tr.elevation is not None and tr.x is not None


def test_track_from_log_curvature_fallback(fake_track_module, session):
    df, ends, circ = session
    no_gps = df.drop(columns=["latitude", "longitude"])
    lap = split_laps(Log(channels=no_gps, metadata={"beacon_markers_s": ends}, source="c.csv"))[0]
    tr = track_from_log(lap, ds=1.0)
    assert isinstance(tr, _FakeTrack)
    assert tr.s[0] == 0.0 and np.allclose(np.diff(tr.s), tr.s[1])
    assert tr.s[-1] + tr.s[1] == pytest.approx(lap.length)
    assert np.allclose(tr.curvature, 1 / 120.0, rtol=0.01)      # left turn: positive
    assert tr.elevation is not None and tr.elevation.max() == pytest.approx(605.0, abs=0.1)
    with pytest.raises(LogError, match="lat_acc"):
        track_from_log(split_laps(Log(channels=no_gps.drop(columns=["lat_acc"]),
                                      metadata={"beacon_markers_s": ends}, source="c.csv"))[0])


def test_track_from_log_real_track_module(fuji_log):
    from lapsim.model import track_from_latlon  # noqa: F401  (an ImportError fails the test)
    lap = select_lap(fuji_log)
    tr = track_from_log(lap, ds=2.0)
    assert 4400 < tr.length < 4700
    assert tr.elevation is not None
    # Fuji runs clockwise: one full turn to the right
    assert np.sum(tr.curvature) * tr.ds / (2 * math.pi) == pytest.approx(-1.0, abs=0.02)
    # without GPS: curvature from a_y / v^2 on the real Track, agreeing with the GPS geometry
    no_gps = Lap(lap.number, lap.t_start, lap.t_end, lap.lap_time,
                 lap.data.drop(columns=["latitude", "longitude"]), source=lap.source)
    tr2 = track_from_log(no_gps, ds=2.0)
    assert tr2.length == pytest.approx(lap.length, rel=1e-6)
    assert np.sum(tr2.curvature) * tr2.ds / (2 * math.pi) == pytest.approx(-1.0, abs=0.02)
    n = min(len(tr.s), len(tr2.s))
    assert np.corrcoef(tr.curvature[:n], tr2.curvature[:n])[0, 1] > 0.95


# ============================================================================ writers
def test_writers_reject_bad_frames(tmp_path):
    with pytest.raises(LogError, match="no 'time' column"):
        write_aim_csv(tmp_path / "x.csv", pd.DataFrame({"speed": [1.0]}), {})
    with pytest.raises(LogError, match="not numeric"):
        write_motec_csv(tmp_path / "x.csv", pd.DataFrame({"time": [0.0], "note": ["a"]}), {})
    assert not (tmp_path / "x.csv").exists()


def test_writer_nan_and_extra_columns(tmp_path):
    df = pd.DataFrame({"time": [0.0, 0.1, 0.2, 0.3], "speed": [10.0, np.nan, 12.0, 13.0], "gear": [2, 2, 3, 3]})
    log = read_log(write_aim_csv(tmp_path / "x.csv", df, {}))
    assert log.channels["speed"].tolist() == pytest.approx([10, 11, 12, 13])  # interpolated
    assert log.raw["gear"].tolist() == [2, 2, 3, 3]
