"""``lapsim estimate``: calibrate vehicle parameters on a logged lap."""

from __future__ import annotations

import json

from lapsim.errors import LapsimError

from ._common import (add_subcommand, check_ds, check_gaps, check_output_paths, circuit_notes, console_of,
                      lap_choice, lap_from_log, log_from_file, progress_printer, refuse_empty, required_channels,
                      track_for, vehicle_from_file, write_outputs)


def add_parser(commands) -> None:
    """The ``estimate`` subcommand: its options, and :func:`run` to run it."""
    est = add_subcommand(commands, "estimate", "calibrate Cd, eta, mu (or others) on a logged lap: DOE, OLHS Monte "
                                                "Carlo, least squares, uncertainties, train/test")
    est.add_argument("--log", required=True, help="training log (AiM / MoTeC / plain CSV)")
    est.add_argument("--vehicle", required=True, help="vehicle TOML to start from")
    where = est.add_mutually_exclusive_group()
    where.add_argument("--track", default=None, help="circuit file (default: the circuit from the log)")
    where.add_argument("--track-from-log", action="store_true", help="build the circuit from the log's GPS (default)")
    est.add_argument("--lap", default="fastest", help="'fastest' or a lap number (default fastest)")
    est.add_argument("--params", default="drag_coefficient,driveline_efficiency,friction_coefficient",
                     help="comma-separated parameters to estimate (vehicle fields, effect.param, Cd/mu/eta/u0/u1), "
                          "or 'auto' for those the design exploration keeps")
    est.add_argument("--samples", type=int, default=10000, help="Monte Carlo samples (default 10000)")
    est.add_argument("--seed", type=int, default=0, help="seed of the designs (default 0)")
    est.add_argument("--range", action="append", metavar="NAME=LO:HI",
                     help="parameter range, e.g. drag_coefficient=0.3:0.6 (repeatable)")
    est.add_argument("--dask", default=None, metavar="ADDR|local",
                     help="spread the chunks over a Dask cluster: tcp://host:8786, or 'local' for a LocalCluster")
    est.add_argument("--resume", action="store_true", help="continue the run in the run folder (same request)")
    est.add_argument("--run-dir", default=None, help="run folder (default: <out stem>.estimate-run next to --out)")
    est.add_argument("--chunk", type=int, default=None, help="samples per chunk (default: N/2, at most 2500)")
    est.add_argument("--doe-runs", type=int, default=128, help="design-exploration runs (0: skip it)")
    est.add_argument("--doe-design", default="olhs", choices=["olhs", "factorial"],
                     help="design exploration: space-filling OLHS of --doe-runs runs, or the two-level full factorial")
    est.add_argument("--test-log", default=None, help="held-out log to predict with the calibrated car")
    est.add_argument("--test-lap", default="fastest", help="lap of --test-log (default fastest)")
    est.add_argument("--test-track", default=None,
                     help="circuit of --test-log (default: --track if given, else from the test log)")
    est.add_argument("--ds", type=float, default=1.0, help="grid step, m")
    est.add_argument("--no-fmu", action="store_true", help="skip the final check through the FMU driver lap")
    est.add_argument("--quiet", action="store_true", help="no progress bar and no progress messages")
    est.add_argument("--allow-gaps", action="store_true",
                     help="calibrate on a lap with gaps of more than 2 s in the speed (left out of the fit)")
    est.add_argument("--out", required=True, help="calibrated vehicle TOML to write")
    est.add_argument("--json", default=None, help="write the estimates, uncertainties and checks as JSON here")
    est.add_argument("--report", default=None, help="write an HTML report here (figures embedded)")
    est.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    from lapsim.analysis import compare_lap
    from lapsim.calibrate import calibrate, check_resumable, parse_range, report_html, result_json, train_test_checks
    from lapsim.logs import track_from_log
    from lapsim.solvers.qss import solve_qss
    from lapsim.model import load_track
    from lapsim.model import dumps_toml, vehicle_from_dict, vehicle_to_dict

    check_ds(args.ds)
    if args.test_track and not args.test_log:
        raise LapsimError("--test-track needs --test-log")
    ranges = dict(parse_range(item) for item in args.range or [])
    params = args.params.strip()
    params = "auto" if params.lower() == "auto" else [p for p in params.split(",") if p.strip()]
    if args.doe_runs < 0 or (params == "auto" and args.doe_runs == 0):
        raise LapsimError("--doe-runs must be >= 0, and > 0 with --params auto")
    input_paths = {"--log": args.log, "--vehicle": args.vehicle, "--track": args.track,
                   "--test-log": args.test_log, "--test-track": args.test_track}
    refuse_empty(args, "--run-dir")
    check_output_paths({"--out": args.out, "--json": args.json, "--report": args.report}, input_paths)
    run_dir = Path(args.run_dir) if args.run_dir else Path(args.out).with_name(Path(args.out).stem + ".estimate-run")
    if run_dir.exists() and not run_dir.is_dir():
        raise LapsimError(f"--run-dir {run_dir} exists and is not a folder")
    # the run folder holds caches only; a probe file in it checks that it can be written
    check_output_paths({"--run-dir": run_dir / "manifest.json"}, input_paths)
    if args.resume:
        check_resumable(run_dir)

    log = log_from_file(args, args.log)
    lap = lap_from_log(args, log, lap_choice(args.lap), args.log)
    vehicle = vehicle_from_file(args, args.vehicle)
    track, track_source = track_for(args, lap)
    check_gaps(args, lap, args.log, required_channels(track_source), refuse=True)
    circuit_notes(args, lap, track)
    test = None
    if args.test_log:
        test_lap = lap_from_log(args, log_from_file(args, args.test_log), lap_choice(args.test_lap, "--test-lap"),
                                args.test_log)
        if args.test_track:
            test_track = load_track(args.test_track).resampled(args.ds)
        elif args.track:
            test_track = track
        else:
            test_track = track_from_log(test_lap, ds=args.ds)
        check_gaps(args, test_lap, args.test_log, ("speed",), refuse=False)
        circuit_notes(args, test_lap, test_track)
        test = (test_track, test_lap)

    quiet = args.quiet
    # the warnings show once the first Monte Carlo chunk is in: the cluster and the run folder work
    say = progress_printer(args, "lapsim estimate", quiet=quiet, flush=False)
    cal = calibrate(track, vehicle, lap, params=params, ranges=ranges, samples=args.samples, seed=args.seed,
                    chunk_size=args.chunk, run_dir=run_dir, resume=args.resume, dask=args.dask,
                    progress=False if quiet else None, explore=args.doe_runs > 0, doe_design=args.doe_design,
                    doe_runs=max(args.doe_runs, 1), log=say, on_chunk=lambda _chunk: console_of(args).flush())
    say("train/test checks (QSS" + (")" if args.no_fmu else ", FMU driver)"))
    checks, notes = train_test_checks(vehicle, cal.vehicle, (track, lap), test, fmu=not args.no_fmu, ds=args.ds)
    inputs = {"log": str(args.log), "lap": lap.number, "lap_time_measured_s": lap.lap_time,
              "vehicle": str(args.vehicle), "track": track_source, "ds_m": args.ds,
              "test_log": str(args.test_log) if args.test_log else None,
              "test_lap": test[1].number if test else None}
    doc = result_json(cal, checks, inputs=inputs, extra_warnings=console_of(args).said + notes)

    # everything is rendered before the first file is written: a failure writes nothing
    header = [f"# calibrated by lapsim estimate from {Path(args.log).name} lap {lap.number} "
              f"({lap.lap_time:.3f} s), seed {args.seed}, {args.samples} samples"]
    for k, e in doc["estimates"].items():
        header.append(f"#   {k} = {e['value']:.6g} +- {e['uncertainty']:.2g} (1 sigma)"
                      + ("" if e["identifiable"] else "  [trades with another parameter]"))
    toml_text = "\n".join(header) + "\n" + dumps_toml(vehicle_to_dict(cal.vehicle))
    import tomllib

    vehicle_from_dict(tomllib.loads(toml_text), source=str(args.out))   # it reads back
    json_text = json.dumps(doc, indent=2) + "\n" if args.json else None
    report_text = None
    if args.report:
        comparison = compare_lap(lap, solve_qss(track, cal.vehicle), ds=args.ds, track_length=track.length)
        report_text = report_html(cal, doc, comparison=comparison,
                                  title=f"lapsim estimate: {vehicle.name} on {Path(args.log).name} lap {lap.number}",
                                  parameters={**inputs, "parameters": ", ".join(cal.names),
                                              "samples": args.samples, "seed": args.seed,
                                              "run folder": str(run_dir)})
    write_outputs([(args.out, toml_text), (args.json, json_text), (args.report, report_text)])

    for k, e in doc["estimates"].items():
        flag = "" if e["identifiable"] else "  (not identifiable individually)"
        print(f"{k}: {e['value']:.5g} +- {e['uncertainty']:.2g}{flag}")
    for t in doc["tradeoffs"]:
        if t["kind"] == "pair":
            i = t["identified"]
            print(f"identified: {i['name']} = {i['value']:.5g} +- {i['uncertainty']:.2g}")
    c = doc["cost"]
    before = f"{c['initial_rmse_kmh']:.3f} -> " if c["initial_rmse_kmh"] is not None else ""
    print(f"speed_rmse_kmh: {before}{c['calibrated_rmse_kmh']:.3f}")
    for label, entry in doc["checks"].items():
        for key in ("qss_before", "qss_after", "fmu_after"):
            m = entry.get(key)
            if m and "error" not in m:
                print(f"{label} {key.replace('_', ' ')}: lap_time_error_pct {m['lap_time_error_pct']:+.3f}, "
                      f"speed_rmse_kmh {m['speed_rmse_kmh']:.3f}")
    console_of(args).warn_all(doc["warnings"])
    return 0
