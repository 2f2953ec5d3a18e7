"""lapsim.model._track: arcs and straights, XY lines, GPS laps, the bundled circuit."""

import math
from pathlib import Path

import numpy as np
import pytest

from lapsim.errors import TrackError
from lapsim.model import (EXAMPLE_TRACK, Track, load_track, local_tangent_plane, track_from_latlon,
                          track_from_segments, track_from_xy)

FUJI_LOG = Path("/work/shared/data/aim_sfj_fuji/fuji_sfj_lap_1m57_476.csv")

# WGS-84, for the reference formulas below (independent of the ECEF route in lapsim.model._track).
A, F = 6378137.0, 1 / 298.257223563
E2 = F * (2 - F)


def meridian_radius(lat):
    return A * (1 - E2) / (1 - E2 * math.sin(lat) ** 2) ** 1.5


def prime_vertical_radius(lat):
    return A / math.sqrt(1 - E2 * math.sin(lat) ** 2)


def read_segments(path):
    """(type, length, radius) rows of a segments CSV, parsed here without lapsim."""
    rows = []
    for line in Path(path).read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("type"):
            continue
        kind, length, radius = (f.strip() for f in line.split(","))
        rows.append((kind, float(length), float(radius) if radius else math.inf))
    return rows


def integrate_segments(rows, step=0.05):
    """End position and heading of arcs and straights, by small Euler steps on the complex plane."""
    z, heading = 0j, 0.0
    for kind, length, radius in rows:
        k = {"straight": 0.0, "left": 1 / radius, "right": -1 / radius}[kind]
        n = max(1, int(round(length / step)))
        h = length / n
        for _ in range(n):
            # midpoint rule: heading at the middle of the step
            z += h * np.exp(1j * (heading + 0.5 * k * h))
            heading += k * h
    return z, heading


# --------------------------------------------------------------------------- segments


@pytest.mark.parametrize("kind, radius", [("left", 50.0), ("left", 123.4), ("right", 80.0)])
def test_constant_radius_circle_is_exactly_one_over_r(kind, radius):
    track = track_from_segments([kind], [2 * math.pi * radius], [radius])
    expected = (1 if kind == "left" else -1) / radius
    np.testing.assert_allclose(track.curvature, expected, rtol=1e-12)
    assert track.length == pytest.approx(2 * math.pi * radius, rel=1e-12)
    assert track.ds == pytest.approx(1.0, rel=0.01) and track.closed
    np.testing.assert_allclose(np.hypot(track.x, track.y - expected ** -1 * 1.0), abs(radius), rtol=1e-9)


def test_segment_lengths_are_kept_exactly():
    lengths = [333.3, 7.1, 250.0, 40.25, 123.456]
    track = track_from_segments(["straight", "left", "straight", "RIGHT", "Left"], lengths,
                                [None, 30, None, 45, 200])
    assert track.length == pytest.approx(sum(lengths), rel=1e-12)
    np.testing.assert_allclose(np.diff(track.s), track.ds, rtol=1e-9)
    assert track.ds == pytest.approx(1.0, rel=0.01)


def test_rolling_mean_gives_progressive_entry_and_exit():
    # 800 m straight, 400 m left of R 50, 800 m straight: transitions near 800 m and 1200 m.
    track = track_from_segments(["straight", "left", "straight"], [800, 400, 800], [None, 50, None])
    s, k = track.s, track.curvature
    reach = 16 + 20 * track.ds      # one coarse step of linear ramp plus the rolling window
    assert np.allclose(k[(s > 800 + reach) & (s < 1200 - reach)], 1 / 50, rtol=1e-12)
    assert np.allclose(k[(s < 800 - reach) | (s > 1200 + reach)], 1 / 600, rtol=1e-12)
    entry = k[(s > 800 - reach) & (s < 800 + reach)]
    assert np.all(np.diff(entry) >= -1e-15) and entry[0] < 1 / 500 and entry[-1] > 1 / 51
    assert np.all((k >= 1 / 600 - 1e-15) & (k <= 1 / 50 + 1e-15))
    # several samples in the transition: not a step
    assert np.count_nonzero((k > 1 / 550) & (k < 1 / 55)) >= 10


