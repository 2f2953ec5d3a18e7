"""lapsim.reporting._html: self-contained HTML, PNG figures, the Fig. 7 style plots and the G-G envelope."""

from __future__ import annotations

import base64
import re

import numpy as np
import pandas as pd
import pytest

from lapsim.analysis import compare_lap
from lapsim.errors import LapsimError
from lapsim.logs import Lap
from lapsim.solvers.qss import solve_qss
from lapsim.reporting import (
    data_credit,
    figure_png,
    full_load_force,
    gg_envelope,
    gg_figure,
    html_report,
    new_figure,
    save_figure,
    speed_trace_figure,
    track_map_figure,
    write_compare_report,
)
from lapsim.model import Track

PNG = b"\x89PNG\r\n\x1a\n"
G0 = 9.80665
KMH = 3.6


@pytest.fixture(scope="module")
def setup(track, car):
    """(comparison, measured lap) of a +10 % drag car against the base car's lap as 'measured'."""
    base = solve_qss(track, car)
    slow = solve_qss(track, car.with_params(drag_coefficient=1.1 * car.drag_coefficient))
    tab = base.table
    data = pd.DataFrame({
        "time": np.append(tab["t"], base.lap_time), "distance": np.append(tab["s"], track.length),
        "speed": np.append(tab["v"], tab["v"].iloc[0]), "lat_acc": np.append(tab["a_y"], tab["a_y"].iloc[0]),
        "lon_acc": np.append(tab["a_x"], tab["a_x"].iloc[0])})
    lap = Lap(number=1, t_start=0.0, t_end=base.lap_time, lap_time=base.lap_time, data=data,
              source="synthetic.csv", warnings=["synthetic lap: no noise"])
    return compare_lap(lap, slow, track_length=track.length), lap


def _images(text: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)]


# ============================================================================ generic
def test_html_report_renders_every_content_kind():
    fig = new_figure(figsize=(3, 2))
    fig.add_subplot(1, 1, 1).plot([0, 1], [1, 0])
    text = html_report("Title <with> & marks", [
        ("A figure", fig),
        ("A mapping", {"alpha": 1.5, "beta <b>": "x & y", "list": [1.0, 2.0]}),
        ("A frame", pd.DataFrame({"c1": [1, 2], "c2": ["u", "v"]})),
        ("Raw HTML", "<p id='raw'>kept as is</p>"),
        ("Several", ["<i>one</i>", {"k": 2}]),
    ])
    assert text.startswith("<!DOCTYPE html>")
    assert "<title>Title &lt;with&gt; &amp; marks</title>" in text
    for heading in ("A figure", "A mapping", "A frame", "Raw HTML", "Several"):
        assert f"<h2>{heading}</h2>" in text
    images = _images(text)
    assert len(images) == 1 and images[0].startswith(PNG)
    assert "beta &lt;b&gt;" in text and "x &amp; y" in text and "1.5" in text
    assert "<p id='raw'>kept as is</p>" in text and "<i>one</i>" in text
    # self-contained: nothing fetched from anywhere
    assert not re.search(r"<(link|script)\b", text) and "http" not in text
    with pytest.raises(LapsimError, match="cannot show"):
        html_report("t", [("bad", object())])


def test_save_figure_writes_a_png_atomically(tmp_path):
    fig = new_figure(figsize=(3, 2))
    fig.add_subplot(1, 1, 1).plot([0, 1], [0, 1])
    path = save_figure(fig, tmp_path / "sub" / "f.png")
    assert path.read_bytes().startswith(PNG)
    assert path.read_bytes() == figure_png(fig)
    assert [p.name for p in path.parent.iterdir()] == ["f.png"]  # no temporary file left


# ============================================================================ figures
def test_speed_trace_figure_plots_the_residual(setup):
    cmp, _ = setup
    fig = speed_trace_figure(cmp)
    top, bottom = fig.axes[:2]
    a = cmp.aligned
    lines = {tuple(np.round(line.get_ydata()[:5], 9)): line for line in top.get_lines()}
    assert tuple(np.round(a["speed_measured"].to_numpy()[:5] * KMH, 9)) in lines
    assert tuple(np.round(a["speed_simulated"].to_numpy()[:5] * KMH, 9)) in lines
    residual = [ln for ln in bottom.get_lines() if len(ln.get_ydata()) == len(a)]
    assert len(residual) == 1
    assert np.allclose(residual[0].get_ydata(), (a["speed_simulated"] - a["speed_measured"]) * KMH)
    # markers: braking points (v) and apexes (^) on both traces
    markers = [ln for ln in top.get_lines() if ln.get_marker() in ("v", "^") and len(ln.get_xdata())]
    assert len(markers) == 4
    assert figure_png(fig).startswith(PNG)


