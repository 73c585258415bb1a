"""Closed loop over many seeds: per seed, the limit, the oracle's bases, edgeflow and odometry alone.

For one scene (``park``, 600 frames; ``forest``, 640 frames, at 640x480) and a list of seeds, each seed runs

- **limit**: the oracle's bases without noise and the true tree ids, gtsam on the plain graph
  (``LoopParams(detector="oracle", association="known", backends=("gtsam",), slam=SlamParams.ranged())``,
  as ``bench_closed_loop.py``);
- **oracle**: the oracle's bases with 2 px noise and the pipeline's own association, both back ends
  (the loop's defaults otherwise, the sweep's ``oracle`` job at 2 px);
- **oracle, true ids** (``oracle_known_gtsam``): the same bases (the same noise draw) with the true tree ids,
  gtsam with the oracle run's settings otherwise: the oracle run against it is what the own association
  costs, it against the limit what the 2 px of noise cost (with the true ids every detection is handed over:
  ``max_detection_range_m`` of the forest's preset applies to the own association only);
- **edgeflow**: the loop's defaults, both back ends;
- **odometry** alone (the dead-reckoned trajectory of the same run);
- with ``--oracle-model FILE``, **measured**: the measured oracle, whose errors are drawn from a fitted
  detector-error model (``OracleParams.measured``, ``benchmarks/fit_error_model.py``), with the pipeline's
  own association, both back ends; its results are cached per model file, beside the others, and
  ``SCENE_measured.md`` sets it beside edgeflow seed by seed (does the model predict edgeflow's result?).

The own-association runs (oracle, edgeflow) take the scene's preset of the loop, :data:`SCENE_LOOP_PRESET`
(``LoopParams.dense_stand()`` on ``forest``).

Each run's ATE is given in metres and as ratios to odometry and to the limit, with its map RMSE, its spurious
landmarks and where its error starts to grow (:func:`error_onset`). The summary gives the mean, median and
worst over the reporting seeds; seeds some choice was tuned on (:data:`TUNING_SEEDS`) and seeds reported on
before (:data:`EARLIER_SEEDS`) are tabled but kept out of it.

Error onset: the online position error e(t) (the current pose's estimate after each frame) against the
limit's online error l(t); the onset is the first time from which e > max(factor l, floor) holds for at
least ``hold`` seconds without a break (defaults 2x, 0.2 m, 5 s). The floor keeps errors of a few
centimetres, where the limit is near zero, from counting. None when it never happens.

Revisit (:func:`revisit_frame`, from the true poses of the seed's render in ``--out/runs/``): the first
frame within 2 m of a pose at least 20 m of path earlier, heading within 45 degrees of it (the camera sees
again what it saw then; the crossing of a figure eight does not count). Per run, the online error before it
is the mean over the 2 s before that frame, the error after it the mean over the 2 s that start 2 s after it
(the time to see the earlier trees again and pair them); the revisit lowers the error when after < before
(:class:`RevisitParams`). Without a render on disk, or a path that never returns, the columns are empty.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_seeds.py --scene park --seeds 100:110 --jobs 2
    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_seeds.py --scene forest --seeds 100:110 --dask tcp://HOST:8786

Renders, detections and each seed's results are kept in ``--out`` (``runs/``, ``detections/``,
``seeds/``), so a second call resumes where the first stopped; ``--table-only`` rewrites the tables and
the plot from what is there. Outputs: ``SCENE_seeds.md``, ``.csv``, ``.json`` and ``.png`` in ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from error_events import OnsetParams, RevisitParams, error_onset, revisit_errors, revisit_frame  # noqa: E402

SCENE_FRAMES = {"park": 600, "forest": 640}
TUNING_SEEDS = {"park": tuple(range(1, 10)), "forest": tuple(range(1, 10))}   # seeds the settings and models were chosen or fitted on
EARLIER_SEEDS = (2, 8, 9)   # seeds whose figures were reported and looked at before
SIZE = (640, 480)
ORACLE_PX = 2.0
# the loop's preset per scene for the own-association runs (``LoopParams.dense_stand`` for the dense forest)
SCENE_LOOP_PRESET = {"park": "default", "forest": "dense_stand"}
RUNS = ("oracle_known_gtsam", "oracle_gtsam", "oracle_ekf", "edgeflow_gtsam", "edgeflow_ekf")   # against the limit
MEASURED_RUNS = ("measured_gtsam", "measured_ekf")   # with --oracle-model
RUN_FIELDS = ("ate_m", "over_odometry", "over_limit", "map_rmse_m", "spurious", "landmarks", "onset_s",
              "revisit_before_m", "revisit_after_m", "revisit_lowers")


def seed_revisit(out, scene: str, seed: int, frames: int, params: RevisitParams = RevisitParams()) -> int | None:
    """The revisit frame of a seed's render in ``out/runs/`` (None when it is not on disk)."""
    run_dir = Path(out) / "runs" / f"{scene}_s{seed}_{frames}f_{SIZE[0]}x{SIZE[1]}"
    if not (run_dir / "poses.csv").exists():
        return None
    from sim import read_run

    return revisit_frame(read_run(run_dir).poses, params)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"100:110"`` (100..109), ``"100,101,105"`` or a mix ``"1,3,100:103"`` -> a tuple of distinct seeds."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if ":" in part:
                a, b = (int(v) for v in part.split(":"))
                if b <= a:
                    raise ValueError
                seeds.extend(range(a, b))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"--seeds: expected seeds like '100:110' or '100,101,105', got {text!r} "
                             f"(in {part!r})") from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: expected distinct seeds >= 0, got {seeds}")
    return tuple(seeds)


