"""Text table, JSON document and HTML report of the textbook examples."""

from __future__ import annotations

import html
import json
import math
from typing import Sequence

import numpy as np

from ..reporting import html_report, new_figure
from ._examples import ExampleResult


def _number(value: float) -> str:
    return "-" if value is None else f"{value:.5g}"


def summary_lines(results: Sequence[ExampleResult]) -> list[str]:
    """One line per figure: computed, the book's, the difference, the unit."""
    width = max(len(label) for r in results for label, *_ in r.rows)
    lines = [f"{'figure':<{width}}  {'lapsim':>11}  {'book/ref':>11}  {'diff':>8}  unit"]
    for result in results:
        for label, computed, printed, unit in result.rows:
            diff = "" if printed in (None, 0) else f"{100 * (computed - printed) / printed:+.2f}%"
            lines.append(f"{label:<{width}}  {_number(computed):>11}  {_number(printed):>11}  {diff:>8}  {unit}")
    return lines


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def results_json(results: Sequence[ExampleResult]) -> str:
    """The figures of every example by key (ex4_1, ex4_3, ex4_5, ex4_6, ex4_8, ex4_9, ex3_2)."""
    return json.dumps({r.key: _jsonable(r.figures) for r in results}, indent=2) + "\n"


# --------------------------------------------------------------------------- figures
def braking_figure(result: ExampleResult):
    """Ex. 4.3 / Problem 2: speed and distance against time (the book's Fig. 4.7 is the speed)."""
    fig = new_figure(figsize=(10, 4))
    speed, distance = fig.subplots(1, 2)
    for label, table in result.series.items():
        speed.plot(table["time"], table["speed"], label=label)
        distance.plot(table["time"], table["distance"], label=label)
    speed.set(xlabel="time (s)", ylabel="u (m/s)", title="Vehicle forward speed (Fig. 4.7)")
    distance.set(xlabel="time (s)", ylabel="distance (m)", title="Distance since the brakes were applied")
    for ax in (speed, distance):
        ax.grid(True)
        ax.legend()
    fig.tight_layout()
    return fig


def handling_figure(result: ExampleResult):
    """Ex. 4.6: the panels of Figs. 4.13-4.14, the two models overlaid."""
    table = result.series["sine steer"]
    fig = new_figure(figsize=(10, 7))
    axes = fig.subplots(2, 2).ravel()
    t = table["time"]
    axes[0].plot(t, table["lateral_velocity_2dof"], label="2 DOF")
    axes[0].plot(t, table["lateral_velocity_3dof"], label="3 DOF")
    axes[0].set(ylabel="lateral speed (m/s)")
    axes[1].plot(t, np.degrees(table["yaw_rate_2dof"]), label="2 DOF")
    axes[1].plot(t, np.degrees(table["yaw_rate_3dof"]), label="3 DOF")
    axes[1].set(ylabel="yaw rate (deg/s)")
    axes[2].plot(t, table["lateral_acceleration_2dof"], label="2 DOF")
    axes[2].plot(t, table["lateral_acceleration_3dof"], label="3 DOF")
    axes[2].set(ylabel="lateral acceleration (m/s2)")
    axes[3].plot(t, np.degrees(table["steering"]), color="black", label="steer")
    axes[3].plot(t, np.degrees(table["roll_angle"]), label="roll angle, 3 DOF")
    axes[3].set(ylabel="angle (deg)")
    for ax in axes:
        ax.set(xlabel="time (s)")
        ax.grid(True)
        ax.legend()
    fig.tight_layout()
    return fig


def quarter_car_figure(result: ExampleResult, cost: ExampleResult | None = None):
    """Ex. 4.8's frequency responses to the road velocity and, if given, Ex. 4.9's cost curve."""
    bode = result.series["frequency response"]
    fig = new_figure(figsize=(10, 4))
    response, trade_off = fig.subplots(1, 2)
    for name in ("tyre_deflection", "suspension_stroke", "sprung_acceleration"):
        response.loglog(bode["frequency_hz"], bode[name], label=name.replace("_", " "))
    for f in result.figures["tire_deflection_peaks_hz"]:
        response.axvline(f, color="grey", lw=0.8, ls=":")
    response.set(xlabel="frequency (Hz)", ylabel="|response| per unit road velocity",
                 title="Ex. 4.8: quarter car, FMU linearisation")
    response.grid(True, which="both", lw=0.3)
    response.legend()
    if cost is not None:
        curve = cost.series["cost"]
        trade_off.plot(curve["w2_hz"], curve["J"], "o-", color="tab:red")
        trade_off.plot([cost.figures["optimal_w2_hz"]], [cost.figures["cost_min"]], "k*", ms=12)
        trade_off.set(xlabel="w2 (Hz)", ylabel="cost function J", title="Ex. 4.9: suspension trade-off")
        trade_off.grid(True)
    else:
        trade_off.set_visible(False)
    fig.tight_layout()
    return fig


def engine_figure(result: ExampleResult):
    """Ex. 3.2: manifold pressure and engine speed after the throttle step (units of Fig. 3.8's model)."""
    table = result.series["throttle step"]
    fig = new_figure(figsize=(10, 4))
    pressure, speed = fig.subplots(1, 2)
    pressure.plot(table["time"], table["manifold_pressure_psi"], color="tab:blue")
    pressure.axhline(result.figures["eq3_12_manifold_pressure_psi_per_deg"], color="grey", ls="--",
                     label="steady state of Eq. 3.12")
    pressure.set(xlabel="time (s)", ylabel="manifold pressure increment (psi)")
    speed.plot(table["time"], table["engine_speed_rpm"], color="tab:red")
    speed.axhline(result.figures["eq3_12_engine_speed_rpm_per_deg"], color="grey", ls="--",
                  label="steady state of Eq. 3.12")
    speed.set(xlabel="time (s)", ylabel="engine speed increment (rpm)")
    for ax in (pressure, speed):
        ax.grid(True)
        ax.legend()
    fig.suptitle("Ex. 3.2: linearised six-cylinder engine at 600 rpm, 1 deg throttle step")
    fig.tight_layout()
    return fig


def report_html(results: Sequence[ExampleResult]) -> str:
    """The HTML report: the comparison table, then each example with its figures and notes."""
    by_key = {r.key: r for r in results}
    table = "<pre>" + html.escape("\n".join(summary_lines(results))) + "</pre>"
    plots = {"ex4_3": lambda r: braking_figure(r), "ex4_6": lambda r: handling_figure(r),
             "ex4_8": lambda r: quarter_car_figure(r, by_key.get("ex4_9")), "ex3_2": lambda r: engine_figure(r)}
    sections = [("Computed beside the book", table)]
    for result in results:
        content = [f"<p class='note'>{html.escape(result.note)}</p>"] if result.note else []
        scalars = {k: v for k, v in result.figures.items() if not isinstance(v, (list, dict))}
        content.append(scalars)
        if result.key in plots:
            content.append(plots[result.key](result))
        sections.append((result.title, content))
    intro = ("<p>Every figure comes from an FMU of the lapsim Modelica library run through fmpy "
             "(<code>method</code> says how), beside the value the textbook prints.</p>")
    return html_report("lapsim: the textbook's worked examples", sections, intro=intro)
