"""The ``lapsim identify`` report: figures and one self-contained HTML page.

* :func:`gears_figure`: engine speed against road speed with the gear clusters, and the
  histogram of the overall ratio with the cluster centres.
* :func:`torque_figure`: the full-load torque per sample, the identified curve with its
  5-95 % bootstrap band, the table written to the vehicle file (base parts dashed), the base
  curve, and power.
* :func:`coastdown_figure`: deceleration against v^2 over the lift-off phases with the
  regression line (the textbook coast-down generalised), and the combined drag line.
* :func:`gg_figure`: the tyre's G-G points by speed band with each band's envelope, and the
  envelope against v^2 (a rise points to downforce).
* :func:`brake_figure`: deceleration against brake pressure with the fitted gain.
* :func:`identification_report_html` assembles them with the tables (see
  :mod:`lapsim.reporting._html` for the page format).
"""

from __future__ import annotations

import html
import math

import numpy as np
import pandas as pd
from matplotlib import colormaps

from lapsim.units import G0, KMH, RPM
from lapsim.reporting import html_report, new_figure
from lapsim.model import dumps_toml, vehicle_to_dict




def _cmap(n):
    cmap = colormaps["viridis"]
    return [cmap(0.1 + 0.8 * k / max(1, n - 1)) for k in range(max(n, 1))]


def gears_figure(result):
    g, s = result.gears, result.samples
    fig = new_figure(figsize=(11, 4.8))
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2)
    if not g.identified or s.w is None:
        ax1.text(0.5, 0.5, f"gears not identified:\n{g.reason}", ha="center", va="center", transform=ax1.transAxes)
        ax2.set_axis_off()
        return fig
    run = s.valid & np.isfinite(s.w) & (s.v > 1.0)
    ax1.scatter(s.v[run] * KMH, s.w[run] / RPM, s=3, color="0.75", lw=0, label="not in a gear (shifting, clutch)")
    colors = _cmap(g.n)
    vmax = float(np.nanmax(s.v[run])) * 1.05
    R = result.base.wheel_radius
    for k in range(g.n):
        sel = run & (g.gear == k)
        no = result.gear_numbers[k] if k < len(result.gear_numbers) else k + 1
        ax1.scatter(s.v[sel] * KMH, s.w[sel] / RPM, s=4, color=colors[k], lw=0)
        vv = np.linspace(0, vmax, 50)
        ax1.plot(vv * KMH, vv * g.centres[k] / RPM, color=colors[k], lw=1.0,
                 label=f"gear {no}: overall {g.centres[k] * R:.3f}")
    ax1.set_xlabel("road speed [km/h]")
    ax1.set_ylabel("engine speed [rpm]")
    ax1.set_ylim(0, float(np.nanmax(s.w[run]) / RPM) * 1.08)
    ax1.set_title("engine speed against road speed, by gear cluster", fontsize=10)
    ax1.legend(fontsize=7, loc="lower right")
    ax1.grid(True, alpha=0.3)
    centres, dens = g.histogram
    ax2.plot(np.exp(centres) * R, dens, color="black", lw=1.0)
    for k in range(g.n):
        no = result.gear_numbers[k] if k < len(result.gear_numbers) else k + 1
        ax2.axvline(g.centres[k] * R, color=colors[k], lw=1.2, ls="--")
        ax2.text(g.centres[k] * R, float(dens.max()) * 1.02, str(no), color=colors[k], ha="center", fontsize=9)
    ax2.set_xlabel(f"overall ratio R w / v (R = {R:g} m)")
    ax2.set_ylabel("samples (smoothed histogram)")
    ups = ", ".join(f"{result._gear_no(int(k.split('->')[0]))}->{result._gear_no(int(k.split('->')[1]))}: {v:.0f}"
                    for k, v in g.upshift_rpm.items())
    ax2.set_title("steady driven samples; upshift rpm " + (ups or "none found"), fontsize=9)
    ax2.grid(True, alpha=0.3)
    return fig