def check_args(args) -> None:
    """Refuse bad arguments before any work, naming the option, what was expected and what was given."""
    if args.scene not in SCENE_FRAMES:
        raise ValueError(f"--scene: expected one of {sorted(SCENE_FRAMES)}, got {args.scene!r}")
    if args.frames is not None and not 2 <= args.frames <= 100000:
        raise ValueError(f"--frames: expected an integer in [2, 100000], got {args.frames}")
    if args.jobs < 1:
        raise ValueError(f"--jobs: expected a number of processes >= 1, got {args.jobs}")
    if args.dask is not None and "://" not in args.dask:
        raise ValueError(f"--dask: expected a scheduler address like tcp://HOST:8786, got {args.dask!r}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: expected a directory (created if missing), got the file {out}")
    OnsetParams(args.onset_factor, args.onset_floor, args.onset_hold)


# --- the runs of one seed -----------------------------------------------------------------------------------

def _online_error(run, backend_run) -> list:
    return np.hypot(*(backend_run.online_poses[:, :2] - run.poses[:, :2]).T).tolist()


def _summary(backend_run, run) -> dict:
    m = backend_run.metrics
    return {"ate_m": m["ate_rmse_m"], "map_rmse_m": m["map_rmse_m"], "spurious": m["spurious_landmarks"],
            "landmarks": m["landmarks"], "trees_mapped": m["trees_mapped"], "trees_seen": m["trees_seen"],
            "unresolved": m.get("unresolved_landmarks", 0), "online_error_m": _online_error(run, backend_run)}


def seed_config(scene: str, seed: int, frames: int) -> dict:
    """What a seed's cached result depends on (it is redone when this differs)."""
    cfg = {"scene": scene, "seed": int(seed), "frames": int(frames), "size": list(SIZE), "oracle_px": ORACLE_PX}
    preset = SCENE_LOOP_PRESET.get(scene, "default")
    if preset != "default":
        cfg["loop_preset"] = preset
    return cfg


def loop_params(scene: str, **fields):
    """``LoopParams(**fields)`` with the scene's preset (:data:`SCENE_LOOP_PRESET`)."""
    from trunkslam._closed_loop import LoopParams

    make = LoopParams.dense_stand if SCENE_LOOP_PRESET.get(scene, "default") == "dense_stand" else LoopParams
    return make(**fields)


