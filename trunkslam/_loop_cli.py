"""Subcommands that join the packages: ``run``, ``repeatability``, ``sweep``, ``demo``."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the closed-loop subcommands to the ``trunkslam`` parser."""
    p = run_parser = subparsers.add_parser(
        "run", help="simulate (or reuse) a run, or read a recorded one, detect trunks, run SLAM, write a report",
        description="Simulate a traversal of a scene (or reuse a run directory with --run, or read a recorded "
                    "sequence with --images or --bag), detect the trunks "
                    "on every frame, stream odometry and detections through the SLAM back ends and write, "
                    "into --out, each back end's trajectory.tum, ground_truth.tum, landmarks.csv and "
                    "metrics.json (OUT/ekf/, OUT/gtsam/), summary.json, and report.md with its plots.")
    _scene_args(p, "output folder: the simulated run (OUT/run/), the detection cache (OUT/detections/), one "
                   "folder per back end, summary.json, report.md and its PNG plots")
    p.add_argument("--detector", default="edgeflow", choices=("edgeflow", "gabor", "asmar", "oracle"),
                   help="trunk detector (default edgeflow); oracle: the run's true trunk bases, with the "
                        "errors of --pixel-sigma and the --oracle-* options")
    p.add_argument("--backend", default="both", choices=("ekf", "gtsam", "both"),
                   help="SLAM back end to run (default both)")
    p.add_argument("--association", default="auto", choices=("auto", "known"),
                   help="auto (default): the back ends associate detections to landmarks; known: they are "
                        "handed the true tree ids (oracle only)")
    p.add_argument("--pixel-sigma", type=float, default=None, metavar="PX",
                   help="base-point noise sigma the back ends assume, pixels (default: the loop's); with the "
                        "oracle also the noise added to its bases")
    p.add_argument("--oracle-dropout", type=float, default=0.0, metavar="P",
                   help="oracle: probability of missing a trunk in a frame (default 0)")
    p.add_argument("--oracle-false-alarms", type=float, default=0.0, metavar="N",
                   help="oracle: mean number of false alarms per frame (default 0)")
    p.add_argument("--oracle-model", default=None, metavar="JSON",
                   help="oracle: draw the errors from this measured detector-error model "
                        "(trunkslam-detector-errors/1, benchmarks/fit_error_model.py) in place of the "
                        "--oracle-* errors; --pixel-sigma is then only what the back ends assume")
    p.add_argument("--color-model", default=None, metavar="JSON",
                   help="colour model JSON (default: the scene's packaged model if it has one, else the "
                        "shipped one)")
    p.add_argument("--no-batch", action="store_true", help="gtsam: skip the final batch optimisation")
    p.add_argument("--bearing-only", action="store_true",
                   help="drop the flat-ground range of the trunk bases (bearings only)")
    p.add_argument("--range-bias-sigma", type=float, default=None, metavar="M",
                   help="gtsam: prior sigma of each landmark's range bias, metres (default: the loop's 0.5; "
                        "0: the plain graph, no range biases)")
    p.add_argument("--loop-closure", action="store_true",
                   help="gtsam, auto association: add the loop closure by map registration "
                        "(slam.LoopClosureParams defaults; off by default; in a dense stand such as forest "
                        "its defaults merge wrong trees of the grid: leave it off there)")
    p.add_argument("--drop-border-trunks", action="store_true",
                   help="real detectors: drop the trunks cut by the image border (one side is the border "
                        "column, so the base is biased) for both back ends; by default only the EKF drops "
                        "them and gtsam keeps them (LoopParams.border_trunks)")
    p.add_argument("--loop-preset", choices=("default", "dense-stand"), default="default",
                   help="the loop's settings: default (LoopParams()) or dense-stand (LoopParams.dense_stand(), for "
                        "stands whose trees are a few metres apart such as forest: only detections within 20 m "
                        "go to the back ends, the graph has no range bias per landmark, and the maps leave out "
                        "landmarks seen fewer than 8 times or whose ranges miss them by over 0.8 m, and gtsam's "
                        "those whose bearings alone place them elsewhere or that copy a nearer landmark); the "
                        "options below change either")
    p.add_argument("--max-detection-range", type=float, default=None, metavar="M",
                   help="own association with ranges: hand the back ends only detections within M metres of "
                        "flat-ground range (default: every detection; 20 with --loop-preset dense-stand)")
    p.add_argument("--view", action="store_true",
                   help="stream each frame with its detections, the trajectories, the landmarks (2-sigma "
                        "ellipses) and the true trees to a Rerun viewer (pip install 'trunkslam[view]')")
    p.add_argument("--view-save", default=None, metavar="FILE.rrd",
                   help="save the live view's recording to this file (without --view: no viewer is started)")
    from trunkslam._recorded_cli import add_recorded_args

    add_recorded_args(p)
    p.set_defaults(func=_cmd_run)

    p = subparsers.add_parser(
        "repeatability", help="per-tree detection rate, base and bearing errors vs range/angle",
        description="Simulate a traversal of a scene (or reuse a run directory with --run), detect the trunks "
                    "on every frame and measure, for every true tree in the frames where it is salient, the "
                    "detection rate, the base-point error (px) and the bearing error (deg) against range and "
                    "viewing angle; write repeatability.json, repeatability.md and repeatability.png to --out.")
    _scene_args(p, "output folder: the simulated run (OUT/run/), the detection cache (OUT/detections/) and "
                   "repeatability.json, .md, .png")
    p.add_argument("--detector", default="edgeflow", choices=("edgeflow", "gabor", "asmar"),
                   help="trunk detector (default edgeflow)")
    p.add_argument("--color-model", default=None, metavar="JSON",
                   help="colour model JSON (default: the scene's packaged model if it has one, else the "
                        "shipped one)")
    p.set_defaults(func=_cmd_repeatability)

    p = subparsers.add_parser(
        "sweep", help="grid of closed-loop runs (joblib locally, or a Dask cluster)",
        description="Run the closed loop over a grid of scenes x seeds x detectors x pixel-noise levels read "
                    "from a TOML file (each job's back ends from its 'backends' list), locally with joblib "
                    "or on a Dask cluster; write one row per job and back end to OUT/sweep.csv and the mean "
                    "ATE against the pixel noise to OUT/sweep.png.")
    p.add_argument("config", help="sweep TOML: scenes, seeds, detectors, backends, pixel_sigma_px, frames, size")
    p.add_argument("--out", required=True,
                   help="output folder: sweep.csv, sweep.png and the rendered runs (OUT/runs/)")
    p.add_argument("--jobs", type=int, default=1, help="local worker processes (joblib; default 1)")
    p.add_argument("--dask", default=None, metavar="ADDRESS", help="Dask scheduler, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_sweep)

    p = subparsers.add_parser(
        "demo", help="the quick start: a short park loop, edgeflow, both back ends",
        description="The quick start: `trunkslam run` on a short loop of the park scene with the edgeflow "
                    "detector and both back ends; the report is OUT/report.md.")
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo), as for `trunkslam run`")
    p.add_argument("--frames", type=int, default=300, help="frames of the park loop (default 300)")
    p.add_argument("--size", default="640x480", help="image size WIDTHxHEIGHT (default 640x480)")
    p.set_defaults(func=_cmd_demo, run_parser=run_parser)