def torque_figure(result):
    lf, s, v = result.longitudinal, result.samples, result.vehicle
    fig = new_figure(figsize=(10, 5.5))
    ax = fig.add_subplot(1, 1, 1)
    base = result.base
    wb = np.linspace(base.engine_speed_table[0], base.engine_speed_table[-1], 200)
    ax.plot(wb / RPM, base.engine_torque(wb), color="0.55", ls=":", lw=1.3, label=f"base: {base.name}")
    if not lf.identified:
        ax.text(0.5, 0.5, f"torque not identified:\n{lf.reason}", ha="center", va="center", transform=ax.transAxes)
    else:
        rows = lf.rows
        colors = _cmap(result.gears.n)
        gear = result.gears.gear[rows]
        for k in range(result.gears.n):
            sel = gear == k
            if sel.any():
                no = result.gear_numbers[k] if k < len(result.gear_numbers) else k + 1
                ax.scatter(s.w[rows][sel] / RPM, lf.sample_torque[sel], s=3, alpha=0.35, color=colors[k], lw=0,
                           label=f"samples at full load, gear {no}")
        ax.fill_between(lf.nodes / RPM, lf.band_low, lf.band_high, color="tab:red", alpha=0.25,
                        label="5-95 % band (block bootstrap)")
        ax.plot(lf.nodes / RPM, lf.torque, "o-", color="tab:red", lw=2, ms=4, label="identified (log)")
        w = np.asarray(v.engine_speed_table)
        ax.plot(w / RPM, v.engine_torque_table, "--", color="black", lw=1.0, label="written table (base scaled outside)")
        top = max(float(np.nanmax(lf.band_high)), max(v.engine_torque_table))
        ax.set_ylim(0, top * 1.35)
        ax2 = ax.twinx()
        ax2.plot(w / RPM, np.asarray(v.engine_torque_table) * w / 1e3, color="tab:blue", lw=1.0, alpha=0.7)
        ax2.set_ylabel("power [kW] (blue)", color="tab:blue")
        ax2.set_ylim(0, float(np.max(np.asarray(v.engine_torque_table) * w) / 1e3) * 1.35)
    ax.set_xlabel("engine speed [rpm]")
    ax.set_ylabel("full-load engine torque [N m]")
    ax.set_title(f"full-load torque ({lf.mode or 'not identified'}; driveline efficiency "
                 f"{base.driveline_efficiency:g} assumed)", fontsize=10)
    ax.legend(fontsize=7, loc="lower left", ncol=2)
    ax.grid(True, alpha=0.3)
    return fig


def coastdown_figure(result):
    c, s = result.coast, result.samples
    m, g = result.vehicle.mass, result.vehicle.gravity
    fig = new_figure(figsize=(8, 5))
    ax = fig.add_subplot(1, 1, 1)
    if c.rows is not None and c.rows.size:
        ax.scatter(s.v[c.rows] ** 2, c.decel, s=6, color="tab:blue", alpha=0.6, lw=0,
                   label=f"lift-off samples ({c.n_phases} phases, {c.duration_s:.1f} s)")
    vmax = float(np.nanmax(s.v[s.valid])) if s.valid.any() else 50.0
    q = np.linspace(0, vmax ** 2, 50)
    if c.identified:
        ax.plot(q, c.k2 * q + g * c.u0, color="tab:blue", lw=1.5,
                label=f"coast-down fit: k2 = {c.k2:.2e} 1/m, u0 = {c.u0:.4f}")
    v = result.vehicle
    c2 = 0.5 * v.air_density * v.drag_coefficient * v.frontal_area + v.rolling_resistance_u1 * m * g
    ax.plot(q, c2 / m * q + g * v.rolling_resistance_u0, color="black", ls="--", lw=1.0,
            label=f"written vehicle: CdA {v.drag_coefficient * v.frontal_area:.3f} m^2, u0 {v.rolling_resistance_u0:.4f}")
    ax.set_xlabel("v^2 [m^2/s^2]")
    ax.set_ylabel("deceleration, grade removed [m/s^2]")
    title = "coast-down regression decel = (1/2 rho CdA / m) v^2 + g u0"
    if not c.identified:
        title += "\n" + (c.reason[:110] + ("..." if len(c.reason) > 110 else ""))
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(True, alpha=0.3)
    return fig