def run_seed(task) -> dict:
    """Render (unless on disk), detect (cached) and run every configuration of one seed; cache the result.

    ``task`` is ``(scene, seed, frames, out_dir)``. Returns the seed's raw result: per run its metrics and
    online position error, odometry's ATE, the detector's score, the times.
    """
    from dataclasses import replace

    from sim import read_run
    from slam import SlamParams
    from trunkslam._closed_loop import LoopParams, detect_run, run_backend
    from trunkslam._oracle import OracleParams
    from trunkslam._sweep import SweepJob, simulate_job_run

    scene, seed, frames, out = task
    out = Path(out)
    cfg = seed_config(scene, seed, frames)
    cache = out / "seeds" / f"{scene}_s{seed}_{frames}f.json"
    old = json.loads(cache.read_text()) if cache.exists() else None
    if old is not None and old.get("config") == cfg and all(n in old["runs"] for n in RUNS):
        return old
    t0 = time.perf_counter()
    job = SweepJob(scene, int(seed), "edgeflow", 0.0, ("gtsam", "ekf"), int(frames), SIZE, "auto",
                   runs_dir=str(out / "runs"))
    run = read_run(simulate_job_run(job))
    t_render = time.perf_counter() - t0
    limit_p = LoopParams(detector="oracle", association="known", backends=("gtsam",), slam=SlamParams.ranged())
    default_obs = LoopParams().observation
    oracle_p = loop_params(scene, detector="oracle", oracle=OracleParams(pixel_sigma_px=ORACLE_PX),
                           observation=replace(default_obs, pixel_sigma_px=ORACLE_PX), seed=int(seed))
    known_p = replace(oracle_p, association="known")
    edge_p = loop_params(scene, detector="edgeflow")
    if old is not None and old.get("config") == cfg:   # made before a run was added: only the missing runs
        res, todo = old, {n for n in RUNS if n not in old["runs"]}
    else:
        res, todo = {"config": cfg, "runs": {}}, {"limit", *RUNS}
    t1 = time.perf_counter()
    for label, params, names in (("limit", limit_p, {"gtsam": "limit"}),
                                 ("oracle", oracle_p, {"gtsam": "oracle_gtsam", "ekf": "oracle_ekf"}),
                                 ("edgeflow", edge_p, {"gtsam": "edgeflow_gtsam", "ekf": "edgeflow_ekf"})):
        known = {"oracle_known_gtsam": known_p} if label == "oracle" else {}
        if not todo & ({*names.values()} | set(known)):
            continue
        det_dir = out / "detections" / f"{scene}_s{seed}_{frames}f_{label}"
        dets, score = detect_run(run, params, det_dir if label == "edgeflow" else None, progress=False)
        if label == "edgeflow":
            res["detector"] = score
        jobs = [(be, params, name) for be, name in names.items()] + [("gtsam", p, n) for n, p in known.items()]
        for be, p, name in jobs:
            if name not in todo:
                continue
            r = run_backend(be, run, dets, p, progress=False, record_online=True)   # known: the same draw's ids
            res["runs"][name] = _summary(r, run)
            res["odometry_ate_m"] = r.metrics["odometry_ate_rmse_m"]
    res["times_s"] = np.asarray(run.times, dtype=float).tolist()
    res.setdefault("render_s", t_render)
    res["loop_s"] = res.get("loop_s", 0.0) + time.perf_counter() - t1
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, default=float))
    tmp.replace(cache)
    return res


def measured_cache(out, scene: str, seed: int, frames: int, model_path) -> tuple[Path, str]:
    """Where a seed's measured-oracle result is cached, and the model file's digest (its first 12 hex)."""
    import hashlib

    digest = hashlib.sha256(Path(model_path).read_bytes()).hexdigest()[:12]
    return Path(out) / "seeds" / f"{scene}_s{seed}_{frames}f_measured_{digest}.json", digest