def test_left_right_flick_does_not_divide_through_zero():
    track = track_from_segments(["straight", "left", "right", "straight"], [500, 100, 100, 500],
                                [None, 40, 40, None])
    k = track.curvature
    assert np.abs(k).max() <= 1 / 40 + 1e-12
    flick = (track.s > 560) & (track.s < 640)
    assert np.all(np.abs(k[flick]) > 1 / 45)        # the radius stays near 40 m through the flick
    assert np.count_nonzero(np.diff(np.sign(k[flick]))) == 1


def test_rolling_mean_wraps_around_the_lap():
    # The same lap started at another segment must give the same curvature, shifted.
    types, lengths, radii = ["straight", "left", "straight", "right"], [480, 320, 640, 160], [None, 60, None, 90]
    a = track_from_segments(types, lengths, radii)
    b = track_from_segments(types[1:] + types[:1], lengths[1:] + lengths[:1], radii[1:] + radii[:1])
    assert a.ds == b.ds == 1.0
    np.testing.assert_allclose(np.roll(a.curvature, -480), b.curvature, rtol=1e-9)


def test_upsample_and_window_options():
    plain = track_from_segments(["straight", "left"], [320, 160], [None, 40], upsample=1, window=1)
    assert plain.ds == 16.0
    # Coarse samples sit at the cell centres; grid points on a boundary (s = 0 and 320) fall
    # halfway between two samples, so they get the mean RADIUS (600 + 40) / 2, not the mean curvature.
    np.testing.assert_allclose(plain.curvature[[0, 20]], 1 / 320)
    np.testing.assert_allclose(plain.curvature[1:20], 1 / 600)
    np.testing.assert_allclose(plain.curvature[21:], 1 / 40)
    fine = track_from_segments(["straight", "left"], [320, 160], [None, 40], upsample=32, window=5,
                               base_step_m=8.0, straight_radius_m=1000.0)
    assert fine.ds == 0.25 and fine.curvature.min() == pytest.approx(1 / 1000)


