"""Reports: matplotlib figures (Agg, no pyplot) and one self-contained HTML file.

Generic part (for every later report: estimation, diagnosis...)
---------------------------------------------------------------
* :func:`html_report` ``(title, sections)`` -> HTML text.  ``sections`` is a list of
  ``(heading, content)``; content is a matplotlib Figure (embedded as a base64 PNG), a
  ``Mapping`` (a two-column key/value table), a pandas DataFrame (a table), a ``str`` (inserted
  as HTML, as it is: escape text with :func:`html.escape`), or a list/tuple of these.
  Nothing is linked: the file opens anywhere, offline.
* :func:`write_html` writes it atomically (``lapsim._io.atomic_write_text``);
  :func:`save_figure` writes a PNG atomically; :func:`figure_png` gives the PNG bytes.

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas, so the process-wide
pyplot backend is never touched and nothing opens a window.

Simulation against measurement (paper Fig. 7 style)
---------------------------------------------------
* :func:`speed_trace_figure`: speed vs distance, simulated and measured, residual panel
  underneath (simulated - measured), braking points and apexes (:func:`lapsim.analysis._compare.
  braking_points_and_apexes`) marked on both traces, sector boundaries dotted.
* :func:`track_map_figure`: the lap's path (GPS of the log projected on the tangent plane, else
  the track's x, y) coloured by the speed residual with a diverging colormap centred on 0.
* :func:`gg_figure`: the logged lat_acc / lon_acc [g] against the model's envelope
  (:func:`gg_envelope`: friction circle ``mu F_z`` with downforce, the full-load traction
  limit of the best gear and the braking side with ``max_brake_force``, resistances included)
  at a few speeds; points and curves coloured by speed band.
* :func:`compare_report_html` / :func:`write_compare_report`: all of it, the metrics table, the
  data source / credit line, the vehicle and the run parameters.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from importlib.metadata import version
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import TwoSlopeNorm
from matplotlib.figure import Figure

from lapsim._io import atomic_write_bytes, atomic_write_text
from lapsim.errors import LapsimError
from lapsim.units import G0, KMH, RPM
from lapsim.model import full_load_force  # noqa: F401  (the G-G envelope's traction side; re-exported)
from lapsim.model import local_tangent_plane

DPI = 110

MEASURED_COLOR = "black"
SIMULATED_COLOR = "tab:red"

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto;
       max-width: 1200px; color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.6em; border-bottom: 2px solid #444; padding-bottom: .2em; }
h2 { font-size: 1.25em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: .5em 0; font-size: .92em; }
th, td { border: 1px solid #ccc; padding: .2em .6em; text-align: left; vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
img { max-width: 100%; height: auto; display: block; margin: .5em 0; }
p.note { color: #555; font-size: .92em; }
"""


