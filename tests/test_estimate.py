"""lapsim estimate: design exploration, OLHS Monte Carlo, refinement, uncertainties, train -> test.

The recovery tests use synthetic measured laps: the FMU driver laps the bundled circuit with
the bundled touring car whose Cd, eta, mu are drawn from a seeded generator, sampled at 20 Hz
with the synthetic logger's sensor noise, written as an AiM export and read back.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lapsim.cli import main
from lapsim.calibrate import coded_design, explore
from lapsim.errors import EstimationError
from lapsim.calibrate import (DEFAULT_PARAMS, LITERATURE_RANGES, Objective, Uncertainty, calibrate,
                             canonical_name, check_param_names, correlation_length, parse_range,
                             resolve_ranges, result_json, tradeoffs)
from lapsim.logs import read_log, select_lap
from lapsim.calibrate import (boundary_minimum, chunk_bounds, density_estimate, lower_boundary,
                               olhs_design, run_monte_carlo)
from lapsim.analysis import synthesize, write_synthetic_log
from lapsim.model import EXAMPLE_TRACK, load_track
from lapsim.model import EXAMPLE_VEHICLE, load_vehicle, save_vehicle

ROOT = Path(__file__).resolve().parents[1]
FUJI_DIR = ROOT.parent / "shared" / "data" / "aim_sfj_fuji"
FUJI = FUJI_DIR / "fuji_sfj_lap_1m57_476.csv"
SUPERFJ = ROOT / "python" / "lapsim" / "data" / "superfj.toml"
NAMES = list(DEFAULT_PARAMS)   # drag_coefficient, driveline_efficiency, friction_coefficient


@pytest.fixture(scope="module")
def track():
    return load_track(EXAMPLE_TRACK)


@pytest.fixture(scope="module")
def car():
    return load_vehicle(EXAMPLE_VEHICLE)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, track, car):
    """Known Cd, eta, mu from a seeded generator; a 2-lap session; the log read back."""
    rng = np.random.default_rng(5)   # issue 5
    truth = {"drag_coefficient": float(rng.uniform(0.32, 0.42)),
             "driveline_efficiency": float(rng.uniform(0.75, 0.88)),
             "friction_coefficient": float(rng.uniform(1.0, 1.5))}
    folder = tmp_path_factory.mktemp("synthetic")
    session = synthesize(track, car.with_params(**truth), laps=2, seed=int(rng.integers(1 << 30)))
    log_path = write_synthetic_log(folder / "train.csv", session)
    # a held-out session: same car, another driver/noise seed
    test_session = synthesize(track, car.with_params(**truth), laps=1, seed=int(rng.integers(1 << 30)))
    test_path = write_synthetic_log(folder / "test.csv", test_session)
    # the starting vehicle file is wrong by 10-15 % in every estimated parameter
    start = car.with_params(drag_coefficient=truth["drag_coefficient"] * 1.12,
                            driveline_efficiency=truth["driveline_efficiency"] * 0.90,
                            friction_coefficient=truth["friction_coefficient"] * 1.15)
    start_path = save_vehicle(start, folder / "wrong_start.toml")
    lap = select_lap(read_log(log_path))
    return {"truth": truth, "log": log_path, "test_log": test_path, "start": start, "start_path": start_path,
            "lap": lap, "folder": folder}


@pytest.fixture(scope="module")
def objective(track, synthetic):
    return Objective(track, synthetic["start"], synthetic["lap"])


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


# ============================================================================ parameters and ranges
def test_names_aliases_and_ranges(car):
    assert [canonical_name(k) for k in ("Cd", "mu", "ETA", "u0", "u1")] == [
        "drag_coefficient", "friction_coefficient", "driveline_efficiency", "rolling_resistance_u0",
        "rolling_resistance_u1"]
    assert parse_range("drag_coefficient=0.3:0.6") == ("drag_coefficient", (0.3, 0.6))
    assert parse_range("mu=0.9:2") == ("friction_coefficient", (0.9, 2.0))
    assert check_param_names(["Cd", "downforce.cl_a_m2"]) == ["drag_coefficient", "downforce.cl_a_m2"]
    r = resolve_ranges(car, NAMES, {"Cd": (0.3, 0.6)})
    assert r == {"drag_coefficient": (0.3, 0.6), "driveline_efficiency": (0.72, 0.91),
                 "friction_coefficient": (0.9, 1.6)}
    for bad in ("drag_coefficient", "Cd=0.5:0.3", "Cd=a:b", "=1:2", "Cd=1:inf"):
        with pytest.raises(EstimationError):
            parse_range(bad)
    with pytest.raises(EstimationError, match="tyre_pressure"):
        check_param_names(["tyre_pressure"])
    with pytest.raises(EstimationError, match="twice"):
        check_param_names(["Cd", "drag_coefficient"])
    with pytest.raises(EstimationError, match="driveline_efficiency"):
        resolve_ranges(car, ["driveline_efficiency"], {"eta": (0.8, 1.2)})   # eta > 1 is not a car
    with pytest.raises(EstimationError, match="no default range"):
        resolve_ranges(car, ["mass"])


# ============================================================================ design and boundary
def test_olhs_design_is_a_seeded_latin_hypercube():
    ranges = {"a": (0.3, 0.44), "b": (0.72, 0.91), "c": (0.9, 1.6)}
    d1 = olhs_design(ranges, 200, seed=3)
    d2 = olhs_design(ranges, 200, seed=3)
    d3 = olhs_design(ranges, 200, seed=4)
    assert d1.shape == (200, 3) and np.array_equal(d1, d2) and not np.array_equal(d1, d3)
    for j, (lo, hi) in enumerate(ranges.values()):
        strata = np.floor((d1[:, j] - lo) / (hi - lo) * 200).astype(int)
        assert sorted(strata) == list(range(200))          # one sample per stratum: Latin
    assert chunk_bounds(7, 3) == [(0, 3), (3, 6), (6, 7)]


def test_lower_boundary_finds_the_valley_floor():
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 1.0, 4000)
    other = rng.uniform(0.0, 1.0, 4000)                    # the other parameters' contribution
    cost = (x - 0.37) ** 2 + 0.5 * other
    centres, bnd, counts = lower_boundary(x, cost, 0.0, 1.0)
    assert counts.sum() == 4000 and len(centres) == 25
    assert boundary_minimum(centres, bnd) == pytest.approx(0.37, abs=0.02)
    med, q25, q75 = density_estimate(x, cost, 0.05)
    assert q25 <= med <= q75 and med == pytest.approx(0.37, abs=0.1)


class _Analytic:
    """A stand-in objective: RMSE = known linear + interaction model in the coded factors."""

    def __init__(self, ranges, coef, interaction):
        self.ranges, self.coef, self.interaction = ranges, coef, interaction

    def evaluate(self, params, workers=None):
        x = {k: 2 * (np.asarray(params[k]) - lo) / (hi - lo) - 1 for k, (lo, hi) in self.ranges.items()}
        y = 10.0 + sum(c * x[k] for k, c in self.coef.items())
        (a, b), c = self.interaction
        y = y + c * x[a] * x[b]
        return y / 3.6, np.zeros_like(y)


def test_factorial_effects_are_the_classical_ones_and_small_effects_are_dropped():
    ranges = {"drag_coefficient": (0.3, 0.44), "friction_coefficient": (0.9, 1.6),
              "driveline_efficiency": (0.72, 0.91), "rolling_resistance_u0": (0.01, 0.02)}
    obj = _Analytic(ranges, {"drag_coefficient": -1.0, "friction_coefficient": 3.0, "driveline_efficiency": 1.5,
                             "rolling_resistance_u0": 0.05}, (("drag_coefficient", "friction_coefficient"), 0.5))
    ex = explore(obj, ranges, design="factorial")
    assert ex.coded.shape == (16, 4)
    eff = {r.term: r.effect_kmh for r in ex.effects.itertuples()}
    # effect = mean(high) - mean(low) = 2 b, with the sign of the slope
    assert eff["mu"] == pytest.approx(6.0) and eff["Cd"] == pytest.approx(-2.0)
    assert eff["eta"] == pytest.approx(3.0) and eff["u0"] == pytest.approx(0.1)
    assert eff["Cd x mu"] == pytest.approx(1.0) and eff["Cd x eta"] == pytest.approx(0.0, abs=1e-9)
    assert "Cd/mu" in eff and "mu/eta" in eff and "Cd/eta" in eff
    assert ex.r2 == pytest.approx(1.0)
    assert ex.keep == ["friction_coefficient", "driveline_efficiency", "drag_coefficient"]
    assert ex.drop == ["rolling_resistance_u0"]
    assert list(ex.effects["effect_kmh"].abs()) == sorted(ex.effects["effect_kmh"].abs(), reverse=True)
    # the space-filling design sees the same effects through its response surface
    ex2 = explore(obj, ranges, design="olhs", n=64, seed=1)
    eff2 = {r.term: r.effect_kmh for r in ex2.effects.itertuples()}
    assert eff2["mu"] == pytest.approx(6.0, abs=1e-6) and eff2["mu^2"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(EstimationError):
        coded_design(4, "olhs", n=10)
    with pytest.raises(EstimationError):
        coded_design(4, "taguchi")


def test_tradeoff_reports_the_combination_the_data_pin_down():
    # log-space covariance of a pair that only the ratio a/b is known of: var(log a - log b) small
    x = {"a": 0.4, "b": 0.8, "c": 1.2}
    sd_sum, sd_diff = 0.10, 0.002          # along (1, 1)/sqrt2 and (1, -1)/sqrt2 in log space
    R = np.array([[1, 1], [1, -1]]) / math.sqrt(2)
    block = R @ np.diag([sd_sum ** 2, sd_diff ** 2]) @ R.T
    cov_log = np.zeros((3, 3))
    cov_log[:2, :2] = block
    cov_log[2, 2] = 0.01 ** 2
    v = np.array(list(x.values()))
    cov = cov_log * np.outer(v, v)
    sd = np.sqrt(np.diag(cov))
    unc = Uncertainty(sd=dict(zip(x, sd)), cov=cov, corr=cov / np.outer(sd, sd), cov_log=cov_log,
                      correlation_length_m=10.0, effective_samples=100.0, rmse=0.1, jacobian=np.zeros((1, 3)))
    (t,) = tradeoffs(list(x), x, unc)
    assert t["parameters"] == ["a", "b"] and t["correlation"] > 0.99
    ident = t["identified"]
    assert ident["exponents"] == [1.0, -1.0] and ident["name"] == "a / b"
    assert ident["value"] == pytest.approx(0.5)
    assert ident["uncertainty_pct"] == pytest.approx(100 * math.sqrt(2) * sd_diff, rel=1e-6)


def test_correlation_length_of_white_and_smooth_residuals():
    rng = np.random.default_rng(1)
    white = rng.normal(size=5000)
    assert correlation_length(white, 1.0) < 3.0
    smooth = np.convolve(np.tile(white, 3), np.ones(50) / 50, mode="same")[5000:10000]
    assert 25.0 < correlation_length(smooth, 1.0) < 80.0


# ============================================================================ synthetic recovery
@pytest.mark.slow
def test_synthetic_lap_recovers_the_known_parameters(track, synthetic, capsys, numbers_shown):
    truth = synthetic["truth"]
    cal = calibrate(track, synthetic["start"], synthetic["lap"], samples=3000, seed=11)
    doc = result_json(cal)
    est = doc["estimates"]
    with numbers_shown:
        print("\nsynthetic recovery (FMU driver lap, 20 Hz, sensor noise; 3000 OLHS samples):")
        for k in NAMES:
            e = est[k]
            print(f"  {k}: truth {truth[k]:.4f}, start {cal.initial[k]:.4f}, estimate {e['value']:.4f} "
                  f"+- {e['uncertainty']:.4f} (sectors +- {e['uncertainty_sectors']:.4f}), "
                  f"error {100 * (e['value'] / truth[k] - 1):+.2f} %, best sample {e['best_sample']:.4f}, "
                  f"boundary {e['boundary_minimum']:.4f}")
        for t in doc["tradeoffs"]:
            if t["kind"] == "pair":
                i = t["identified"]
                true = np.prod([truth[p] ** x for p, x in zip(i["parameters"], i["exponents"])])
                print(f"  trade-off (corr {t['correlation']:+.2f}): {i['name']} = {i['value']:.4f} "
                      f"+- {i['uncertainty']:.4f}, truth {true:.4f}, error {100 * (i['value'] / true - 1):+.2f} %")
        print(f"  cost: {doc['cost']}")
        print(f"  correlation length {doc['correlation_length_m']:.1f} m, n_eff {doc['effective_samples']:.0f}")
    mu = est["friction_coefficient"]["value"]
    assert abs(mu / truth["friction_coefficient"] - 1) < 0.02
    pair = [t for t in doc["tradeoffs"] if t["kind"] == "pair"
            and set(t["parameters"]) == {"drag_coefficient", "driveline_efficiency"}]
    each_ok = all(abs(est[k]["value"] / truth[k] - 1) < 0.10 for k in ("drag_coefficient", "driveline_efficiency"))
    if not each_ok:
        assert pair, "Cd or eta off by more than 10 % and no trade-off reported"
    if pair:
        i = pair[0]["identified"]
        true = np.prod([truth[p] ** x for p, x in zip(i["parameters"], i["exponents"])])
        assert abs(i["value"] / true - 1) < 0.03
        assert not est["drag_coefficient"]["identifiable"] and not est["driveline_efficiency"]["identifiable"]
        assert any("trade" in w for w in doc["warnings"])
    assert doc["cost"]["calibrated_rmse_kmh"] < doc["cost"]["initial_rmse_kmh"] / 3
    assert doc["cost"]["calibrated_rmse_kmh"] <= doc["cost"]["best_sample_rmse_kmh"] + 1e-9
    for k in NAMES:
        assert 0 < est[k]["uncertainty"] < 0.05 * est[k]["value"]
        assert est[k]["range"] == list(LITERATURE_RANGES[k])
    # the design exploration ranks the paper's three above the rolling resistance
    ex = doc["design_exploration"]
    assert set(ex["keep"]) >= {"friction_coefficient", "driveline_efficiency"}
    assert ex["importance_pct"]["friction_coefficient"] > ex["importance_pct"]["rolling_resistance_u0"]
    assert {e["term"] for e in ex["effects"]} >= {"Cd", "mu", "eta", "u0", "u1", "Cd/mu", "mu/eta", "Cd/eta"}


# ============================================================================ resume, seeds, Dask
class _Killed(Exception):
    pass


@pytest.mark.slow
def test_killed_run_resumes_to_the_identical_answer(tmp_path, objective):
    ranges = {k: LITERATURE_RANGES[k] for k in NAMES}
    full = run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, run_dir=tmp_path / "full")

    def kill_after_two(k):
        if k >= 1:
            raise _Killed

    with pytest.raises(_Killed):
        run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, run_dir=tmp_path / "run",
                        on_chunk=kill_after_two, workers=1)
    assert len(list((tmp_path / "run").glob("chunk_*.npz"))) == 2
    assert not list((tmp_path / "run").glob(".*tmp"))       # nothing half written
    resumed = run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, run_dir=tmp_path / "run",
                              resume=True)
    assert resumed.chunks_loaded == 2 and resumed.chunks_computed == 2
    assert np.array_equal(resumed.samples, full.samples)
    assert np.array_equal(resumed.rmse, full.rmse) and np.array_equal(resumed.lap_time, full.lap_time)
    # delete the last chunk file, resume again: the same
    (tmp_path / "run" / "chunk_00003.npz").unlink()
    again = run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, run_dir=tmp_path / "run", resume=True)
    assert again.chunks_loaded == 3 and again.chunks_computed == 1
    assert np.array_equal(again.rmse, full.rmse)
    # a finished run resumes without computing anything
    done = run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, run_dir=tmp_path / "run", resume=True)
    assert done.chunks_computed == 0 and np.array_equal(done.rmse, full.rmse)
    # another request in the same folder is refused, naming what differs
    with pytest.raises(EstimationError, match="seed"):
        run_monte_carlo(objective, ranges, 600, seed=3, chunk_size=150, run_dir=tmp_path / "run", resume=True)
    with pytest.raises(EstimationError, match="no run to resume"):
        run_monte_carlo(objective, ranges, 600, seed=2, run_dir=tmp_path / "empty", resume=True)
    # the same seed without a run folder, in one process: the same costs bit for bit
    plain = run_monte_carlo(objective, ranges, 600, seed=2, chunk_size=150, workers=1)
    assert np.array_equal(plain.rmse, full.rmse)
    other = run_monte_carlo(objective, ranges, 600, seed=9, chunk_size=150)
    assert not np.array_equal(other.samples, full.samples)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_costs(objective):
    import distributed  # a [test] dependency: missing, the test fails

    ranges = {k: LITERATURE_RANGES[k] for k in NAMES}
    local = run_monte_carlo(objective, ranges, 300, seed=4, chunk_size=100)
    spread = run_monte_carlo(objective, ranges, 300, seed=4, chunk_size=100, dask="local")
    assert spread.chunks_computed == 3
    assert np.array_equal(local.rmse, spread.rmse) and np.array_equal(local.lap_time, spread.lap_time)
    # a scheduler address (here a cluster of this process's threads on the loopback)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                  protocol="tcp", host="127.0.0.1") as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_monte_carlo(objective, ranges, 300, seed=4, chunk_size=100, dask=cluster.scheduler_address)
    assert np.array_equal(local.rmse, remote.rmse)


def test_progress_bar_only_on_a_terminal_and_without_a_monitor_thread(capsys):
    import threading

    from lapsim.calibrate._montecarlo import _progress_bar

    assert _progress_bar(100, 0, None, "x") is None          # pytest's stderr is not a terminal
    assert _progress_bar(100, 0, False, "x") is None
    threads = threading.active_count()
    bar = _progress_bar(100, 20, True, "Monte Carlo")
    assert bar is not None and bar.n == 20
    assert threading.active_count() == threads                # qss_batch may still fork
    bar.update(80)
    bar.close()


# ============================================================================ command line
@pytest.mark.slow
def test_cli_calibrates_predicts_the_held_out_session_and_resumes(tmp_path, synthetic, capsys):
    out, js, report = tmp_path / "cal.toml", tmp_path / "est.json", tmp_path / "est.html"
    base = ["estimate", "--log", synthetic["log"], "--vehicle", synthetic["start_path"], "--track", EXAMPLE_TRACK,
            "--params", "Cd,eta,mu", "--samples", 800, "--seed", 7, "--chunk", 200, "--doe-design", "factorial",
            "--out", out, "--json", js, "--quiet"]
    code, stdout, err = run_cli(base + ["--test-log", synthetic["test_log"], "--report", report], capsys)
    assert code == 0, err
    doc = json.loads(js.read_text())
    truth = synthetic["truth"]
    calibrated = load_vehicle(out)
    for k in NAMES:
        assert getattr(calibrated, k) == pytest.approx(doc["estimates"][k]["value"], rel=1e-9)
        assert doc["estimates"][k]["initial"] == pytest.approx(getattr(synthetic["start"], k))
    assert calibrated.mass == synthetic["start"].mass          # everything else kept
    assert abs(calibrated.friction_coefficient / truth["friction_coefficient"] - 1) < 0.02
    checks = doc["checks"]
    for label in ("train", "test"):
        assert abs(checks[label]["qss_after"]["lap_time_error_pct"]) < 0.5
        assert checks[label]["qss_after"]["speed_rmse_kmh"] < checks[label]["qss_before"]["speed_rmse_kmh"] / 3
        assert "fmu_after" in checks[label] and "error" not in checks[label]["fmu_after"], checks[label]
        assert abs(checks[label]["fmu_after"]["lap_time_error_pct"]) < 1.0
    assert doc["cost"]["initial_rmse_kmh"] > doc["cost"]["calibrated_rmse_kmh"]
    assert doc["inputs"]["test_log"] == str(synthetic["test_log"])
    assert doc["design_exploration"]["design"] == "factorial" and doc["design_exploration"]["runs"] == 32
    text = report.read_text()
    assert text.count("data:image/png;base64,") >= 4     # Fig. 6 cloud, Pareto, (trade-off), speed trace
    assert "Fig. 6" in text and "Fig. 5" in text
    assert "drag_coefficient:" in stdout and "speed_rmse_kmh:" in stdout and "test qss after" in stdout
    run_dir = tmp_path / "cal.estimate-run"
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["seed"] == 7 and manifest["n_samples"] == 800 and len(list(run_dir.glob("chunk_*.npz"))) == 4

    # a killed run: its last chunk lost; --resume gives the identical document; so does a rerun
    (run_dir / "chunk_00003.npz").unlink()
    (run_dir / "chunk_00002.npz").unlink()
    js2 = tmp_path / "est2.json"
    resumed = [a if a != js else js2 for a in base] + ["--resume", "--no-fmu"]
    code, _, err = run_cli(resumed, capsys)
    assert code == 0, err
    first, second = json.loads(js.read_text()), json.loads(js2.read_text())
    for key in ("estimates", "correlation", "tradeoffs", "cost", "monte_carlo", "refinement", "design_exploration"):
        assert first[key] == second[key], key
    assert first["checks"]["train"]["qss_after"] == second["checks"]["train"]["qss_after"]


@pytest.mark.slow
def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, synthetic, capsys):
    out, js = tmp_path / "c.toml", tmp_path / "c.json"
    base = ["estimate", "--log", synthetic["log"], "--vehicle", synthetic["start_path"], "--track", EXAMPLE_TRACK,
            "--samples", 100, "--doe-runs", 0, "--no-fmu", "--quiet", "--out", out, "--json", js]
    cases = [
        (["--range", "drag_coefficient=0.6:0.3"], "low < high"),
        (["--range", "eta=0.5:1.5"], "driveline_efficiency"),
        (["--params", "Cd,tyre_pressure"], "tyre_pressure"),
        (["--samples", 5], "--samples"),
        (["--resume"], "no run to resume"),
        (["--lap", "99"], "no lap 99"),
        (["--dask", "tcp://127.0.0.1:9"], "Dask scheduler"),
        (["--params", "auto"], "--doe-runs"),
    ]
    for extra, needle in cases:
        code, _, err = run_cli(base + extra, capsys)
        assert code == 2, (extra, err)
        assert len(err.strip().splitlines()) == 1 and needle in err, (extra, err)
        assert not out.exists() and not js.exists()
    code, _, err = run_cli(["estimate", "--log", tmp_path / "missing.csv", "--vehicle", EXAMPLE_VEHICLE,
                            "--out", out], capsys)
    assert code == 2 and "missing.csv" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(base[:-4] + ["--out", out, "--json", out], capsys)
    assert code == 2 and "different files" in err


@pytest.mark.skipif(not FUJI.exists(), reason=f"real Fuji log not found at {FUJI_DIR}")
@pytest.mark.slow
def test_cli_real_fuji_super_fj_lap(tmp_path, capsys, numbers_shown):
    out, js, report = tmp_path / "sfj.toml", tmp_path / "sfj.json", tmp_path / "sfj.html"
    code, stdout, err = run_cli(["estimate", "--log", FUJI, "--vehicle", SUPERFJ, "--track-from-log",
                                 "--samples", 3000, "--seed", 1, "--range", "drag_coefficient=0.3:1.1",
                                 "--range", "friction_coefficient=0.9:2.2", "--quiet",
                                 "--out", out, "--json", js, "--report", report], capsys)
    assert code == 0, err
    doc = json.loads(js.read_text())
    est, train = doc["estimates"], doc["checks"]["train"]
    with numbers_shown:
        print("\nFuji Super FJ lap 1:57.476, calibrated on itself (QSS, track from the log, 3000 samples):")
        for k, e in est.items():
            print(f"  {k}: {e['value']:.4f} +- {e['uncertainty']:.4f} (sectors +- {e['uncertainty_sectors']:.4f}),"
                  f" start {e['initial']}, range {e['range']}, at bound: {e['at_bound']}, "
                  f"identifiable: {e['identifiable']}")
        for t in doc["tradeoffs"]:
            if t["kind"] == "pair":
                i = t["identified"]
                print(f"  trade-off (corr {t['correlation']:+.2f}): {i['name']} = {i['value']:.4f} "
                      f"+- {i['uncertainty']:.4f}")
        for key in ("qss_before", "qss_after", "fmu_after"):
            m = train[key]
            print(f"  {key}: " + (m["error"] if "error" in m else
                                  f"lap time {m['lap_time_simulated_s']:.3f} s vs {m['lap_time_measured_s']:.3f} s "
                                  f"({m['lap_time_error_pct']:+.3f} %), speed RMSE {m['speed_rmse_kmh']:.2f} km/h"))
        print(f"  correlation length {doc['correlation_length_m']:.0f} m, n_eff {doc['effective_samples']:.0f}")
        print("  design exploration keeps: " + ", ".join(doc["design_exploration"]["keep"]))
    assert doc["inputs"]["lap_time_measured_s"] == pytest.approx(117.476, abs=0.05)
    assert train["qss_after"]["speed_rmse_kmh"] < 0.7 * train["qss_before"]["speed_rmse_kmh"]
    assert abs(train["qss_after"]["lap_time_error_pct"]) < abs(train["qss_before"]["lap_time_error_pct"])
    assert abs(train["qss_after"]["lap_time_error_pct"]) < 1.0
    for k, e in est.items():
        lo, hi = e["range"]
        assert lo <= e["value"] <= hi and e["uncertainty"] > 0 and math.isfinite(e["uncertainty"])
    assert 1.0 < est["friction_coefficient"]["value"] < 2.0
    load_vehicle(out)
    assert report.read_text().count("data:image/png;base64,") >= 3


@pytest.mark.slow
def test_bench_script_runs(tmp_path):
    env = {**os.environ, "LAPSIM_CACHE_DIR": str(tmp_path)}
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_estimate"), "--samples", "200",
                          "--repeat", "1"], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "Monte Carlo, 200 laps" in res.stdout and "estimate end to end" in res.stdout


def test_olhs_is_an_exact_latin_hypercube_as_even_as_random_cd(tmp_path):
    from scipy.stats import qmc

    from lapsim.calibrate import unit_olhs

    unit = unit_olhs(3, 150, seed=5, cache_dir=tmp_path)
    assert unit.shape == (150, 3) and np.all((unit >= 0) & (unit < 1))
    for column in unit.T:                       # one point in every one of the n strata
        assert np.array_equal(np.sort(np.floor(column * 150).astype(int)), np.arange(150))
    # far more even than a plain LHS, about as even as scipy's random-cd optimisation at this
    # small n (better from a few hundred points: module docstring), in milliseconds
    plain = [qmc.discrepancy(qmc.LatinHypercube(d=3, rng=np.random.default_rng(s)).random(150), method="CD")
             for s in range(5)]
    optimized = qmc.LatinHypercube(d=3, optimization="random-cd", rng=np.random.default_rng(5)).random(150)
    cd = qmc.discrepancy(unit, method="CD")
    assert cd < 0.4 * np.median(plain)
    assert cd < 1.5 * qmc.discrepancy(optimized, method="CD")
    # cached in the folder given, and the cached design is the same design
    assert len(list(tmp_path.glob("olhs-d3-n150-*.npy"))) == 1
    assert np.array_equal(unit_olhs(3, 150, seed=5, cache_dir=tmp_path), unit)
    assert np.array_equal(unit_olhs(3, 150, seed=5, cache_dir="off"), unit)
    assert not np.array_equal(unit_olhs(3, 150, seed=6, cache_dir="off"), unit)