def run_measured(task) -> dict:
    """The measured oracle on one seed (both back ends), cached per model file.

    ``task`` is ``(scene, seed, frames, out_dir, model_path)``. Returns ``{"runs": {"measured_gtsam": ...,
    "measured_ekf": ...}, "detector": score}`` in the form of :func:`run_seed`'s runs.
    """
    from sim import read_run
    from trunkslam._closed_loop import detect_run, run_backend
    from trunkslam._oracle import OracleParams
    from trunkslam._sweep import SweepJob, simulate_job_run

    scene, seed, frames, out, model_path = task
    out = Path(out)
    cache, digest = measured_cache(out, scene, seed, frames, model_path)
    cfg = {**seed_config(scene, seed, frames), "model_sha256_12": digest}
    if cache.exists():
        old = json.loads(cache.read_text())
        if old.get("config") == cfg:
            return old
    job = SweepJob(scene, int(seed), "edgeflow", 0.0, ("gtsam", "ekf"), int(frames), SIZE, "auto",
                   runs_dir=str(out / "runs"))
    run = read_run(simulate_job_run(job))
    params = loop_params(scene, detector="oracle", oracle=OracleParams.measured(model_path), seed=int(seed))
    dets, score = detect_run(run, params, None, progress=False)
    res = {"config": cfg, "runs": {}, "detector": score}
    for be in ("gtsam", "ekf"):
        res["runs"][f"measured_{be}"] = _summary(run_backend(be, run, dets, params, progress=False,
                                                             record_online=True), run)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, default=float))
    tmp.replace(cache)
    return res


# --- the table ----------------------------------------------------------------------------------------------

def seed_role(seed: int, tuning: tuple) -> str:
    """"tuning" (a choice was tuned on it), "earlier" (reported on before) or "reporting"."""
    return "tuning" if seed in tuning else "earlier" if seed in EARLIER_SEEDS else "reporting"


def seed_row(res: dict, role: str, onset: OnsetParams = OnsetParams(), runs=RUNS, revisit: int | None = None,
             revisit_params: RevisitParams = RevisitParams()) -> dict:
    """One table row from a seed's raw result (:func:`run_seed`): ATE, ratios, map, spurious, onset, and
    the errors around the ``revisit`` frame (:func:`seed_revisit`; None: no revisit)."""
    cfg, runs, names = res["config"], res["runs"], runs
    odo, lim = float(res["odometry_ate_m"]), float(runs["limit"]["ate_m"])
    row = {"scene": cfg["scene"], "seed": int(cfg["seed"]), "role": role, "frames": int(cfg["frames"]),
           "odometry_ate_m": odo, "limit_ate_m": lim, "limit_over_odometry": lim / odo,
           "recall": res.get("detector", {}).get("recall"), "false_alarm": res.get("detector", {}).get("false_alarm")}
    t, lim_err = res["times_s"], res["runs"]["limit"]["online_error_m"]
    row["revisit_s"] = None if revisit is None else float(t[revisit])
    for name in names:
        if name not in runs:      # a cached result made before the run was added (--table-only)
            row.update({f"{name}_{f}": None for f in RUN_FIELDS})
            continue
        r = runs[name]
        ate = float(r["ate_m"])
        row.update({f"{name}_ate_m": ate, f"{name}_over_odometry": ate / odo, f"{name}_over_limit": ate / lim,
                    f"{name}_map_rmse_m": r["map_rmse_m"], f"{name}_spurious": int(r["spurious"]),
                    f"{name}_landmarks": int(r["landmarks"]),
                    f"{name}_onset_s": error_onset(t, r["online_error_m"], lim_err, onset)})
        before, after = revisit_errors(t, r["online_error_m"], revisit, revisit_params)
        row.update({f"{name}_revisit_before_m": before, f"{name}_revisit_after_m": after,
                    f"{name}_revisit_lowers": None if before is None or after is None else bool(after < before)})
    return row