def _scene_args(p, out_help: str) -> None:
    p.add_argument("--scene", default=None,
                   help="built-in scene name (see `trunkslam scenes`) or a TOML spec path (default park; "
                        "ignored with --run)")
    p.add_argument("--run", default=None, metavar="RUN_DIR",
                   help="reuse this simulator run directory instead of simulating")
    p.add_argument("--frames", type=int, default=None,
                   help="number of frames to simulate (default: the scene's; ignored with --run)")
    p.add_argument("--seed", type=int, default=None,
                   help="simulation seed (default: the scene's; ignored with --run); also the seed of the "
                        "oracle's noise (default 0)")
    p.add_argument("--size", default=None,
                   help="image size WIDTHxHEIGHT, e.g. 640x480 (default: the scene's; ignored with --run)")
    p.add_argument("--out", required=True, help=out_help)
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _size(s):
    if s is None:
        return None
    try:
        w, h = (int(v) for v in str(s).lower().split("x"))
    except ValueError:
        raise ValueError(f"--size: expected WIDTHxHEIGHT such as 640x480, got {s!r}") from None
    return w, h


def _prepare_run(args, out: Path):
    """The run directory to use: ``--run``, or ``OUT/run`` (simulated now, or reused if complete)."""
    from scenes import load_scene
    from sim import read_run, simulate

    if args.run:
        return read_run(args.run)
    spec = load_scene(args.scene or "park")  # a bad scene is refused before any work starts
    size = _size(args.size)
    run_dir = out / "run"
    if (run_dir / "run.json").exists():     # a finished simulation of an interrupted call: reuse it
        run = read_run(run_dir)
        want_frames = args.frames if args.frames is not None else spec.traversal.frames
        want_seed = args.seed if args.seed is not None else spec.seed
        same = (run.n_frames == want_frames and run.seed == want_seed and run.scene.get("name") == spec.name
                and (size is None or (run.camera.width, run.camera.height) == size))
        if same:
            print(f"reusing {run_dir}", file=sys.stderr)
            return run
        raise ValueError(f"{run_dir} holds another run ({run!r}); choose another --out or remove it")
    simulate(spec, run_dir, frames=args.frames, size=size, seed=args.seed, force=False,
             progress=not args.quiet)
    return read_run(run_dir)


