"""Figure of a simulated lap: the speed trace against distance and the G-G diagram beside it."""

from __future__ import annotations

from lapsim.reporting._html import new_figure
from lapsim.units import G0, KMH



def lap_figure(results, title: str = ""):
    """Speed against distance for one or more LapResults, with their G-G diagrams."""
    fig = new_figure(figsize=(13, 4.5))
    speed_axis, gg_axis = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2.6, 1]})
    for result in results:
        table = result.table
        speed_axis.plot(table["s"], table["v"] * KMH, lw=1.2, label=f"{result.method}: {result.lap_time:.2f} s")
        gg_axis.plot(table["a_y"] / G0, table["a_x"] / G0, ".", ms=1.5, alpha=0.6, label=result.method)
    speed_axis.set_xlabel("distance [m]")
    speed_axis.set_ylabel("speed [km/h]")
    speed_axis.grid(alpha=0.3)
    speed_axis.legend(loc="lower right")
    speed_axis.set_title(title or "speed trace")
    gg_axis.set_xlabel("lateral acceleration [g]")
    gg_axis.set_ylabel("longitudinal acceleration [g]")
    gg_axis.set_aspect("equal", adjustable="datalim")
    gg_axis.grid(alpha=0.3)
    gg_axis.set_title("G-G diagram")
    return fig
