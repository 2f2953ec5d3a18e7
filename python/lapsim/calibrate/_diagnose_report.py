"""The diagnosis report: candidates and steps, residual along the lap and by phase, the G-G
envelope by speed band, the HTML page."""

from __future__ import annotations


import pandas as pd

from lapsim.calibrate._diagnose import Diagnosis, Measured, speeds_on_grid, significant
from lapsim.errors import LapsimError
from lapsim.reporting import dataframe_table, gg_figure, html_report, mapping_table, new_figure, notes_list
from lapsim.units import KMH


def cause_label(cause) -> str:
    """``cause`` as text: one name, or the names joined by ``+``."""
    return " + ".join(cause) if isinstance(cause, list) else str(cause)


def candidates_figure(diagnosis: Diagnosis):
    """Held-out RMSE of the base model, of every candidate alone and of each forward-selection step."""
    fig = new_figure(figsize=(9, 4.5))
    ax = fig.add_subplot(111)
    chosen = set(diagnosis.causes)
    names = ["base"] + [c.effect for c in diagnosis.candidates]
    values = [diagnosis.base.holdout_kmh] + [c.holdout_kmh for c in diagnosis.candidates]
    colors = ["0.55"] + ["tab:red" if c.effect in chosen else
                         ("tab:orange" if significant(diagnosis.base, c) else "tab:blue") for c in diagnosis.candidates]
    taken = [s for s in diagnosis.steps if s["taken"]]
    if len(taken) > 1:  # the model grown step by step
        so_far = []
        for step in taken:
            so_far.append(step["effect"])
            names.append("= " + " + ".join(so_far))
            values.append(step["holdout_rmse_after_kmh"])
            colors.append("darkred")
    ax.barh(names[::-1], values[::-1], color=colors[::-1])
    if diagnosis.noise_floor_kmh > 0:
        ax.axvline(diagnosis.noise_floor_kmh, color="black", ls="--", lw=1, label="noise floor (lap-to-lap)")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel("held-out speed RMSE, time-weighted [km/h]")
    ax.set_title(f"candidate effects: cause = {cause_label(diagnosis.cause)}")
    ax.grid(axis="x", alpha=0.3)
    return fig


def residual_figure(track, measured: Measured, before, after, cause):
    """Speed residual along the lap, base model against the extended model."""
    fig = new_figure(figsize=(11, 3.8))
    ax = fig.add_subplot(111)
    ax.axhline(0, color="black", lw=0.8)
    ax.plot(track.s, (before - measured.speed) * KMH, lw=1, color="0.5", label="base model (calibrated)")
    ax.plot(track.s, (after - measured.speed) * KMH, lw=1, color="tab:red", label=f"with {cause_label(cause)}")
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("sim - measured [km/h]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def envelope_figure(diagnosis: Diagnosis):
    """Lateral, braking and traction envelope by speed band: the log against the models."""
    frame = pd.DataFrame(diagnosis.envelope)
    fig = new_figure(figsize=(11, 3.8))
    styles = {"log": dict(color="black", marker="o", lw=2), "base": dict(color="0.55", marker="s", ls="--"),
              "extended": dict(color="tab:red", marker="^")}
    for k, (column, title) in enumerate((("lateral_g", "lateral"), ("braking_g", "braking"),
                                         ("traction_g", "traction"))):
        ax = fig.add_subplot(1, 3, k + 1)
        for source, rows in frame.groupby("source", sort=False):
            mid = 0.5 * (rows["v_low_kmh"] + rows["v_high_kmh"])
            ax.plot(mid, rows[column], label=source, **styles.get(source, {}))
        ax.set_title(f"{title} (99th percentile)", fontsize=9)
        ax.set_xlabel("speed band centre [km/h]")
        ax.set_ylabel("[g]")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8)
    return fig


def _envelope_table(diagnosis: Diagnosis):
    frame = pd.DataFrame(diagnosis.envelope)
    wide = frame.pivot_table(index=["v_low_kmh", "v_high_kmh"], columns="source",
                             values=["lateral_g", "braking_g", "traction_g"], sort=False)
    wide.columns = [f"{side.replace('_g', '')} {source} [g]" for side, source in wide.columns]
    order = [c for side in ("lateral", "braking", "traction") for c in wide.columns if c.startswith(side)]
    wide = wide[order].reset_index()
    wide.insert(0, "speed band [km/h]", [f"{lo:.0f}-{hi:.0f}" for lo, hi in zip(wide.pop("v_low_kmh"),
                                                                               wide.pop("v_high_kmh"))])
    return wide.round(3)


