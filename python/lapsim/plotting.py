"""Figures of a simulated lap: the speed trace against distance and the G-G diagram."""

from __future__ import annotations

import io
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._io import atomic_write_bytes  # noqa: E402

G = 9.80665


def figure_png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return buffer.getvalue()


def save_png(fig, path: str | os.PathLike):
    """Write a figure as PNG through a temporary file."""
    return atomic_write_bytes(path, figure_png(fig))


def lap_figure(results, title: str = ""):
    """Speed against distance for one or more LapResults, with their G-G diagrams beside."""
    fig, (speed_axis, gg_axis) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [2.6, 1]})
    for result in results:
        table = result.table
        label = f"{result.method}: {result.lap_time:.2f} s"
        speed_axis.plot(table["s"], table["v"] * 3.6, lw=1.2, label=label)
        gg_axis.plot(table["a_y"] / G, table["a_x"] / G, ".", ms=1.5, alpha=0.6, label=result.method)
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