def gg_figure(result):
    gr = result.grip
    fig = new_figure(figsize=(12, 5.5))
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2)
    if not gr.identified:
        ax1.text(0.5, 0.5, f"grip not identified:\n{gr.reason}", ha="center", va="center", transform=ax1.transAxes)
        ax2.set_axis_off()
        return fig
    s = result.samples
    ok = s.valid & (s.v > 5.0) & np.isfinite(gr.ax_g) & np.isfinite(gr.ay_g)
    bands = gr.bands
    colors = _cmap(len(bands))
    used = np.zeros(s.n, bool)
    used[gr.used] = True
    ax1.scatter(gr.ay_g[ok & ~used], gr.ax_g[ok & ~used], s=3, color="0.8", lw=0, label="forward / full throttle (not used)")
    t = np.linspace(0, 2 * np.pi, 361)
    for k, row in bands.reset_index(drop=True).iterrows():
        sel = used & (s.v * KMH >= row["v_low_kmh"]) & (s.v * KMH <= row["v_high_kmh"])
        ax1.scatter(gr.ay_g[sel], gr.ax_g[sel], s=4, color=colors[k], alpha=0.5, lw=0)
        r = row["envelope_g"]
        ax1.plot(r * np.cos(t), r * np.sin(t), color=colors[k], lw=1.2,
                 label=f"{row['v_low_kmh']:.0f}-{row['v_high_kmh']:.0f} km/h: {r:.2f} g")
    mu_g = gr.mu * result.vehicle.gravity / G0
    ax1.plot(mu_g * np.cos(t), mu_g * np.sin(t), color="tab:red", ls="--", lw=1.5, label=f"mu = {gr.mu:.3f}")
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.axhline(0, color="black", lw=0.5)
    ax1.axvline(0, color="black", lw=0.5)
    ax1.set_xlabel("lateral acceleration [g]")
    ax1.set_ylabel("tyre longitudinal acceleration [g] (resistances added back)")
    ax1.set_title(f"G-G, smoothed; envelope = {100 * gr.quantile:.0f} % quantile per speed band", fontsize=9)
    ax1.legend(fontsize=7, loc="lower left")
    ax1.grid(True, alpha=0.3)
    if len(bands):
        vm = bands["v_mid_kmh"].to_numpy() / KMH
        ax2.errorbar(vm ** 2, bands["envelope_g"], yerr=bands["se_g"], fmt="o", color="black", capsize=3,
                     label="envelope per speed band (1 sigma)")
        if gr.slope_per_v2 is not None:
            q = np.linspace(0, float(vm.max() ** 2) * 1.1, 50)
            ax2.plot(q, gr.intercept_g + gr.slope_per_v2 * q, color="tab:red" if gr.downforce_indicated else "0.4",
                     label=f"fit a0 + k v^2: k = {gr.slope_per_v2:.2e} +- {gr.slope_se:.1e} g s^2/m^2")
        ax2.set_xlabel("v^2 [m^2/s^2] (band median speed)")
        ax2.set_ylabel("combined acceleration envelope [g]")
        ax2.set_title("downforce indicated" if gr.downforce_indicated else "no sign of downforce", fontsize=10)
        ax2.legend(fontsize=7, loc="lower right")
        ax2.grid(True, alpha=0.3)
    return fig


def brake_figure(result):
    b, s = result.brakes, result.samples
    fig = new_figure(figsize=(8, 5))
    ax = fig.add_subplot(1, 1, 1)
    if s.brake is None or b.rows is None or not b.rows.size:
        ax.text(0.5, 0.5, f"brake pressure not used:\n{b.reason}", ha="center", va="center", transform=ax.transAxes)
        return fig
    r = b.rows
    m, g = result.vehicle.mass, result.vehicle.gravity
    decel = -(s.a[r] + g * s.sin_grade[r])
    ax.scatter((s.brake[r] - b.offset) / 1e5, decel, s=5, c=s.v[r] * KMH, cmap="viridis", lw=0)
    if b.identified_gain:
        p = np.linspace(0, float(np.nanmax(s.brake[r] - b.offset)) / 1e5, 20)
        ax.plot(p, b.gain * 1e5 * p / m, color="tab:red",
                label=f"brake alone: {b.gain * 1e5 / m:.3f} m/s^2 per bar")
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("brake pressure above rest [bar]")
    ax.set_ylabel("deceleration, grade removed [m/s^2] (colour: speed)")
    ax.set_title(f"braking phases: peak deceleration {b.peak_decel / G0:.2f} g", fontsize=10)
    ax.grid(True, alpha=0.3)
    return fig


def _fmt(x):
    if x is None:
        return ""
    if isinstance(x, dict):
        return "; ".join(f"{k}: {_fmt(v)}" for k, v in x.items())
    if isinstance(x, (list, tuple, np.ndarray)):
        return ", ".join(_fmt(v) for v in x)
    if isinstance(x, (float, np.floating)):
        return "" if not math.isfinite(float(x)) else f"{float(x):.5g}"
    return str(x)