def test_track_map_from_track_xy_and_without_positions(setup, track):
    cmp, _ = setup
    fig = track_map_figure(cmp, track)
    collections = fig.axes[0].collections
    assert collections, "the path is a LineCollection"
    arr = collections[0].get_array()
    assert len(arr) == len(cmp.aligned) - 1
    assert arr.min() < 0  # the slower car shows negative residuals
    assert collections[0].norm.vcenter == 0.0 and collections[0].norm.vmin == -collections[0].norm.vmax
    bare = Track(name="no xy", s=track.s, curvature=track.curvature)
    with pytest.raises(LapsimError, match="no positions"):
        track_map_figure(cmp, bare)


def test_full_load_force_by_hand(car):
    # the gears the driver uses: below top up to shift_rpm (under the limiter band), top to the limit
    ratios = np.asarray(car.gear_ratios) * car.final_drive_ratio
    for v in (5.0, 20.0, 45.0):
        best = 0.0
        for k, ratio in enumerate(ratios):
            w = v * ratio / car.wheel_radius
            if w <= (car.rev_limit if k == len(ratios) - 1 else car.shift_speed):
                best = max(best, car.driveline_efficiency * float(car.engine_torque(w)) * ratio / car.wheel_radius)
        assert full_load_force(car, v) == pytest.approx(best, rel=1e-12)
    top_gear = car.gear_ratios[-1] * car.final_drive_ratio
    assert full_load_force(car, 1.01 * car.rev_limit * car.wheel_radius / top_gear) == 0.0


def test_gg_envelope_points(car):
    m, g, mu = car.mass, car.gravity, car.friction_coefficient
    v = 30.0
    ay, top, bottom = gg_envelope(car, v, n=201)
    fz = m * g  # no downforce on the touring car
    fres = 0.5 * car.air_density * car.drag_coefficient * car.frontal_area * v * v \
        + (car.rolling_resistance_u0 + car.rolling_resistance_u1 * v * v) * fz
    assert ay[0] == pytest.approx(-mu * g / G0) and ay[-1] == pytest.approx(mu * g / G0)
    mid = 100  # a_y = 0
    assert top[mid] == pytest.approx((min(full_load_force(car, v), mu * fz) - fres) / m / G0)
    assert bottom[mid] == pytest.approx(-(min(mu * fz, car.max_brake_force) + fres) / m / G0)
    # at the lateral limit only the resistances remain
    assert top[-1] == pytest.approx(-fres / m / G0) and bottom[-1] == pytest.approx(-fres / m / G0)
    # downforce widens the circle with speed
    aero = car.with_params(effects={"downforce": {"cl_a_m2": 1.0}})
    assert gg_envelope(aero, v)[0][-1] == pytest.approx(mu * (m * g + 0.5 * car.air_density * v * v) / m / G0)


def test_gg_figure_needs_the_acceleration_channels(setup, car):
    _, lap = setup
    fig = gg_figure(lap, car)
    assert fig.axes[0].collections  # the scatter of measured points
    no_acc = Lap(number=1, t_start=0, t_end=1, lap_time=1, data=lap.data.drop(columns=["lat_acc"]))
    with pytest.raises(LapsimError, match="lat_acc"):
        gg_figure(no_acc, car)


# ============================================================================ compare report
@pytest.mark.slow
def test_write_compare_report(tmp_path, setup, track, car):
    cmp, lap = setup
    path = write_compare_report(tmp_path / "r.html", cmp, lap, track, car, credit="Data: CC0 test credit",
                                parameters={"method": "qss", "ds [m]": 1.0})
    text = path.read_text()
    images = _images(text)
    assert len(images) == 3 and all(i.startswith(PNG) for i in images)
    for key in ("lap_time_error_pct", "speed_rmse_kmh", "sector_deltas_s", "distance_scale"):
        assert f"<code>{key}</code>" in text
    assert f"{cmp.metrics['lap_time_error_pct']:+.2f} %" in text
    assert "Data: CC0 test credit" in text and "synthetic.csv" in text
    assert "synthetic lap: no noise" in text  # the lap's data notes
    assert "Run parameters" in text and "Vehicle" in text and car.name in text
    assert not re.search(r"<(link|script)\b", text) and "http" not in text
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]


def test_data_credit_from_source_md(tmp_path):
    (tmp_path / "SOURCE.md").write_text(
        "# A lap\n\n- **File:** `lap.csv`, from the repository someone/thing.\n"
        "- **Licence:** MIT, the licence of that\n  repository.\n- **Car:** a car.\n")
    credit = data_credit(tmp_path / "lap.csv")
    assert credit == "A lap. lap.csv, from the repository someone/thing. Licence: MIT, the licence of that repository."
    assert data_credit(tmp_path / "elsewhere" / "x.csv") is None