# ============================================================================ generic output
def new_figure(figsize=(10, 6), **kwargs):
    """A matplotlib Figure with the Agg canvas attached (no pyplot)."""
    fig = Figure(figsize=figsize, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig, *, dpi: int = DPI) -> bytes:
    """PNG bytes of a matplotlib figure (rendered with Agg)."""
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def save_figure(fig, path: str | os.PathLike, *, dpi: int = DPI) -> Path:
    """Write ``fig`` as a PNG file, atomically; returns the path."""
    return atomic_write_bytes(path, figure_png(fig, dpi=dpi))


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return html.escape(str(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return html.escape(str(v))
        return f"{v:.6g}"
    if isinstance(value, (list, tuple, np.ndarray)):
        return ", ".join(_fmt(v) for v in value)
    return html.escape(str(value))


def mapping_table(data: Mapping, *, headers: Sequence[str] = ("key", "value")) -> str:
    """Two-column HTML table of a mapping (numbers formatted, text escaped)."""
    rows = []
    for key, value in data.items():
        cls = ' class="num"' if isinstance(value, (int, float, np.number)) and not isinstance(value, bool) else ""
        rows.append(f"<tr><th>{html.escape(str(key))}</th><td{cls}>{_fmt(value)}</td></tr>")
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def dataframe_table(df: pd.DataFrame) -> str:
    """HTML table of a DataFrame (numbers formatted, text escaped)."""
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = []
    for _, row in df.iterrows():
        cells = []
        for value in row:
            cls = ' class="num"' if isinstance(value, (int, float, np.number)) and not isinstance(value, bool) else ""
            cells.append(f"<td{cls}>{_fmt(value)}</td>")
        body.append(f"<tr>{''.join(cells)}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _render(content: Any, heading: str) -> str:
    if content is None:
        return ""
    if isinstance(content, str):
        return content
    if isinstance(content, Figure):
        data = base64.b64encode(figure_png(content)).decode("ascii")
        return f'<img alt="{html.escape(heading)}" src="data:image/png;base64,{data}">'
    if isinstance(content, pd.DataFrame):
        return dataframe_table(content)
    if isinstance(content, Mapping):
        return mapping_table(content)
    if isinstance(content, (list, tuple)):
        return "\n".join(_render(c, heading) for c in content)
    raise LapsimError(f"report: section {heading!r}: cannot show a {type(content).__name__}")


def html_report(title: str, sections: Iterable[tuple[str, Any]], *, intro: str | None = None) -> str:
    """One self-contained HTML page: ``title``, optional ``intro`` (HTML), then the sections."""
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    if intro:
        parts.append(intro)
    for heading, content in sections:
        parts.append(f"<section><h2>{html.escape(str(heading))}</h2>")
        parts.append(_render(content, str(heading)))
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_html(path: str | os.PathLike, text: str) -> Path:
    """Write an HTML page atomically; returns the path."""
    return atomic_write_text(path, text)


# ============================================================================ figures
def _markers(distance, speed):
    from lapsim.analysis import braking_points_and_apexes  # here: lapsim.analysis imports lapsim.reporting
    return braking_points_and_apexes(np.asarray(distance), np.asarray(speed))


def speed_trace_figure(comparison, *, title: str | None = None, markers: bool = True):
    """Paper Fig. 7 (b): speed vs distance, simulated and measured, residual panel underneath."""
    a = comparison.aligned
    m = comparison.metrics
    x = a["distance"].to_numpy()
    vm = a["speed_measured"].to_numpy() * KMH
    vs = a["speed_simulated"].to_numpy() * KMH
    res = vs - vm
    fig = new_figure(figsize=(11, 6.5))
    gs = fig.add_gridspec(2, 1, height_ratios=[3, 1], hspace=0.06)
    ax = fig.add_subplot(gs[0])
    axr = fig.add_subplot(gs[1], sharex=ax)
    ax.plot(x, vm, color=MEASURED_COLOR, lw=1.3, label=f"measured  {m['lap_time_measured_s']:.3f} s")
    ax.plot(x, vs, color=SIMULATED_COLOR, lw=1.3,
            label=f"simulated ({comparison.method or 'model'})  {m['lap_time_simulated_s']:.3f} s")
    if markers:
        for v, color, fill in ((vm, MEASURED_COLOR, MEASURED_COLOR), (vs, SIMULATED_COLOR, "none")):
            braking, apexes = _markers(x, v)
            ax.plot(x[braking], v[braking], "v", ms=7, mec=color, mfc=fill, ls="none")
            ax.plot(x[apexes], v[apexes], "^", ms=7, mec=color, mfc=fill, ls="none")
        ax.plot([], [], "v", color="grey", ls="none", label="braking point (filled: measured)")
        ax.plot([], [], "^", color="grey", ls="none", label="apex (minimum speed)")
    for b in m.get("sector_boundaries_m", [])[1:-1]:
        ax.axvline(b, color="grey", ls=":", lw=0.8)
        axr.axvline(b, color="grey", ls=":", lw=0.8)
    bounds = m.get("sector_boundaries_m")
    deltas = m.get("sector_deltas_s")
    if bounds and deltas and len(bounds) == len(deltas) + 1:
        for k, dlt in enumerate(deltas):
            ax.text(0.5 * (bounds[k] + bounds[k + 1]), 0.02, f"sector {k + 1}: {dlt:+.2f} s",
                    transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=8, color="0.3",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))
    ax.set_ylabel("speed [km/h]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title or (f"Speed vs distance: lap time error {m['lap_time_error_pct']:+.2f} %, "
                           f"speed RMSE {m['speed_rmse_kmh']:.2f} km/h (time-weighted)"), fontsize=11, y=0.97)
    ax.tick_params(labelbottom=False)
    axr.axhline(0.0, color="black", lw=0.8)
    axr.plot(x, res, color="tab:blue", lw=1.0)
    axr.fill_between(x, res, 0.0, color="tab:blue", alpha=0.15, lw=0)
    axr.set_ylabel("sim - meas\n[km/h]")
    axr.set_xlabel("distance [m]")
    axr.grid(True, alpha=0.3)
    axr.set_xlim(x[0], x[-1])
    return fig


def _path_xy(comparison, track=None):
    """x, y [m] of every aligned point, and a label of where they came from (None if no positions)."""
    a = comparison.aligned
    if "latitude" in a and "longitude" in a:
        lat, lon = a["latitude"].to_numpy(), a["longitude"].to_numpy()
        if np.isfinite(lat).all() and np.isfinite(lon).all():
            x, y = local_tangent_plane(lat, lon)
            return np.asarray(x), np.asarray(y), "logged GPS (tangent plane)"
    if track is not None and getattr(track, "x", None) is not None and getattr(track, "y", None) is not None:
        scale = float(comparison.metrics.get("distance_scale", 1.0))
        s = a["distance"].to_numpy() / scale
        ts = np.asarray(track.s, float)
        tx, ty = np.asarray(track.x, float), np.asarray(track.y, float)
        if getattr(track, "closed", True):
            ts = np.append(ts, track.length)
            tx, ty = np.append(tx, tx[0]), np.append(ty, ty[0])
        return np.interp(s, ts, tx), np.interp(s, ts, ty), f"track {getattr(track, 'name', '')!s} x, y".strip()
    return None


def track_map_figure(comparison, track=None, *, markers: bool = True):
    """Paper Fig. 7 (a): the path coloured by the speed residual (simulated - measured, km/h)."""
    got = _path_xy(comparison, track)
    if got is None:
        raise LapsimError("report: no positions for a track map (no GPS in the log and no track x, y)")
    x, y, where = got
    a = comparison.aligned
    res = a["speed_error"].to_numpy() * KMH
    seg_res = 0.5 * (res[1:] + res[:-1])
    lim = float(np.nanpercentile(np.abs(res), 99)) if np.isfinite(res).any() else 1.0
    lim = max(lim, 0.5)
    fig = new_figure(figsize=(8.5, 7.5))
    ax = fig.add_subplot(1, 1, 1)
    pts = np.column_stack([x, y])
    segs = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(segs, cmap="RdBu_r", norm=TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim),
                        linewidths=4.0, capstyle="round")
    lc.set_array(seg_res)
    ax.add_collection(lc)
    ax.plot(x, y, color="0.6", lw=0.4, zorder=0)
    if markers:
        d = a["distance"].to_numpy()
        braking, apexes = _markers(d, a["speed_measured"].to_numpy())
        ax.plot(x[braking], y[braking], "v", ms=7, mfc="white", mec="black", ls="none",
                label="braking point (measured)")
        ax.plot(x[apexes], y[apexes], "^", ms=7, mfc="black", mec="black", ls="none", label="apex (measured)")
        for k in apexes:
            ax.annotate(f"{d[k]:.0f}", (x[k], y[k]), textcoords="offset points", xytext=(5, 5), fontsize=7)
    ax.plot(x[0], y[0], "s", ms=9, mfc="gold", mec="black", ls="none", label="start/finish")
    if len(x) > 3:
        k = min(len(x) - 1, max(3, len(x) // 100))
        ax.annotate("", xy=(x[k], y[k]), xytext=(x[0], y[0]),
                    arrowprops=dict(arrowstyle="->", color="black", lw=1.2))
    cb = fig.colorbar(lc, ax=ax, shrink=0.8)
    cb.set_label("simulated - measured speed [km/h]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("east [m]" if where.startswith("logged") else "x [m]")
    ax.set_ylabel("north [m]" if where.startswith("logged") else "y [m]")
    ax.set_title(f"Speed residual along the lap (red: simulation faster); positions: {where}", fontsize=10)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    ax.grid(True, alpha=0.2)
    return fig


def gg_envelope(vehicle, speed: float, n: int = 181) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's G-G envelope at ``speed`` [m/s]: (a_y, a_x_max, a_x_min), all in g.

    Friction circle ``F_x^2 + F_y^2 <= (mu F_z)^2`` with ``F_z = m g + 1/2 rho ClA v^2``; the
    acceleration side is also limited by the full-load force (``lapsim.model._powertrain.full_load_force``), the
    braking side by ``max_brake_force``; drag and rolling resistance ``(u0 + u1 v^2) F_z`` pull
    both sides back (they help braking), as in paper Fig. 1.
    """
    m, g = vehicle.mass, vehicle.gravity
    v = float(speed)
    cla = float(dict(vehicle.effects).get("downforce", {}).get("cl_a_m2", 0.0))
    fz = m * g + 0.5 * vehicle.air_density * cla * v * v
    fmax = vehicle.friction_coefficient * fz
    fres = (0.5 * vehicle.air_density * vehicle.drag_coefficient * vehicle.frontal_area * v * v
            + (vehicle.rolling_resistance_u0 + vehicle.rolling_resistance_u1 * v * v) * fz)
    fy = np.linspace(-fmax, fmax, n)
    grip_x = np.sqrt(np.maximum(fmax * fmax - fy * fy, 0.0))
    fe = float(full_load_force(vehicle, v))
    ax_max = (np.minimum(fe, grip_x) - fres) / m
    ax_min = -(np.minimum(grip_x, vehicle.max_brake_force) + fres) / m
    return fy / m / G0, ax_max / G0, ax_min / G0


def gg_figure(lap, vehicle, *, bands: int = 4):
    """Measured lat_acc / lon_acc [g] by speed band against :func:`gg_envelope` at each band's centre."""
    data = lap.data
    missing = [c for c in ("lat_acc", "lon_acc", "speed") if c not in data]
    if missing:
        raise LapsimError(f"report: the lap has no {', '.join(missing)} channel for a G-G diagram")
    ay = data["lat_acc"].to_numpy(float) / G0
    ax_ = data["lon_acc"].to_numpy(float) / G0
    v = data["speed"].to_numpy(float)
    ok = np.isfinite(ay) & np.isfinite(ax_) & np.isfinite(v)
    if ok.sum() < 3:
        raise LapsimError("report: too few valid lat_acc / lon_acc samples for a G-G diagram")
    ay, ax_, v = ay[ok], ax_[ok], v[ok]
    cmap = colormaps["viridis"]
    lo, hi = float(v.min()), float(v.max())
    edges = np.linspace(lo, hi, bands + 1) if hi > lo else np.array([lo, lo + 1.0])
    fig = new_figure(figsize=(8.5, 7.5))
    axes = fig.add_subplot(1, 1, 1)
    mu_g = vehicle.friction_coefficient * vehicle.gravity / G0
    t = np.linspace(0, 2 * np.pi, 361)
    axes.plot(mu_g * np.cos(t), mu_g * np.sin(t), color="0.5", ls="--", lw=1.0,
              label=f"friction circle mu g ({vehicle.friction_coefficient:g} g at rest)")
    nb = len(edges) - 1
    for k in range(nb):
        inside = (v >= edges[k]) & ((v < edges[k + 1]) if k < nb - 1 else (v <= edges[k + 1]))
        color = cmap(0.1 + 0.8 * k / max(1, nb - 1))
        label = f"{edges[k] * KMH:.0f}-{edges[k + 1] * KMH:.0f} km/h"
        axes.scatter(ay[inside], ax_[inside], s=5, color=color, alpha=0.45, lw=0)
        yy, top, bottom = gg_envelope(vehicle, 0.5 * (edges[k] + edges[k + 1]))
        axes.plot(np.concatenate([yy, yy[::-1], yy[:1]]), np.concatenate([top, bottom[::-1], top[:1]]),
                  color=color, lw=1.6, label=f"{label}: data and model at {0.5 * (edges[k] + edges[k + 1]) * KMH:.0f}")
    axes.axhline(0, color="black", lw=0.6)
    axes.axvline(0, color="black", lw=0.6)
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("lateral acceleration [g] (left positive)")
    axes.set_ylabel("longitudinal acceleration [g]")
    axes.set_title(f"G-G: logged points against the model envelope ({vehicle.name})", fontsize=10)
    axes.legend(loc="lower left", fontsize=7, framealpha=0.9)
    axes.grid(True, alpha=0.3)
    return fig


# ============================================================================ compare report
_METRIC_LABELS = {
    "lap_time_measured_s": "lap time measured [s]",
    "lap_time_simulated_s": "lap time simulated [s]",
    "lap_time_error_pct": "lap time error (sim - meas) [%]",
    "speed_rmse_kmh": "speed RMSE, time-step weighted [km/h]",
    "speed_rmse_unweighted_kmh": "speed RMSE, per metre [km/h]",
    "max_speed_error_kmh": "largest speed error, sim faster [km/h]",
    "max_speed_error_at_m": "... at distance [m]",
    "min_speed_error_kmh": "largest speed error, sim slower [km/h]",
    "min_speed_error_at_m": "... at distance [m]",
    "top_speed_measured_kmh": "top speed measured [km/h]",
    "top_speed_simulated_kmh": "top speed simulated [km/h]",
    "sector_deltas_s": "sector deltas sim - meas [s]",
    "sector_boundaries_m": "sector boundaries [m]",
    "distance_scale": "distance scale (measured / track length)",
    "lap_length_measured_m": "lap length measured [m]",
    "lap_length_simulated_m": "lap length simulated [m]",
    "method": "method",
}


def metrics_table(metrics: Mapping) -> str:
    """HTML table of compare metrics: description, JSON key, value."""
    rows = []
    for key, value in metrics.items():
        label = _METRIC_LABELS.get(key, key)
        cls = ' class="num"' if isinstance(value, (int, float, np.number)) and not isinstance(value, bool) else ""
        rows.append(f"<tr><td>{html.escape(label)}</td><td><code>{html.escape(key)}</code></td>"
                    f"<td{cls}>{_fmt(value)}</td></tr>")
    return ("<table><thead><tr><th>metric</th><th>JSON key</th><th>value</th></tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def vehicle_table(vehicle) -> dict:
    """The vehicle's scalar parameters, with units, for a report table."""
    out = {
        "name": vehicle.name, "mass [kg]": vehicle.mass, "drive": vehicle.drive,
        "drag coefficient": vehicle.drag_coefficient, "frontal area [m^2]": vehicle.frontal_area,
        "air density [kg/m^3]": vehicle.air_density, "friction coefficient mu": vehicle.friction_coefficient,
        "rolling radius [m]": vehicle.wheel_radius, "rolling resistance u0": vehicle.rolling_resistance_u0,
        "rolling resistance u1 [s^2/m^2]": vehicle.rolling_resistance_u1,
        "driveline efficiency": vehicle.driveline_efficiency, "final drive": vehicle.final_drive_ratio,
        "gear ratios": list(vehicle.gear_ratios),
        "peak torque [N m]": max(vehicle.engine_torque_table),
        "rev limit [rpm]": vehicle.rev_limit / RPM,
        "max brake force [N]": vehicle.max_brake_force,
    }
    for effect, params in dict(vehicle.effects).items():
        for key, value in dict(params).items():
            out[f"effect {effect}.{key}"] = value
    return out


def compare_report_html(comparison, lap, track=None, vehicle=None, *, title: str | None = None,
                        source: str | None = None, credit: str | None = None,
                        parameters: Mapping | None = None, notes: Sequence[str] = (),
                        extra_sections: Sequence[tuple[str, Any]] = ()) -> str:
    """The simulation-against-measurement report as HTML text (see :func:`write_compare_report`)."""
    m = comparison.metrics
    name = vehicle.name if vehicle is not None else "model"
    title = title or f"lapsim: {name} against lap {getattr(lap, 'number', '?')} of {Path(str(lap.source)).name}"
    intro = [f"<p><b>Lap time</b> measured {m['lap_time_measured_s']:.3f} s, simulated "
             f"{m['lap_time_simulated_s']:.3f} s ({comparison.method}): error "
             f"<b>{m['lap_time_error_pct']:+.2f} %</b> (positive: simulation slower). "
             f"Speed RMSE <b>{m['speed_rmse_kmh']:.2f} km/h</b> weighted by the time-step distribution "
             f"(each metre weighted by the time spent there, dt = ds / v_measured), "
             f"{m['speed_rmse_unweighted_kmh']:.2f} km/h per metre.</p>"]
    src = source or str(lap.source)
    intro.append(f"<p class=\"note\"><b>Data:</b> {html.escape(src)}"
                 + (f". {html.escape(credit)}" if credit else "") + "</p>")
    sections: list[tuple[str, Any]] = [("Metrics", metrics_table(m))]
    sections.append(("Speed against distance (Fig. 7 style)", [
        speed_trace_figure(comparison),
        "<p class=\"note\">Residual = simulated - measured. Filled markers: the measured trace, hollow: the "
        "simulated one; down triangles are braking points (a speed maximum followed by a drop of more than "
        "8 km/h), up triangles apexes (speed minima). Dotted lines: sector boundaries with the sector "
        "deltas (sim - meas).</p>"]))
    try:
        sections.append(("Track map: speed residual", track_map_figure(comparison, track)))
    except LapsimError as err:
        sections.append(("Track map: speed residual", f"<p class=\"note\">{html.escape(str(err))}</p>"))
    if vehicle is not None:
        try:
            sections.append(("G-G diagram: measured against the model envelope", [
                gg_figure(lap, vehicle),
                "<p class=\"note\">Dashed: the friction circle mu g. Solid, per speed band: the model's "
                "envelope at the band's centre speed (grip with downforce, full-load traction of the best gear "
                "and brake force limit, less drag and rolling resistance). Points outside the envelope are grip "
                "or power the model does not have.</p>"]))
        except LapsimError as err:
            sections.append(("G-G diagram", f"<p class=\"note\">{html.escape(str(err))}</p>"))
    sections.extend(extra_sections)
    if vehicle is not None:
        sections.append(("Vehicle", vehicle_table(vehicle)))
    run = dict(parameters or {})
    if track is not None:
        run.setdefault("track", getattr(track, "name", ""))
        run.setdefault("track length [m]", float(track.length))
        run.setdefault("track grid step [m]", float(track.ds))
    run.setdefault("lap", getattr(lap, "number", "?"))
    try:
        run.setdefault("lapsim version", version("lapsim"))
    except Exception:  # noqa: BLE001 - not installed as a distribution: leave it out
        pass
    sections.append(("Run parameters", run))
    all_notes = list(notes) + list(getattr(lap, "warnings", []) or [])
    if all_notes:
        sections.append(("Data notes", notes_list(all_notes)))
    return html_report(title, sections, intro="\n".join(intro))


def notes_list(notes: Sequence[str]) -> str:
    """The "Data notes" section of a report: every repair and warning said on stderr, unique,
    in the order said, as an HTML list."""
    unique = list(dict.fromkeys(str(n) for n in notes))
    return "<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in unique) + "</ul>"


def write_compare_report(path: str | os.PathLike, comparison, lap, track=None, vehicle=None, **options) -> Path:
    """Write the simulation-against-measurement report: one HTML file, figures embedded.

    Sections: metrics table, speed trace with residuals, residual track map, G-G diagram (when
    the vehicle is given), vehicle, run parameters, data notes.  ``options``: ``title``,
    ``source`` (data source line), ``credit`` (licence / credit text), ``parameters`` (run
    parameters, a mapping), ``notes`` (list of strings), ``extra_sections``.
    """
    return write_html(path, compare_report_html(comparison, lap, track, vehicle, **options))


def data_credit(log_path: str | os.PathLike) -> str | None:
    """The credit line of a data file from the ``SOURCE.md`` beside it, or None.

    Takes the first heading and the ``**File:**`` (or ``Files``) and ``**Licence:**`` (or
    ``License``) bullets, markdown removed, as one line.
    """
    source_md = Path(log_path).resolve().parent / "SOURCE.md"
    try:
        text = source_md.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    heading = ""
    bullets: dict[str, str] = {}
    current = None
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("# ") and not heading:
            heading = stripped[2:].strip()
            current = None
            continue
        if stripped.startswith("- "):
            current = None
            for key in ("File", "Files", "Licence", "License"):
                tag = f"**{key}:**"
                if stripped[2:].startswith(tag):
                    current = key
                    bullets[key] = stripped[2 + len(tag):].strip()
            continue
        if current and stripped and not stripped.startswith("#"):
            bullets[current] += " " + stripped
        else:
            current = None
    licence = bullets.get("Licence") or bullets.get("License")
    if not (heading or licence):
        return None
    parts = [heading] if heading else []
    files = bullets.get("File") or bullets.get("Files")
    if files:
        parts.append(files)
    if licence:
        parts.append("Licence: " + licence)
    line = " ".join(p.rstrip(".") + "." for p in parts)
    return " ".join(line.replace("**", "").replace("`", "").split())