def columns(runs=RUNS) -> tuple:
    """The table's columns for these runs."""
    return (("scene", "seed", "role", "frames", "odometry_ate_m", "limit_ate_m", "limit_over_odometry")
            + tuple(f"{n}_{f}" for n in runs for f in RUN_FIELDS) + ("recall", "false_alarm", "revisit_s"))


COLUMNS = columns()


HIGHER_IS_BETTER = frozenset({"recall"})


def summarize(rows: list[dict], runs=RUNS) -> dict:
    """Mean, median and worst (with its seed) of every numeric column over the reporting rows.

    The worst is the highest value, except for :data:`HIGHER_IS_BETTER` columns (the lowest).

    The onset columns give the number of seeds with an onset and, over those, the earliest onset as the
    worst. The revisit columns give the number of seeds on which the revisit lowers the error, out of those
    with a revisit. Counts of seeds below odometry and of seeds without spurious landmarks are added per run.
    """
    rep = [r for r in rows if r["role"] == "reporting"]
    out = {"seeds": [r["seed"] for r in rep], "n": len(rep), "columns": {}}
    if not rep:
        return out
    for col in columns(runs)[4:]:
        vals = [(r[col], r["seed"]) for r in rep if r.get(col) is not None]
        if col.endswith("_onset_s"):
            out["columns"][col] = {"seeds_with_onset": len(vals),
                                   "earliest": min(vals)[0] if vals else None,
                                   "earliest_seed": min(vals)[1] if vals else None}
            continue
        if col.endswith("_revisit_lowers"):
            out["columns"][col] = {"seeds_lowered": sum(bool(x) for x, _ in vals), "seeds_with_revisit": len(vals)}
            continue
        if not vals or col == "revisit_s":
            continue
        v = np.array([x for x, _ in vals], dtype=float)
        sign = -1.0 if col in HIGHER_IS_BETTER else 1.0      # worst: the highest, or the lowest recall
        worst = vals[int(np.argmax(sign * v))]                # the first such seed on a tie
        out["columns"][col] = {"mean": float(np.mean(v)), "median": float(np.median(v)), "worst": float(worst[0]),
                               "worst_seed": worst[1]}
    for name in runs:
        out[f"{name}_below_odometry"] = sum(r[f"{name}_over_odometry"] is not None and r[f"{name}_over_odometry"] < 1
                                            for r in rep)
        out[f"{name}_no_spurious"] = sum(r[f"{name}_spurious"] == 0 for r in rep)
    return out


def _f(v, fmt="{:.3f}"):
    return "-" if v is None else fmt.format(v)


def _revisit_cell(r: dict, name: str) -> str:
    b, a = r[name + "_revisit_before_m"], r[name + "_revisit_after_m"]
    return "-" if b is None or a is None else f"{b:.2f} -> {a:.2f}"


def _known_cell(r: dict) -> str:
    a = r.get("oracle_known_gtsam_ate_m")
    return "-" if a is None else f"{a:.3f} ({r['oracle_known_gtsam_over_limit']:.2f}x)"