def _loop_params(args):
    from slam import SlamParams
    from trunkslam._closed_loop import LoopParams
    from trunkslam._loop_params import DENSE_STAND_MAX_RANGE_M, dense_stand_slam
    from trunkslam._oracle import OracleParams

    backends = ("ekf", "gtsam") if args.backend == "both" else (args.backend,)
    oracle_sigma = args.pixel_sigma if (args.pixel_sigma is not None and args.detector == "oracle") else 0.0
    from dataclasses import replace

    model = getattr(args, "oracle_model", None)
    if model is not None:
        if args.detector != "oracle":
            raise ValueError(f"--oracle-model: needs --detector oracle, got --detector {args.detector}")
        if args.oracle_dropout or args.oracle_false_alarms:
            raise ValueError("--oracle-model: the model gives the misses and false alarms; drop --oracle-dropout "
                             "and --oracle-false-alarms")
        oracle = OracleParams.measured(model)
    else:
        oracle = OracleParams(pixel_sigma_px=oracle_sigma, dropout=args.oracle_dropout,
                              false_alarms_per_frame=args.oracle_false_alarms)

    obs = replace(LoopParams().observation, use_range=not args.bearing_only,   # the loop's defaults, changed
                  **({} if args.pixel_sigma is None else {"pixel_sigma_px": max(args.pixel_sigma, 0.25)}))
    dense = getattr(args, "loop_preset", "default") == "dense-stand"
    slam = dense_stand_slam(args.bearing_only) if dense else SlamParams.closed_loop(bearing_only=args.bearing_only)
    preset = LoopParams.dense_stand() if dense else LoopParams()   # every setting no option below changes
    max_range = getattr(args, "max_detection_range", None)
    if dense and max_range is None:
        max_range = DENSE_STAND_MAX_RANGE_M
    rb = getattr(args, "range_bias_sigma", None)
    if rb is not None:
        if not (math.isfinite(rb) and rb >= 0):
            raise ValueError(f"--range-bias-sigma: expected a sigma >= 0 in metres (0: no range biases), got {rb}")
        slam = replace(slam, graph=replace(slam.graph, range_bias_sigma_m=None if rb == 0 else float(rb)))
    if getattr(args, "loop_closure", False):
        if backends != ("gtsam",) or args.association != "auto":
            raise ValueError(f"--loop-closure: only with --backend gtsam --association auto (the EKF cannot "
                             f"apply merges), got --backend {args.backend} --association {args.association}")
        from slam._loop_closure import LoopClosureParams
        slam = replace(slam, association=replace(slam.association, loop_closure=LoopClosureParams()))
    return replace(preset, detector=args.detector, backends=backends, association=args.association,
                   oracle=oracle,
                   observation=obs, slam=slam, seed=args.seed or 0, final_batch=not args.no_batch,
                   max_detection_range_m=max_range,
                   **({"border_trunks": ()} if getattr(args, "drop_border_trunks", False) else {}))


def _color_model(path):
    if path is None:
        return None
    from landmarks import ColorModel
    return ColorModel.load(path)


