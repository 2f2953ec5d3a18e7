"""Design exploration (paper section 3.1, Fig. 5): which parameters move the speed error.

The response is the time-weighted speed RMSE of the QSS lap against the training lap
(``objective.evaluate``); every factor varies over its range, coded ``x = -1`` at the low end
and ``+1`` at the high end.

Designs
-------
* ``"factorial"``: the two-level full factorial, ``2^k`` runs (k <= 8).
* ``"olhs"`` (default): ``n`` runs of an optimized Latin Hypercube (space filling; the same
  design as the Monte Carlo's: latinized scrambled Sobol', ``lapsim.calibrate.unit_olhs``).

Effects (the sign convention)
-----------------------------
A response surface is fitted by least squares to the coded runs: intercept, main terms
``x_i``, two-factor interactions ``x_i x_j`` and, for the space-filling design, quadratic terms
``x_i^2`` (centred).  Then, in the unit of the response (km/h of RMSE):

* main effect ``= 2 b_i``: the change of the error when factor i goes from the low to the high
  end of its range, the others at their middle.  **Positive: the error grows as the parameter
  grows**; negative: the error shrinks as it grows.  For the two-level factorial this is
  exactly the classical ``mean(y | x_i = +1) - mean(y | x_i = -1)``.
* interaction effect ``= 2 b_ij`` (factorial: ``mean(y | x_i x_j = +1) - mean(y | x_i x_j = -1)``).
* quadratic effect ``= b_ii``: how much more the error rises from the middle to either end than
  a straight line says.  An error that is V-shaped over a range (the best value inside it) has
  a small main effect and a large positive quadratic effect.
* ratio effect (Cd/mu, mu/eta, Cd/eta): ``2 x`` the slope of a one-variable fit of the error on
  the ratio, coded -1..+1 over the ratios that occur in the design (log scale): the change of
  the error from the lowest to the highest ratio, all else averaged.  A ratio is not a factor of
  the design, so this effect is marginal (it includes its components' effects).

Recommendation (paper: drop the small effects to avoid overfitting): the importance of a
parameter is ``|main| + |quadratic| + 1/2 sum |interactions with it|``; parameters whose share
of the total importance is below ``keep_share`` (default 10 %) are dropped, the rest kept.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from lapsim.calibrate._montecarlo import olhs_design
from lapsim.errors import EstimationError
from lapsim.reporting import new_figure
from lapsim.units import KMH

DEFAULT_RATIOS = (("drag_coefficient", "friction_coefficient"),
                  ("friction_coefficient", "driveline_efficiency"),
                  ("drag_coefficient", "driveline_efficiency"))
SHORT = {"drag_coefficient": "Cd", "friction_coefficient": "mu", "driveline_efficiency": "eta",
         "rolling_resistance_u0": "u0", "rolling_resistance_u1": "u1"}
MAX_FACTORIAL = 8


def short(name: str) -> str:
    return SHORT.get(name, name)


@dataclass
class Exploration:
    factors: list[str]
    ranges: dict[str, tuple[float, float]]
    design: str
    coded: np.ndarray            # (runs, k) in -1..+1
    values: np.ndarray           # (runs, k) parameter values
    rmse_kmh: np.ndarray         # (runs,)
    effects: pd.DataFrame        # term, kind, factors, effect_kmh, share_pct (sorted by |effect|)
    importance: dict[str, float]  # parameter -> share of the importance (0..1)
    keep: list[str]
    drop: list[str]
    r2: float
    keep_share: float
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "design": self.design, "runs": int(self.coded.shape[0]), "factors": self.factors,
            "ranges": {k: [float(a), float(b)] for k, (a, b) in self.ranges.items()},
            "response": "time-weighted speed RMSE against the training lap, km/h",
            "sign": "positive: the error grows when the parameter (or ratio) goes from the low to the high end",
            "effects": [{"term": r.term, "kind": r.kind, "effect_kmh": float(r.effect_kmh),
                         "share_pct": float(r.share_pct)} for r in self.effects.itertuples()],
            "importance_pct": {k: 100.0 * v for k, v in self.importance.items()},
            "keep": self.keep, "drop": self.drop, "keep_share_pct": 100.0 * self.keep_share,
            "fit_r2": float(self.r2), "rmse_kmh_min": float(np.nanmin(self.rmse_kmh)),
            "rmse_kmh_max": float(np.nanmax(self.rmse_kmh)), "notes": self.notes,
        }


def coded_design(k: int, design: str = "olhs", n: int = 128, seed=0) -> np.ndarray:
    """(runs, k) coded -1..+1 design points."""
    if design == "factorial":
        if not 1 <= k <= MAX_FACTORIAL:
            raise EstimationError(f"design exploration: a full factorial takes 1 to {MAX_FACTORIAL} factors (got {k})")
        return np.array(list(itertools.product((-1.0, 1.0), repeat=k)))
    if design == "olhs":
        minimum = 1 + 2 * k + k * (k - 1) // 2
        if n < minimum + 2:
            raise EstimationError(f"design exploration: {n} runs are too few for {k} factors "
                                  f"(the response surface has {minimum} terms; use >= {minimum + 2})")
        unit = olhs_design({str(i): (0.0, 1.0) for i in range(k)}, n, seed)
        return 2.0 * unit - 1.0
    raise EstimationError(f"design exploration: unknown design {design!r} (use olhs or factorial)")


def explore(objective, ranges: Mapping[str, tuple[float, float]], *, design: str = "olhs", n: int = 128,
            seed=0, ratios: Sequence[tuple[str, str]] = DEFAULT_RATIOS, keep_share: float = 0.10) -> Exploration:
    """Run the design through ``objective.evaluate`` and compute the effects (module doc)."""
    factors = list(ranges)
    k = len(factors)
    if k == 0:
        raise EstimationError("design exploration: no factors")
    lo = np.array([ranges[f][0] for f in factors], float)
    hi = np.array([ranges[f][1] for f in factors], float)
    coded = coded_design(k, design, n, seed)
    values = lo + (coded + 1.0) / 2.0 * (hi - lo)
    rmse, _ = objective.evaluate({f: values[:, j].copy() for j, f in enumerate(factors)})
    y = KMH * np.asarray(rmse, float)
    return effects_from_runs(factors, {f: (float(a), float(b)) for f, a, b in zip(factors, lo, hi)},
                             design, coded, values, y, ratios=ratios, keep_share=keep_share)


def effects_from_runs(factors, ranges, design, coded, values, y, *, ratios=DEFAULT_RATIOS,
                      keep_share: float = 0.10) -> Exploration:
    """Effects, shares and the recommendation from evaluated runs (see the module doc)."""
    k = len(factors)
    notes: list[str] = []
    ok = np.isfinite(y)
    if ok.sum() < coded.shape[0]:
        notes.append(f"{int((~ok).sum())} run(s) gave no finite error and were left out")
    X, terms = [np.ones(coded.shape[0])], [("intercept", "", ())]
    for i in range(k):
        X.append(coded[:, i])
        terms.append((short(factors[i]), "main", (i,)))
    for i, j in itertools.combinations(range(k), 2):
        X.append(coded[:, i] * coded[:, j])
        terms.append((f"{short(factors[i])} x {short(factors[j])}", "interaction", (i, j)))
    if design != "factorial":
        for i in range(k):
            q = coded[:, i] ** 2
            X.append(q - q.mean())
            terms.append((f"{short(factors[i])}^2", "quadratic", (i,)))
    A = np.column_stack(X)[ok]
    coef, *_ = np.linalg.lstsq(A, y[ok], rcond=None)
    fit = A @ coef
    ss_tot = float(np.sum((y[ok] - y[ok].mean()) ** 2))
    r2 = 1.0 - float(np.sum((y[ok] - fit) ** 2)) / ss_tot if ss_tot > 0 else 1.0

    rows = []
    for (name, kind, idx), b in zip(terms[1:], coef[1:]):
        rows.append((name, kind, idx, (b if kind == "quadratic" else 2.0 * b)))
    for a, b in ratios:
        if a in factors and b in factors:
            ia, ib = factors.index(a), factors.index(b)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.log(values[:, ia] / values[:, ib])
            good = ok & np.isfinite(z)
            if good.sum() >= 3 and np.ptp(z[good]) > 0:
                zc = 2.0 * (z[good] - z[good].min()) / np.ptp(z[good]) - 1.0
                slope = np.polyfit(zc, y[good], 1)[0]
                rows.append((f"{short(a)}/{short(b)}", "ratio", (ia, ib), 2.0 * slope))
    effects = pd.DataFrame(rows, columns=["term", "kind", "factors", "effect_kmh"])
    total = float(effects["effect_kmh"].abs().sum())
    effects["share_pct"] = 100.0 * effects["effect_kmh"].abs() / total if total > 0 else 0.0
    effects = effects.reindex(effects["effect_kmh"].abs().sort_values(ascending=False, kind="stable").index)
    effects = effects.reset_index(drop=True)

    importance = np.zeros(k)
    for r in effects.itertuples():
        if r.kind in ("main", "quadratic"):
            importance[r.factors[0]] += abs(r.effect_kmh)
        elif r.kind == "interaction":
            for i in r.factors:
                importance[i] += 0.5 * abs(r.effect_kmh)
    share = importance / importance.sum() if importance.sum() > 0 else np.full(k, 1.0 / k)
    keep = [f for f, s in zip(factors, share) if s >= keep_share]
    if not keep:
        keep = [factors[int(np.argmax(share))]]
    keep = sorted(keep, key=lambda f: -share[factors.index(f)])
    drop = [f for f in factors if f not in keep]
    return Exploration(factors=list(factors), ranges=dict(ranges), design=design, coded=coded, values=values,
                       rmse_kmh=y, effects=effects, importance={f: float(s) for f, s in zip(factors, share)},
                       keep=keep, drop=drop, r2=r2, keep_share=keep_share, notes=notes)


def pareto_figure(exploration: Exploration, *, title: str | None = None):
    """Paper Fig. 5: signed effects as a Pareto chart (largest first) with the cumulative share."""
    e = exploration.effects
    fig = new_figure(figsize=(10, max(3.5, 0.32 * len(e) + 1.5)))
    ax = fig.add_subplot(111)
    pos = np.arange(len(e))
    colours = ["tab:red" if v > 0 else "tab:blue" for v in e["effect_kmh"]]
    ax.barh(pos, e["effect_kmh"].abs(), color=colours, alpha=0.85)
    for p, v in zip(pos, e["effect_kmh"]):
        ax.text(abs(v), p, f" {v:+.2f}", va="center", fontsize=8)
    ax.set_yticks(pos)
    ax.set_yticklabels([f"{t} ({kind})" for t, kind in zip(e["term"], e["kind"])], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("|effect| on the speed RMSE [km/h]  (red: error grows with the term, blue: shrinks)")
    top = ax.twiny()
    top.plot(np.cumsum(e["share_pct"]), pos, color="black", marker="o", ms=3, lw=1)
    top.set_xlim(0, 105)
    top.set_xlabel("cumulative share of all effects [%]")
    ax.set_title(title or f"Design exploration ({exploration.design}, {exploration.coded.shape[0]} runs, "
                          f"fit R^2 = {exploration.r2:.2f}); keep: "
                          + ", ".join(short(f) for f in exploration.keep), fontsize=10, pad=28)
    fig.tight_layout()
    return fig