def markdown(scene: str, rows: list[dict], summary: dict, tuning: tuple, onset: OnsetParams, runs=RUNS,
             revisit: RevisitParams = RevisitParams()) -> str:
    """The per-seed table, the summary over the reporting seeds and the seeds of each role, as Markdown."""
    head = ("| seed | role | odometry | limit | oracle gtsam, true ids (x limit) | oracle gtsam (x limit) "
            "| oracle EKF (x limit) | edgeflow gtsam "
            "(x odometry, x limit) | edgeflow EKF (x odometry, x limit) | map RMSE gtsam / EKF | spurious gtsam / EKF "
            "| onset gtsam / EKF (s) | revisit (s) | error before -> after the revisit, gtsam / EKF |")
    lines = [f"# `{scene}`, {rows[0]['frames'] if rows else '?'} frames: the closed loop seed by seed", "",
             f"Reporting seeds: {', '.join(map(str, summary['seeds'])) or 'none'}. "
             f"Tuning seeds: {', '.join(map(str, tuning))}; seeds reported on before: "
             f"{', '.join(map(str, EARLIER_SEEDS))} (both tabled when run, never summarised). ATE in metres; "
             f"onset: first time the online error stays above max({onset.factor:g}x the limit's, "
             f"{onset.floor_m:g} m) for {onset.hold_s:g} s ('-': never). Revisit: the first frame within "
             f"{revisit.radius_m:g} m and {revisit.max_heading_deg:g} deg of a true pose {revisit.min_path_m:g} m "
             f"of path earlier; the online error before it is the mean over the {revisit.window_s:g} s before, "
             f"after it the mean over {revisit.window_s:g} s from {revisit.settle_s:g} s after ('-': no revisit or "
             f"no render on disk).", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        e, k = "edgeflow_gtsam", "edgeflow_ekf"
        lines.append(
            f"| {r['seed']} | {r['role']} | {_f(r['odometry_ate_m'])} | {_f(r['limit_ate_m'])} "
            f"| {_known_cell(r)} "
            f"| {_f(r['oracle_gtsam_ate_m'])} ({_f(r['oracle_gtsam_over_limit'], '{:.2f}')}x) "
            f"| {_f(r['oracle_ekf_ate_m'])} ({_f(r['oracle_ekf_over_limit'], '{:.2f}')}x) "
            f"| {_f(r[e + '_ate_m'])} ({_f(r[e + '_over_odometry'], '{:.2f}')}x, {_f(r[e + '_over_limit'], '{:.2f}')}x) "
            f"| {_f(r[k + '_ate_m'])} ({_f(r[k + '_over_odometry'], '{:.2f}')}x, {_f(r[k + '_over_limit'], '{:.2f}')}x) "
            f"| {_f(r[e + '_map_rmse_m'])} / {_f(r[k + '_map_rmse_m'])} | {r[e + '_spurious']} / {r[k + '_spurious']} "
            f"| {_f(r[e + '_onset_s'], '{:.1f}')} / {_f(r[k + '_onset_s'], '{:.1f}')} "
            f"| {_f(r.get('revisit_s'), '{:.1f}')} | {_revisit_cell(r, e)} / {_revisit_cell(r, k)} |")
    if summary["n"]:
        lines += ["", f"Over the {summary['n']} reporting seeds (mean / median / worst, seed):", "",
                  "| quantity | mean | median | worst (seed) |", "|---|---|---|---|"]
        for col, s in summary["columns"].items():
            if "mean" in s:
                lines.append(f"| {col} | {s['mean']:.3f} | {s['median']:.3f} | {s['worst']:.3f} ({s['worst_seed']}) |")
        lines += ["", "| run | below odometry | no spurious landmark | seeds with an onset (earliest, seed) "
                  "| the revisit lowers the error |", "|---|---|---|---|---|"]
        for name in runs:
            o = summary["columns"].get(f"{name}_onset_s", {})
            v = summary["columns"].get(f"{name}_revisit_lowers", {})
            lines.append(f"| {name} | {summary[name + '_below_odometry']} of {summary['n']} "
                         f"| {summary[name + '_no_spurious']} of {summary['n']} | {o.get('seeds_with_onset', 0)} "
                         f"({_f(o.get('earliest'), '{:.1f}')} s, {o.get('earliest_seed') or '-'}) "
                         f"| {v.get('seeds_lowered', 0)} of {summary['n']} |")
        for name, label in (("edgeflow_gtsam", "edgeflow gtsam"), ("edgeflow_ekf", "edgeflow EKF")):
            v = summary["columns"].get(f"{name}_revisit_lowers", {})
            lines.append(f"\n{label}: the revisit lowers the error on {v.get('seeds_lowered', 0)} of {summary['n']} "
                         f"seeds ({v.get('seeds_with_revisit', 0)} with a revisit).")
    return "\n".join(lines) + "\n"


def plot(path, rows: list[dict], runs=RUNS) -> Path:
    """Per seed, each run's ATE over odometry's (top) and over the limit's (bottom), log scale."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 0.9 * len(rows) + 3), 6.5), dpi=100, sharex=True)
    x = np.arange(len(rows))
    w = 0.8 / len(runs)
    for ax, key, ref in ((axes[0], "over_odometry", "odometry"), (axes[1], "over_limit", "the limit")):
        for i, name in enumerate(runs):
            ax.bar(x + (i - (len(runs) - 1) / 2) * w, [np.nan if r.get(f"{name}_{key}") is None else r[f"{name}_{key}"]
                                                       for r in rows], w,
                   label=name.replace("_", " "))
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.yaxis.set_minor_locator(matplotlib.ticker.LogLocator(subs=(2.0, 5.0)))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.set_ylabel(f"ATE / {ref}")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=7, ncol=len(runs))
    axes[1].set_xticks(x, [f"{r['seed']}" + ("" if r["role"] == "reporting" else f"\n({r['role']})") for r in rows])
    axes[1].set_xlabel("seed")
    scene = rows[0]["scene"] if rows else ""
    axes[0].set_title(f"{scene}: ATE seed by seed against odometry alone and the limit", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def measured_markdown(scene: str, rows: list[dict], summary: dict, model: str) -> str:
    """Edgeflow beside the measured oracle, seed by seed, and their means, medians and worst seeds."""
    head = ("| seed | role | edgeflow gtsam ATE | measured gtsam ATE | edgeflow EKF ATE | measured EKF ATE "
            "| map RMSE gtsam, edgeflow / measured | spurious gtsam, edgeflow / measured "
            "| spurious EKF, edgeflow / measured |")
    lines = [f"# `{scene}`: edgeflow beside the measured oracle ({model})", "",
             f"Reporting seeds: {', '.join(map(str, summary['seeds'])) or 'none'}. ATE in metres.", "", head,
             "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['role']} | {_f(r['edgeflow_gtsam_ate_m'])} | {_f(r['measured_gtsam_ate_m'])} "
                     f"| {_f(r['edgeflow_ekf_ate_m'])} | {_f(r['measured_ekf_ate_m'])} "
                     f"| {_f(r['edgeflow_gtsam_map_rmse_m'])} / {_f(r['measured_gtsam_map_rmse_m'])} "
                     f"| {r['edgeflow_gtsam_spurious']} / {r['measured_gtsam_spurious']} "
                     f"| {r['edgeflow_ekf_spurious']} / {r['measured_ekf_spurious']} |")
    if summary["n"]:
        lines += ["", "| quantity (reporting seeds) | edgeflow mean / median / worst (seed) | measured mean / median / "
                  "worst (seed) |", "|---|---|---|"]
        for be in ("gtsam", "ekf"):
            for f in ("ate_m", "over_limit", "map_rmse_m", "spurious"):
                a, b = (summary["columns"].get(f"{k}_{be}_{f}") for k in ("edgeflow", "measured"))
                if a and b:
                    cell = lambda c: f"{c['mean']:.3f} / {c['median']:.3f} / {c['worst']:.3f} ({c['worst_seed']})"
                    lines.append(f"| {be} {f} | {cell(a)} | {cell(b)} |")
    return "\n".join(lines) + "\n"


def write_outputs(out, scene: str, rows: list[dict], tuning: tuple, onset: OnsetParams, runs=RUNS,
                  model: str | None = None, revisit: RevisitParams = RevisitParams()) -> dict:
    """Write ``SCENE_seeds.{md,csv,json,png}`` into ``out`` (and ``SCENE_measured.md`` with a measured
    model); return the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows, runs)
    cols = columns(runs)
    (out / f"{scene}_seeds.md").write_text(markdown(scene, rows, summary, tuning, onset, runs, revisit))
    if model is not None:
        (out / f"{scene}_measured.md").write_text(measured_markdown(scene, rows, summary, model))
    with open(out / f"{scene}_seeds.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r[k]) for k in cols})
    (out / f"{scene}_seeds.json").write_text(json.dumps(
        {"scene": scene, "tuning_seeds": list(tuning), "onset": asdict(onset), "revisit": asdict(revisit),
         "rows": rows, "summary": summary},
        indent=1, default=float))
    if rows:
        plot(out / f"{scene}_seeds.png", rows, runs)
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="park", help=f"one of {sorted(SCENE_FRAMES)}")
    ap.add_argument("--seeds", default="100:110", help="e.g. 100:110 (100..109) or 100,101,105")
    ap.add_argument("--frames", type=int, default=None, help="frames per run (default: park 600, forest 640)")
    ap.add_argument("--jobs", type=int, default=1, help="local processes (joblib)")
    ap.add_argument("--dask", default=None, help="Dask scheduler address, e.g. tcp://HOST:8786")
    ap.add_argument("--out", default="runs/bench_seeds")
    ap.add_argument("--onset-factor", type=float, default=OnsetParams.factor)
    ap.add_argument("--onset-floor", type=float, default=OnsetParams.floor_m, help="metres")
    ap.add_argument("--onset-hold", type=float, default=OnsetParams.hold_s, help="seconds")
    ap.add_argument("--table-only", action="store_true", help="only tabulate the seeds already in --out")
    ap.add_argument("--oracle-model", default=None, metavar="JSON",
                    help="also run the measured oracle drawn from this detector-error model "
                         "(benchmarks/fit_error_model.py), both back ends, beside edgeflow")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        check_args(args)
        if args.oracle_model is not None:
            from trunkslam._error_model import load_error_model

            load_error_model(args.oracle_model)            # a bad model file is refused before any run
    except ValueError as exc:
        ap.error(str(exc))
    onset = OnsetParams(args.onset_factor, args.onset_floor, args.onset_hold)
    frames = args.frames or SCENE_FRAMES[args.scene]
    tuning = TUNING_SEEDS[args.scene]
    out = Path(args.out)
    tasks = [(args.scene, s, frames, str(out)) for s in seeds]
    if args.table_only:
        results = []
        for s in seeds:
            p = out / "seeds" / f"{args.scene}_s{s}_{frames}f.json"
            if p.exists() and json.loads(p.read_text()).get("config") == seed_config(args.scene, s, frames):
                results.append(json.loads(p.read_text()))
    else:
        from trunkslam._sweep import map_jobs

        results = map_jobs(run_seed, tasks, jobs=args.jobs, dask_address=args.dask, desc=f"{args.scene} seeds",
                           unit="seed")
    runs = RUNS
    if args.oracle_model is not None:
        runs = RUNS + MEASURED_RUNS
        mtasks = [(args.scene, r["config"]["seed"], frames, str(out), args.oracle_model) for r in results]
        if args.table_only:
            caches = [measured_cache(*t[3:4], args.scene, t[1], frames, args.oracle_model)[0] for t in mtasks]
            measured = [json.loads(p.read_text()) if p.exists() else None for p in caches]
        else:
            from trunkslam._sweep import map_jobs

            measured = map_jobs(run_measured, mtasks, jobs=args.jobs, dask_address=args.dask,
                                desc=f"{args.scene} measured oracle", unit="seed")
        results = [{**r, "runs": {**r["runs"], **m["runs"]}} for r, m in zip(results, measured) if m is not None]
    rows = [seed_row(r, seed_role(r["config"]["seed"], tuning), onset, runs,
                     seed_revisit(out, args.scene, r["config"]["seed"], frames)) for r in results]
    write_outputs(out, args.scene, rows, tuning, onset, runs,
                  None if args.oracle_model is None else Path(args.oracle_model).name)
    print((out / f"{args.scene}_seeds.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