def _cmd_run(args) -> int:
    from trunkslam._closed_loop import closed_loop
    from trunkslam._report import consistency_warnings, metrics_table, write_report

    from scenes._outdir import check_output_dir

    params = _loop_params(args)              # bad options are refused before any work starts
    cm = _color_model(args.color_model)
    view = _view(args)
    from trunkslam._recorded_cli import recorded_sequence

    sequence = recorded_sequence(args, progress=not args.quiet)
    out = check_output_dir(args.out)
    if sequence is not None:
        return _run_sequence(sequence, params, out, cm, args, view)
    run = _prepare_run(args, out)
    t0 = time.perf_counter()
    view = _start_view(view, args, run)
    result = closed_loop(run, params, out, color_model=cm, progress=not args.quiet, view=view)
    if view is not None:
        view.close()
    report = write_report(run, result, out)
    print(metrics_table(result))
    for line in consistency_warnings(result):
        print(line, file=sys.stderr)
    print(f"\nreport: {report}  ({time.perf_counter() - t0:.1f} s after simulation)")
    return 0


def _view(args):
    """Check the live view's options and that the Rerun SDK is there, before any work."""
    if args.view_save is not None:
        p = Path(args.view_save)
        if p.suffix != ".rrd" or p.is_dir() or not p.parent.is_dir():
            raise ValueError(f"--view-save: expected a new or old .rrd file in an existing folder, got {p}")
    if not (args.view or args.view_save):
        return None
    from trunkslam._view import require_rerun

    require_rerun()
    return True


def _start_view(view, args, run):
    if view is None:
        return None
    from trunkslam._view import RerunView

    v = RerunView(spawn=args.view, save=args.view_save)
    v.start(run)
    return v


def _run_sequence(seq, params, out: Path, cm, args, view=None) -> int:
    from trunkslam._closed_loop import closed_loop
    from trunkslam._report import consistency_warnings, write_sequence_report

    t0 = time.perf_counter()
    view = _start_view(view, args, seq)
    result = closed_loop(seq, params, out, color_model=cm, progress=not args.quiet, view=view)
    if view is not None:
        view.close()
    report = write_sequence_report(seq, result, out)
    for name, r in result.backends.items():
        m = r.metrics
        ate = "" if seq.poses is None else f", ATE {m['ate_rmse_m']:.3f} m"
        print(f"{name}: {m['landmarks']} landmarks{ate}")
    for line in consistency_warnings(result):
        print(line, file=sys.stderr)
    print(f"\nreport: {report}  ({time.perf_counter() - t0:.1f} s)")
    return 0


def _cmd_repeatability(args) -> int:
    from landmarks._repeatability import repeatability_summary, sightings, write_repeatability
    from trunkslam._closed_loop import LoopParams, detect_run

    from scenes._outdir import check_output_dir

    cm = _color_model(args.color_model)
    out = check_output_dir(args.out)
    run = _prepare_run(args, out)
    dets, _ = detect_run(run, LoopParams(detector=args.detector, backends=("ekf",)), out, color_model=cm,
                         progress=not args.quiet)
    from tqdm import tqdm

    per_frame = tqdm([d.trunks for d in dets], desc="score sightings", unit="frame", disable=args.quiet,
                     leave=False)
    records = sightings(run, per_frame)
    summary = repeatability_summary(records)
    md = write_repeatability(out, summary, records,
                             title=f"Repeatability of the {args.detector} detector: scene "
                                   f"{run.scene.get('name', '?')}, seed {run.seed}, {run.n_frames} frames")
    print(json.dumps(summary["overall"], indent=1))
    print(f"report: {md}")
    return 0


def _cmd_sweep(args) -> int:
    from trunkslam._sweep import load_sweep_config, run_sweep

    from scenes._outdir import check_output_dir

    cfg = load_sweep_config(args.config)
    if args.jobs < 1:
        raise ValueError(f"--jobs: expected an integer >= 1, got {args.jobs}")
    check_output_dir(args.out)
    rows = run_sweep(cfg, args.out, jobs=args.jobs, dask_address=args.dask, progress=not args.quiet)
    print(f"{len(rows)} rows -> {Path(args.out) / 'sweep.csv'}, plot {Path(args.out) / 'sweep.png'}")
    return 0


def _cmd_demo(args) -> int:
    t0 = time.perf_counter()
    # the demo is `trunkslam run` with fixed choices: parse them with run's own parser and defaults
    ns = args.run_parser.parse_args(["--scene", "park", "--frames", str(args.frames), "--size", args.size,
                                     "--out", args.out, "--detector", "edgeflow", "--backend", "both"])
    status = _cmd_run(ns)
    print(f"demo finished in {time.perf_counter() - t0:.0f} s; outputs in {args.out}")
    return status