def values_table(result) -> pd.DataFrame:
    rows = []
    for key, e in result.values.items():
        rows.append({"quantity": key, "value": _fmt(e.value), "unit": e.unit, "source": e.source,
                     "uncertainty (1 sigma)": _fmt(e.uncertainty), "note": e.note})
    return pd.DataFrame(rows)


def identification_report_html(result, *, credit: str | None = None, parameters: dict | None = None) -> str:
    """The whole identification report as HTML text."""
    v = result.vehicle
    intro = [f"<p><b>Log</b> {html.escape(result.source)} ({html.escape(result.data_label)}); <b>base</b> "
             f"{html.escape(result.base_name)} ({result.base_source}); <b>identified vehicle</b> "
             f"{html.escape(v.name)}.</p>",
             "<p class=\"note\">Every value says where it came from: <i>log</i> (identified here), <i>base</i> "
             "(the --base vehicle), <i>default</i> (the bundled touring car, no --base given) or <i>given</i> "
             "(on the command line). Uncertainties are 1 sigma from a block bootstrap over phases.</p>"]
    if credit:
        intro.append(f"<p class=\"note\">Data: {html.escape(credit)}</p>")
    sections = [("Identified values", values_table(result))]
    if result.not_identified:
        sections.append(("Not identified, and why", pd.DataFrame(
            [{"quantity": k, "why": w} for k, w in result.not_identified.items()])))
    g = result.gears
    gear_rows = [{"gear": no, "overall ratio": c * result.base.wheel_radius,
                  "gearbox ratio": v.gear_ratios[no - 1], "relative se": se, "samples": n, "phases": ph}
                 for no, c, se, n, ph in zip(result.gear_numbers, g.centres, g.rel_se, g.counts, g.phases)]
    sections.append(("Gears and shift points", [gears_figure(result)] +
                     ([pd.DataFrame(gear_rows)] if gear_rows else [])))
    lf = result.longitudinal
    torque_parts = [torque_figure(result)]
    if lf.identified:
        torque_parts.append(pd.DataFrame({"rpm": lf.nodes / RPM, "torque [N m]": lf.torque,
                                          "band 5 %": lf.band_low, "band 95 %": lf.band_high,
                                          "power [kW]": lf.torque * lf.nodes / 1e3, "samples": lf.support}))
    sections.append(("Full-load torque and power", torque_parts))
    drag_parts = [coastdown_figure(result)]
    if result.drag_estimates:
        drag_parts.append(pd.DataFrame([{"method": d["method"], "c2 [N s^2/m^2]": d["value"], "se": d["se"],
                                         "CdA [m^2]": d["cda_m2"], "CdA se": d["cda_se_m2"],
                                         "used": d["resolved"]} for d in result.drag_estimates]))
    drag_parts.append("<p class=\"note\">In gear, engine braking adds to the coast deceleration (a car log "
                      "rarely has a clutch-in coast): a coast-down mostly in gear gives upper bounds and is not "
                      "combined with the other estimates.</p>")
    sections.append(("Drag and rolling resistance (coast-down, full-load and braking phases)", drag_parts))
    grip_parts = [gg_figure(result)]
    if result.grip.bands is not None and len(result.grip.bands):
        grip_parts.append(result.grip.bands)
    if result.grip.sides is not None and len(result.grip.sides):
        grip_parts.append("<p>Per side (lateral, braking, traction), the same quantile and noise bias:</p>")
        grip_parts.append(result.grip.sides.round(3))
    if result.grip.apexes is not None and len(result.grip.apexes):
        grip_parts.append(f"<p>Grip used at the corner apexes (the vehicle file's mu is their median, "
                          f"{result.grip.apex_mu:.3f}):</p>")
        grip_parts.append(result.grip.apexes.round(3))
    sections.append(("Grip envelope by speed band", grip_parts))
    sections.append(("Brakes", brake_figure(result)))
    if result.notes:
        sections.append(("Notes", "<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in result.notes) + "</ul>"))
    if parameters:
        sections.append(("Run parameters", dict(parameters)))
    sections.append(("Vehicle file written", f"<pre>{html.escape(dumps_toml(vehicle_to_dict(v)))}</pre>"))
    return html_report(f"lapsim identify: {v.name}", sections, intro="\n".join(intro))
