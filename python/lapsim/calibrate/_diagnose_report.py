"""The diagnosis report: candidates figure, residual along the lap, the HTML page."""

from __future__ import annotations

from lapsim.calibrate._diagnose import Diagnosis, Measured, _speeds, significant
from lapsim.units import KMH


def candidates_figure(diagnosis: Diagnosis):
    """Held-out RMSE of the base model and of every candidate, the named cause highlighted."""
    from lapsim.reporting import new_figure

    fig = new_figure(figsize=(9, 4))
    ax = fig.add_subplot(111)
    names = ["base"] + [c.effect for c in diagnosis.candidates]
    values = [diagnosis.base.holdout_kmh] + [c.holdout_kmh for c in diagnosis.candidates]
    colors = ["0.55"] + ["tab:red" if c.effect == diagnosis.cause else
                         ("tab:orange" if significant(diagnosis.base, c) else "tab:blue") for c in diagnosis.candidates]
    ax.barh(names[::-1], values[::-1], color=colors[::-1])
    if diagnosis.noise_floor_kmh > 0:
        ax.axvline(diagnosis.noise_floor_kmh, color="black", ls="--", lw=1, label="noise floor (lap-to-lap)")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel("held-out speed RMSE, time-weighted [km/h]")
    ax.set_title(f"candidate effects: cause = {diagnosis.cause}")
    ax.grid(axis="x", alpha=0.3)
    return fig


def residual_figure(track, measured: Measured, before, after, cause: str):
    """Speed residual along the lap, base model against the extended model."""
    from lapsim.reporting import new_figure

    fig = new_figure(figsize=(11, 3.8))
    ax = fig.add_subplot(111)
    ax.axhline(0, color="black", lw=0.8)
    ax.plot(track.s, (before - measured.speed) * KMH, lw=1, color="0.5", label="base model (calibrated)")
    ax.plot(track.s, (after - measured.speed) * KMH, lw=1, color="tab:red", label=f"with {cause}")
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("sim - measured [km/h]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def diagnosis_html(diagnosis: Diagnosis, track, measured: Measured, title: str) -> str:
    from lapsim.reporting import dataframe_table, html_report, mapping_table
    import pandas as pd

    summary = diagnosis.to_json()
    before = _speeds(track, diagnosis.base.vehicle, {})[0]
    after = _speeds(track, diagnosis.extended_vehicle, {})[0]
    key_numbers = {k: summary[k] for k in ("cause", "parameter", "value", "uncertainty", "rmse_before_kmh",
                                           "rmse_after_kmh", "lap_time_error_before_pct",
                                           "lap_time_error_after_pct", "noise_floor_kmh")}
    rows = pd.DataFrame([{"effect": c["effect"], "held-out RMSE [km/h]": c["holdout_rmse_kmh"],
                          "gain": c["gain"], "significant": c["significant"],
                          "fitted": ", ".join(f"{k} = {v:.4g}" for k, v in c["values"].items())}
                         for c in summary["candidates"]])
    sections = [
        ("Result", mapping_table(key_numbers)),
        ("Candidates", [candidates_figure(diagnosis), dataframe_table(rows)]),
        ("Residual along the lap", residual_figure(track, measured, before, after, diagnosis.cause)),
        ("Residual by phase (base model, training lap)", dataframe_table(pd.DataFrame(diagnosis.phases))),
        ("Worst places (100 m windows)", dataframe_table(pd.DataFrame(diagnosis.worst_places))),
        ("Base calibration", mapping_table({**diagnosis.base.values,
                                            **{f"{k} (1 sigma)": v for k, v in diagnosis.base.uncertainty.items()}})),
        ("FMU driver check on the held-out laps", mapping_table(diagnosis.fmu_check) if diagnosis.fmu_check else
         "<p>not run</p>"),
    ]
    if diagnosis.skipped:
        sections.append(("Candidates not fitted", mapping_table(diagnosis.skipped, headers=("effect", "why"))))
    return html_report(title, sections)