@pytest.mark.parametrize("kwargs, match", [
    ({"upsample": 0}, "upsample must be an integer >= 1"),
    ({"upsample": 1.5}, "upsample"),
    ({"window": True}, "window must be an integer"),
    ({"window": 0}, "window"),
    ({"base_step_m": 0.0}, "base_step_m must be > 0"),
    ({"straight_radius_m": -600.0}, "straight_radius_m must be > 0"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(TrackError, match=match):
        track_from_segments(["left"], [100], [20], **kwargs)


@pytest.mark.parametrize("types, lengths, radii, match", [
    (["left"], [100], [0.0], "segment 1: radius_m must be > 0"),
    (["straight", "right"], [100, 50], [None, -20], "segment 2: radius_m must be > 0"),
    (["left"], [100], [math.nan], "segment 1: radius_m"),
    (["left"], [0.0], [20], "segment 1: length_m must be > 0"),
    (["left"], [math.nan], [20], "segment 1: length_m"),
    (["hairpin"], [100], [20], "segment 1: unknown type 'hairpin'"),
    (["left", "left"], [100], [20, 20], "differ in length"),
    ([], [], [], "no segments"),
])
def test_bad_segments(types, lengths, radii, match):
    with pytest.raises(TrackError, match=match):
        track_from_segments(types, lengths, radii)


def test_segments_csv(tmp_path):
    path = tmp_path / "mini.csv"
    path.write_text("# a comment\nType,Length_m,Radius_m\nStraight,300,\n\nLEFT,157.08,50\nstraight,300,999\n"
                    "left,157.08,50\n")
    track = load_track(path)
    assert track.name == "mini" and track.length == pytest.approx(914.16)
    assert track.curvature.max() == pytest.approx(1 / 50)
    assert track.curvature.min() == pytest.approx(1 / 600)   # a radius on a straight is ignored


@pytest.mark.parametrize("body, match", [
    ("type,length_m,radius_m\nstraight,100,\nleft,50,0\n", "row 2 \\(line 3\\): radius_m must be > 0"),
    ("type,length_m,radius_m\nleft,50,-3\n", "row 1 \\(line 2\\): radius_m must be > 0"),
    ("type,length_m,radius_m\nleft,50,\n", "row 1 \\(line 2\\): radius_m .*must be a number"),
    ("type,length_m,radius_m\nstraight,nan,\n", "row 1 \\(line 2\\): length_m must be finite"),
    ("type,length_m,radius_m\nstraight,100,\nstraight,0,\n", "row 2 \\(line 3\\): length_m must be > 0"),
    ("type,length_m,radius_m\nstraight,-10,\n", "row 1 \\(line 2\\): length_m must be > 0"),
    ("type,length_m,radius_m\nstraight,abc,\n", "row 1 \\(line 2\\): length_m must be a number"),
    ("type,length_m,radius_m\n# note\nkink,100,30\n", "row 1 \\(line 3\\): unknown type 'kink'"),
    ("type,length_m\nstraight,100\n", "missing column 'radius_m'"),
    ("type,length_m,radius_m\n", "no segments"),
    ("", "empty track file"),
    ("# only a comment\n\n", "empty track file"),
    ("a,b,c\n1,2,3\n", "cannot tell the track layout"),
])
def test_bad_segments_csv(tmp_path, body, match):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(TrackError, match=match) as err:
        load_track(path)
    assert str(err.value).startswith("bad.csv") and "\n" not in str(err.value)


def test_missing_track_file(tmp_path):
    with pytest.raises(TrackError, match="not found"):
        load_track(tmp_path / "none.csv")


# --------------------------------------------------------------------------- XY lines


def circle(radius, n, clockwise=False, endpoint=False):
    theta = np.linspace(0, 2 * np.pi, n, endpoint=endpoint)
    if clockwise:
        theta = -theta
    return radius * np.cos(theta), radius * np.sin(theta)


@pytest.mark.parametrize("n", [40, 200, 1000])
def test_xy_circle_curvature(n):
    track = track_from_xy(*circle(100.0, n))
    np.testing.assert_allclose(track.curvature, 0.01, rtol=0.01)
    assert track.length == pytest.approx(2 * np.pi * 100, rel=1e-3)
    np.testing.assert_allclose(np.hypot(track.x, track.y), 100, rtol=1e-3)
    heading = track.heading()
    assert heading[-1] - heading[0] == pytest.approx(2 * np.pi, abs=0.02)


def test_xy_clockwise_circle_is_negative_and_duplicate_end_point_is_dropped():
    track = track_from_xy(*circle(100.0, 201, clockwise=True, endpoint=True), ds=2.0)
    np.testing.assert_allclose(track.curvature, -0.01, rtol=0.01)
    assert track.ds == pytest.approx(2.0, rel=0.01)
    assert track.length == pytest.approx(2 * np.pi * 100, rel=1e-3)


def test_xy_ellipse_matches_analytic_curvature():
    a, b = 300.0, 120.0
    theta = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    track = track_from_xy(a * np.cos(theta), b * np.sin(theta))
    t = np.arctan2(track.y / b, track.x / a)           # parameter of each grid point
    exact = a * b / (a ** 2 * np.sin(t) ** 2 + b ** 2 * np.cos(t) ** 2) ** 1.5
    np.testing.assert_allclose(track.curvature, exact, rtol=0.01)
    # Ramanujan's perimeter approximation is good to ~1e-6 at this aspect ratio.
    h = ((a - b) / (a + b)) ** 2
    perimeter = np.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))
    assert track.length == pytest.approx(perimeter, rel=1e-4)


def test_xy_smoothing_keeps_a_noisy_circle_near_its_radius():
    rng = np.random.default_rng(1)
    x, y = circle(150.0, 600)
    noisy = track_from_xy(x + rng.normal(0, 0.3, x.size), y + rng.normal(0, 0.3, y.size), smoothing=0.3)
    assert 1 / np.mean(noisy.curvature) == pytest.approx(150, rel=0.02)
    assert np.std(noisy.curvature) < 0.2 / 150


def test_open_loop_is_an_error_and_open_course_works():
    theta = np.linspace(0, 1.5 * np.pi, 300)
    x, y = 100 * np.cos(theta), 100 * np.sin(theta)
    with pytest.raises(TrackError, match="open loop: the last point is 141.4 m from the first"):
        track_from_xy(x, y, name="arc")
    arc = track_from_xy(x, y, closed=False)
    assert not arc.closed and arc.length == pytest.approx(1.5 * np.pi * 100, rel=1e-3)
    interior = arc.curvature[20:-20]   # natural spline ends are not circular
    np.testing.assert_allclose(interior, 0.01, rtol=0.01)


def test_gap_tolerance():
    x, y = circle(100.0, 200)
    track_from_xy(x[:-3], y[:-3])                              # 12.6 m gap < 20 m default
    with pytest.raises(TrackError, match="open loop"):
        track_from_xy(x[:-3], y[:-3], gap_tolerance_m=5.0)


def test_bad_xy_input():
    x, y = circle(100.0, 50)
    with pytest.raises(TrackError, match="differ in length"):
        track_from_xy(x, y[:-1])
    x[7] = np.nan
    with pytest.raises(TrackError, match="point 8 is NaN"):
        track_from_xy(x, y)
    with pytest.raises(TrackError, match="at least 5 distinct points"):
        track_from_xy([0, 1, 1, 0], [0, 0, 1, 1])
    with pytest.raises(TrackError, match="ds must be > 0"):
        track_from_xy(*circle(100.0, 50), ds=0)


def test_tumftm_style_csv(tmp_path):
    x, y = circle(200.0, 250)
    lines = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"] + [f"{a:.4f},{b:.4f},5.0,5.0" for a, b in zip(x, y)]
    path = tmp_path / "Oval.csv"
    path.write_text("\n".join(lines) + "\n")
    track = load_track(path)
    assert track.name == "Oval" and track.x is not None
    np.testing.assert_allclose(track.curvature, 1 / 200, rtol=0.01)


# --------------------------------------------------------------------------- GPS


def latlon_circle(radius, n, lat0=35.37, lon0=138.93, turns=1.0):
    """A circle on the ellipsoid from the local meridian and prime-vertical radii."""
    theta = np.linspace(0, 2 * np.pi * turns, int(n * turns), endpoint=False)
    east, north = radius * np.cos(theta), radius * np.sin(theta)
    phi0 = math.radians(lat0)
    lat = lat0 + np.degrees(north / meridian_radius(phi0))
    lon = lon0 + np.degrees(east / (prime_vertical_radius(phi0) * math.cos(phi0)))
    return lat, lon


def test_local_tangent_plane_against_ellipsoid_radii():
    phi0 = math.radians(35.37)
    east, north = local_tangent_plane([35.37, 35.38, 35.37], [138.93, 138.93, 138.94])
    assert (east[0], north[0]) == (0.0, 0.0)
    assert north[1] == pytest.approx(meridian_radius(phi0) * math.radians(0.01), rel=1e-3)
    assert east[2] == pytest.approx(prime_vertical_radius(phi0) * math.cos(phi0) * math.radians(0.01), rel=1e-3)
    assert abs(east[1]) < 0.01 and abs(north[2]) < 0.5
    e, n = local_tangent_plane([35.38], [138.93], lat0=35.37, lon0=138.93)
    assert n[0] == pytest.approx(north[1]) and abs(e[0]) < 0.01


def test_local_tangent_plane_errors():
    with pytest.raises(TrackError, match="same, nonzero length"):
        local_tangent_plane([1, 2], [3])
    with pytest.raises(TrackError, match="within \\+-90"):
        local_tangent_plane([95.0], [3.0])
    with pytest.raises(TrackError, match="both lat0 and lon0"):
        local_tangent_plane([35.0], [138.0], lat0=35.0)


@pytest.mark.parametrize("radius", [60.0, 300.0])
def test_latlon_circle_radius(radius):
    lat, lon = latlon_circle(radius, 300)
    track = track_from_latlon(lat, lon)
    assert 1 / np.mean(track.curvature) == pytest.approx(radius, rel=0.01)
    np.testing.assert_allclose(track.curvature, 1 / radius, rtol=0.02)
    assert track.length == pytest.approx(2 * np.pi * radius, rel=0.01)


def test_latlon_lap_overlapping_its_start_and_altitude():
    # 1.03 laps: the last samples run past the start line, as a logged lap does.
    lat, lon = latlon_circle(200.0, 400, turns=1.03)
    theta = np.linspace(0, 2 * np.pi * 1.03, lat.size, endpoint=False)
    altitude = 600 + 5 * np.sin(theta) + 0.5 * theta / (2 * np.pi)   # hill plus a GPS drift
    track = track_from_latlon(lat, lon, altitude, name="gps")
    assert track.length == pytest.approx(2 * np.pi * 200, rel=0.01)
    np.testing.assert_allclose(track.curvature, 1 / 200, rtol=0.02)
    assert track.elevation is not None
    phase = track.s / 200
    np.testing.assert_allclose(track.elevation - track.elevation.mean(), 5 * np.sin(phase), atol=0.35)
    np.testing.assert_allclose(track.grade(), 5 / 200 * np.cos(phase), atol=0.004)


def test_latlon_gap_over_50_m_is_an_open_loop():
    lat, lon = latlon_circle(200.0, 400, turns=0.9)
    with pytest.raises(TrackError, match="open loop"):
        track_from_latlon(lat, lon)


@pytest.mark.skipif(not FUJI_LOG.exists(), reason="shared Fuji log not available")
def test_real_fuji_gps_lap():
    import pandas as pd
    log = pd.read_csv(FUJI_LOG, skiprows=14).iloc[2:].astype(float)
    lap = log[(log["Time"] >= 754.547) & (log["Time"] < 872.023)]
    track = track_from_latlon(lap["GPS Latitude"], lap["GPS Longitude"], lap["GPS Altitude"])
    assert 4450 < track.length < 4600                         # racing line of the 4.563 km course
    assert np.sum(track.curvature) * track.ds == pytest.approx(-2 * np.pi, abs=0.05)  # clockwise
    speed = lap["GPS Speed"].to_numpy() / 3.6
    distance = np.cumsum(speed) * 0.05
    logged = -lap["GPS LatAcc"].to_numpy() * 9.81 / np.maximum(speed, 10) ** 2   # AiM: right positive
    ours = np.interp(distance * track.length / distance[-1], track.s, track.curvature)
    assert np.corrcoef(ours, logged)[0, 1] > 0.95
    assert 30 < np.ptp(track.elevation) < 45 and np.abs(track.grade()).max() < 0.15


# --------------------------------------------------------------------------- Track and example


def test_track_grid_properties_and_resampling():
    track = track_from_xy(*circle(100.0, 300))
    coarse = track.resampled(5.0)
    assert coarse.length == pytest.approx(track.length) and coarse.ds == pytest.approx(5.0, rel=0.01)
    np.testing.assert_allclose(coarse.curvature, 0.01, rtol=0.01)
    np.testing.assert_array_equal(track.grade(), 0.0)
    with pytest.raises(ValueError):
        track.curvature[0] = 1.0      # read-only arrays: a Track cannot change under a solver
    ramp = Track("ramp", np.arange(11.0), np.zeros(11), elevation=0.05 * np.arange(11.0), closed=False)
    assert ramp.length == 10.0
    np.testing.assert_allclose(ramp.grade(), 0.05)
    np.testing.assert_allclose(ramp.heading(), 0.0)
    assert ramp.resampled(2.5).s[-1] == 10.0


def test_a_coarse_grid_keeps_the_curvature_in_the_middle_of_its_steps():
    # a corner whose curvature bends within a 5 m step (a Gaussian bump of 4 m width); its
    # exact values at the new step middles are the reference, not a mean of two points
    def bump(s):
        return 0.03 * np.exp(-(((s - 500.0 + 40.0 * np.sin(s / 90.0)) / 4.0) ** 2))

    s = np.arange(20_000) * 0.05
    fine = Track("bump", s, bump(s))
    coarse = fine.resampled(5.0)
    mid = coarse.s + 0.5 * coarse.ds
    np.testing.assert_allclose(coarse.curvature_mid, bump(mid), atol=2e-5)
    assert np.max(np.abs(0.5 * (coarse.curvature + np.roll(coarse.curvature, -1)) - bump(mid))) > 3e-3
    # cut again: still from what the fine track knew (its points and its middles)
    twice = coarse.resampled(10.0)
    np.testing.assert_allclose(twice.curvature_mid, bump(twice.s + 5.0), atol=1e-3)
    # a track built on its own grid has none (QSS takes the mean of the two points); an open
    # one cut coarser ends on its last point
    plain = Track("plain", np.arange(5.0), [0.0, 1.0, 3.0, 1.0, 0.0], closed=False)
    assert plain.curvature_mid is None
    assert plain.resampled(2.0).curvature_mid[-1] == 0.0
    with pytest.raises(TrackError, match="curvature_mid has 2 points"):
        Track("x", [0.0, 1.0, 2.0], [0, 0, 0], curvature_mid=[0, 0])


def test_track_rejects_bad_grids():
    with pytest.raises(TrackError, match="uniform grid"):
        Track("x", [0.0, 1.0, 3.0], [0, 0, 0])
    with pytest.raises(TrackError, match="curvature has 2 points"):
        Track("x", [0.0, 1.0, 2.0], [0, 0])
    with pytest.raises(TrackError, match="NaN"):
        Track("x", [0.0, 1.0, 2.0], [0, np.nan, 0])


def test_example_circuit_closes_and_has_the_corner_mix():
    rows = read_segments(EXAMPLE_TRACK)
    end, heading = integrate_segments(rows)
    assert heading == pytest.approx(2 * np.pi, abs=1e-3)          # turns once, anticlockwise
    assert abs(end) < 3.0                                          # and ends where it starts
    radii = [r for kind, _, r in rows if kind != "straight"]
    assert any(20 <= r <= 30 for r in radii) and any(60 <= r <= 120 for r in radii)
    assert any(200 <= r <= 400 for r in radii)
    assert max(length for kind, length, _ in rows if kind == "straight") > 900

    track = load_track(EXAMPLE_TRACK)
    assert 4000 < track.length < 5000 and track.length == pytest.approx(sum(r[1] for r in rows))
    assert 1 / np.abs(track.curvature).max() == pytest.approx(22.0, rel=0.01)
    # x, y follow the exact arcs and come back to the start.
    assert math.hypot(track.x[-1] - track.x[0], track.y[-1] - track.y[0]) == pytest.approx(track.ds, abs=0.1)
    heading = track.heading()
    assert heading[-1] - heading[0] == pytest.approx(2 * np.pi - track.ds / 300, abs=0.01)