def diagnosis_html(diagnosis: Diagnosis, track, measured: Measured, title: str, notes=()) -> str:
    """The diagnosis report; ``notes``: the warnings and data repairs said while reading the
    logs and building the circuit (the same lines as on stderr), in a "Data notes" section."""
    summary = diagnosis.to_json()
    before = speeds_on_grid(track, diagnosis.base.vehicle, {})[0]
    after = speeds_on_grid(track, diagnosis.extended_vehicle, {})[0]
    key_numbers = {k: summary[k] for k in ("cause", "parameter", "value", "uncertainty", "rmse_before_kmh",
                                           "rmse_after_kmh", "lap_time_error_before_pct",
                                           "lap_time_error_after_pct", "qss_holdout_rmse_before_kmh",
                                           "qss_holdout_rmse_after_kmh", "noise_floor_kmh",
                                           "circuit_noise_kmh")}
    key_numbers["cause"] = cause_label(key_numbers["cause"])
    rows = pd.DataFrame([{"effect": c["effect"], "held-out RMSE [km/h]": c["holdout_rmse_kmh"],
                          "gain": c["gain"], "significant": c["significant"],
                          "fitted": ", ".join(f"{k} = {v:.4g}" for k, v in c["values"].items())}
                         for c in summary["candidates"]])
    steps = pd.DataFrame([{"step": s["step"], "effect added": s["effect"], "new parameters": s["new_parameters"],
                           "held-out RMSE before [km/h]": s["holdout_rmse_before_kmh"],
                           "after [km/h]": s["holdout_rmse_after_kmh"], "gain": s["gain"],
                           "threshold": s["threshold"], "taken": s["taken"], "why not": s["why_not"],
                           "fitted": ", ".join(f"{k} = {v:.4g}" for k, v in s["values"].items())}
                          for s in diagnosis.steps])
    sections = [
        ("Result", mapping_table(key_numbers)),
        ("Forward selection: each step and its held-out gain", dataframe_table(steps) if len(steps) else
         "<p>no step (the base model is at the noise floor)</p>"),
        ("Candidates alone on the base model", [candidates_figure(diagnosis), dataframe_table(rows)]),
        ("Residual along the lap", residual_figure(track, measured, before, after, diagnosis.cause)),
        ("Residual by phase, training lap (before = base, after = extended)",
         dataframe_table(pd.DataFrame(diagnosis.phases))),
    ]
    if diagnosis.holdout_phases:
        sections.append(("Residual by phase, first held-out lap", dataframe_table(pd.DataFrame(diagnosis.holdout_phases))))
    if diagnosis.envelope:
        sections.append(("G-G envelope by speed band: log against the models (quasi-steady lap)",
                         [envelope_figure(diagnosis), dataframe_table(_envelope_table(diagnosis))]))
        try:
            sections.append(("G-G: logged points against the extended model's envelope",
                             gg_figure(measured.lap, diagnosis.extended_vehicle)))
        except LapsimError as exc:  # a diagram the log cannot give is said, not fatal
            sections.append(("G-G diagram", f"<p>not drawn: {exc}</p>"))
    sections += [
        ("Worst places (100 m windows, base model)", dataframe_table(pd.DataFrame(diagnosis.worst_places))),
        ("Base calibration", mapping_table({**diagnosis.base.values,
                                            **{f"{k} (1 sigma)": v for k, v in diagnosis.base.uncertainty.items()}})),
        ("FMU driver check on the held-out laps", mapping_table(diagnosis.fmu_check) if diagnosis.fmu_check else
         "<p>not run</p>"),
    ]
    if diagnosis.skipped:
        sections.append(("Candidates not fitted", mapping_table(diagnosis.skipped, headers=("effect", "why"))))
    if notes:
        sections.append(("Data notes", notes_list(notes)))
    return html_report(title, sections)
