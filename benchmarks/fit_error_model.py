"""Measure the edgeflow detector's errors on rendered runs and fit the detector-error model.

For one scene and a list of (tuning) seeds: render each run (unless on disk), detect its trunks with the
closed loop's detector configuration of the scene's preset (``bench_seeds.SCENE_LOOP_PRESET``:
``LoopParams.dense_stand()`` on ``forest``, cached), measure every sighting, split, false alarm and merge
(``trunkslam._error_stats``), fit the model (``trunkslam._error_model``) and write into ``--out``:

- ``SCENE_error_model.json``: the model (``trunkslam-detector-errors/1``, docs/formats.md), what
  ``trunkslam run --detector oracle --oracle-model FILE`` and ``bench_seeds.py --oracle-model`` draw from;
- ``SCENE_error_stats.json``: the binned statistics (quantiles 50/90/99 of du, dv, |e|, |e| / width by range
  and by width, the fraction beyond half a width, misses, false alarms, splits, merges) with the model's own
  quantiles beside the measured ones;
- ``SCENE_errors.png``: du and dv against range, the measured quantiles 1/50/99 per bin and the model's; the
  fraction beyond half a width and the miss rate against range; where the false alarms lie in the image and
  which of them recur.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/fit_error_model.py --scene park --seeds 1:10 --frames 160 \\
        --out runs/error_model

``--scene park,forest`` pools both scenes into one model (``park+forest_error_model.json``). Seeds from
100 up are the reporting seeds and are refused. ``--check`` then runs the closed loop on each fitted run
twice, with edgeflow's detections and with the measured oracle drawn from the new model, and writes the
two side by side (``SCENE_check.md``): how well the model reproduces the detector on the runs it was fitted on.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_seeds import SCENE_LOOP_PRESET, SIZE, loop_params, parse_seeds  # noqa: E402

REPORTING_FROM = 100      # seeds >= this are kept for reporting: never fitted on
SCENES = ("park", "forest")


def run_name(scene: str, seed: int, frames: int) -> str:
    return f"{scene}_s{seed}_{frames}f"


def measure_seed(scene: str, seed: int, frames: int, out: Path, run_index: int):
    """Render (unless on disk), detect (cached) and measure one run; return its ErrorRecords."""
    from sim import read_run, simulate
    from trunkslam._closed_loop import detect_run
    from trunkslam._error_stats import measure_detection_errors

    d = out / "runs" / run_name(scene, seed, frames)
    if not (d / "run.json").exists():
        simulate(scene, d, frames=frames, size=SIZE, seed=seed, force=True, progress=False)
    run = read_run(d)
    det_dir = out / "detections" / d.name
    dets, _ = detect_run(run, loop_params(scene, detector="edgeflow"), det_dir, progress=False)
    return measure_detection_errors(run, [f.trunks for f in dets], run_index=run_index)


def model_check(model, stats: dict, rng) -> dict:
    """The model's quantiles of du, dv and |e| per range bin, beside the measured ones (salient class)."""
    from trunkslam._error_model import draw_mixture

    rows = []
    for m, row in zip(model.salient.mixtures, stats["base_error"]["salient"]["by_range"]):
        x = draw_mixture(m, 20000, rng)
        e = np.hypot(x[:, 0], x[:, 1])
        q = lambda a: [float(v) for v in np.percentile(a, [50, 90, 99])]
        rows.append({"lo": row["lo"], "hi": row["hi"], "model_abs_du": q(np.abs(x[:, 0])),
                     "model_abs_dv": q(np.abs(x[:, 1])), "model_abs_e": q(e),
                     "measured_abs_du": [row["abs_du"][k] for k in ("q50", "q90", "q99")],
                     "measured_abs_dv": [row["abs_dv"][k] for k in ("q50", "q90", "q99")],
                     "measured_abs_e": [row["abs_e"][k] for k in ("q50", "q90", "q99")]})
    return {"salient_by_range": rows}


def plot(path, rec, model, title: str) -> Path:
    """du and dv of the salient detections against range; measured and model quantiles 1/50/99 per bin."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trunkslam._error_model import draw_mixture

    s = rec.sightings
    d = s["salient"] & s["detected"]
    edges = np.asarray(model.salient.range_bins_m)
    mid = 0.5 * (edges[:-1] + edges[1:])
    rng = np.random.default_rng(0)
    draws = [draw_mixture(m, 20000, rng) for m in model.salient.mixtures]
    fig, axes = plt.subplots(1, 4, figsize=(20, 4.6), dpi=100)
    for ax, axis, name in ((axes[0], 0, "du"), (axes[1], 1, "dv")):
        err = s[name][d]
        ax.scatter(s["range_m"][d], err, s=3, alpha=0.25, color="0.4", label="detections")
        b = np.clip(np.searchsorted(edges, s["range_m"][d], side="right") - 1, 0, len(mid) - 1)
        for q, ls in ((1, ":"), (50, "-"), (99, "--")):
            meas = [np.percentile(err[b == i], q) if np.sum(b == i) >= 5 else np.nan for i in range(len(mid))]
            mod = [np.percentile(x[:, axis], q) for x in draws]
            ax.plot(mid, meas, "o", ls=ls, color="C0", label=f"measured q{q}")
            ax.plot(mid, mod, "s", ls=ls, color="C3", mfc="none", label=f"model q{q}")
        ax.set_yscale("symlog", linthresh=2.0)
        ax.set_xlabel("range (m)")
        ax.set_ylabel(f"{name} = detected - true base (px)" + ("; < 0: up the trunk" if name == "dv" else ""))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2)
    w = s["width_px"][d]
    beyond = np.hypot(s["du"][d], s["dv"][d]) >= 0.5 * w
    b = np.clip(np.searchsorted(edges, s["range_m"][d], side="right") - 1, 0, len(mid) - 1)
    meas = [beyond[b == i].mean() if np.sum(b == i) >= 5 else np.nan for i in range(len(mid))]
    wmed = [np.median(w[b == i]) if np.sum(b == i) >= 5 else np.nan for i in range(len(mid))]
    mod = [np.mean(np.hypot(x[:, 0], x[:, 1]) >= 0.5 * wm) if np.isfinite(wm) else np.nan
           for x, wm in zip(draws, wmed)]
    miss = [np.mean(~s["detected"][s["salient"] & (np.clip(np.searchsorted(edges, s["range_m"], side="right") - 1,
                                                            0, len(mid) - 1) == i)]) for i in range(len(mid))]
    axes[2].plot(mid, meas, "o-", color="C0", label="beyond half a width, measured")
    axes[2].plot(mid, mod, "s--", color="C3", mfc="none", label="beyond half the median width, model")
    axes[2].plot(mid, miss, "^-", color="C2", label="missed (salient)")
    axes[2].set_xlabel("range (m)")
    axes[2].set_ylabel("fraction")
    axes[2].set_ylim(0, 1)
    axes[2].grid(alpha=0.3)
    axes[2].legend(fontsize=7)
    fa = rec.false_alarms
    W, H = rec.image_size
    rw = fa["recurs_world"].astype(bool)
    axes[3].scatter(fa["u"][~rw], fa["v"][~rw], s=6, color="0.5", label=f"false alarm ({int((~rw).sum())})")
    axes[3].scatter(fa["u"][rw], fa["v"][rw], s=8, color="C3",
                    label=f"recurs in the next frame on the same ground point ({int(rw.sum())})")
    axes[3].set_xlim(0, W - 1)
    axes[3].set_ylim(H - 1, 0)
    axes[3].set_aspect("equal")
    axes[3].set_xlabel("u (px)")
    axes[3].set_ylabel("v (px)")
    axes[3].set_title(f"false alarms: {len(fa['u']) / max(rec.frames, 1):.3f} per frame", fontsize=9)
    axes[3].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def check_runs(tasks, frames, out: Path, model_path: Path) -> str:
    """Closed loop (gtsam and EKF) with edgeflow and with the measured oracle on each fitted run, as Markdown."""
    from sim import read_run
    from trunkslam._closed_loop import detect_run, run_backend
    from trunkslam._oracle import OracleParams

    lines = ["| run | edgeflow gtsam ATE / map / spurious | measured gtsam ATE / map / spurious | edgeflow EKF ATE "
             "| measured EKF ATE | odometry |", "|---|---|---|---|---|---|"]
    for sc, seed in tasks:
        name = run_name(sc, seed, frames[sc])
        run = read_run(out / "runs" / name)
        res = {}
        for label, params, det_dir in (
                ("edgeflow", loop_params(sc, detector="edgeflow"), out / "detections" / name),
                ("measured", loop_params(sc, detector="oracle", oracle=OracleParams.measured(model_path), seed=seed),
                 None)):
            dets, _ = detect_run(run, params, det_dir, progress=False)
            for be in ("gtsam", "ekf"):
                res[label, be] = run_backend(be, run, dets, params, progress=False).metrics
        g = lambda k, be: (f"{res[k, be]['ate_rmse_m']:.3f} / {res[k, be]['map_rmse_m']:.3f} / "
                           f"{res[k, be]['spurious_landmarks']}")
        lines.append(f"| {name} | {g('edgeflow', 'gtsam')} | {g('measured', 'gtsam')} "
                     f"| {res['edgeflow', 'ekf']['ate_rmse_m']:.3f} | {res['measured', 'ekf']['ate_rmse_m']:.3f} "
                     f"| {res['edgeflow', 'ekf']['odometry_ate_rmse_m']:.3f} |")
        print(lines[-1], flush=True)
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="park", help="park, forest, or park,forest (one model over both)")
    ap.add_argument("--seeds", default="1:10", help="tuning seeds, e.g. 1:10 (1..9); seeds >= 100 are refused")
    ap.add_argument("--frames", type=int, nargs="+", default=[160],
                    help="frames per run (one value, or one per scene of --scene)")
    ap.add_argument("--out", default="runs/error_model", help="folder of the runs, detections and outputs")
    ap.add_argument("--check", action="store_true",
                    help="then run the closed loop on each fitted run with edgeflow and with the measured oracle "
                         "(SCENE_check.md)")
    args = ap.parse_args(argv)
    scenes = tuple(s.strip() for s in args.scene.split(","))
    try:
        seeds = parse_seeds(args.seeds)
        if any(s not in SCENES for s in scenes):
            raise ValueError(f"--scene: expected park, forest or park,forest, got {args.scene!r}")
        if any(s >= REPORTING_FROM for s in seeds):
            raise ValueError(f"--seeds: seeds from {REPORTING_FROM} up are the reporting seeds; fit on tuning seeds "
                             f"only, got {seeds}")
        if len(args.frames) not in (1, len(scenes)) or min(args.frames) < 2:
            raise ValueError(f"--frames: expected one count >= 2, or one per scene, got {args.frames}")
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out: expected a directory, got the file {out}")
    except ValueError as exc:
        ap.error(str(exc))
    from tqdm import tqdm

    from trunkslam._error_model import fit_error_model, save_error_model
    from trunkslam._error_stats import error_statistics, merge_records

    frames = dict(zip(scenes, args.frames * len(scenes) if len(args.frames) == 1 else args.frames))
    tasks = [(sc, s) for s in seeds for sc in scenes]
    out.mkdir(parents=True, exist_ok=True)
    recs = [measure_seed(sc, s, frames[sc], out, i) for i, (sc, s) in enumerate(tqdm(tasks, desc="runs", unit="run"))]
    rec = merge_records(recs)
    tag = "+".join(scenes)
    presets = ", ".join(f"{sc} {SCENE_LOOP_PRESET.get(sc, 'default')}" for sc in scenes)
    source = (f"edgeflow (closed-loop detector of the loop preset: {presets}) on {tag}, seeds "
              f"{', '.join(map(str, seeds))}, " + ", ".join(f"{sc} {frames[sc]} frames" for sc in scenes)
              + f" per run, {SIZE[0]}x{SIZE[1]}")
    model = fit_error_model(rec, source=source)
    stats = error_statistics(rec)
    stats["model_check"] = model_check(model, stats, np.random.default_rng(0))
    stats["source"] = source
    save_error_model(model, out / f"{tag}_error_model.json")
    (out / f"{tag}_error_stats.json").write_text(json.dumps(stats, indent=1))
    plot(out / f"{tag}_errors.png", rec, model, f"edgeflow base errors, {tag}, tuning seeds {args.seeds}")
    o, fa, mi = stats["base_error"]["salient"]["by_range"], stats["false_alarms"], stats["misses"]
    print(f"{source}\n{int(rec.sightings['salient'].sum())} salient sightings; misses {mi['rate']:.3f} "
          f"(stay {mi['stay_missed']}); false alarms {fa['per_frame']:.3f} per frame, recur (world) "
          f"{fa['recurs_world']}; splits {stats['splits']['per_detection']}; merges "
          f"{stats['merges']['per_close_pair']} per close pair")
    for row, m in zip(o, model.salient.mixtures):
        print(f"  {row['lo']:g}-{row['hi']:g} m: n {row['du']['n']}, |e| q50/q90/q99 {row['abs_e']['q50']}/"
              f"{row['abs_e']['q90']}/{row['abs_e']['q99']} px, beyond half width {row['beyond_half_width']}; "
              f"weights {'/'.join(f'{w:.2f}' for w in m.weights)}, core sigma {m.sigmas[0][0]:.2f}/{m.sigmas[0][1]:.2f}, "
              f"wide mean dv {'/'.join(f'{mu[1]:.1f}' for mu in m.means[1:])} sigma dv "
              f"{'/'.join(f'{sd[1]:.1f}' for sd in m.sigmas[1:])}")
    print(f"outputs: {out / (tag + '_error_model.json')}, {tag}_error_stats.json, {tag}_errors.png")
    if args.check:
        md = check_runs(tasks, frames, out, out / f"{tag}_error_model.json")
        (out / f"{tag}_check.md").write_text(f"# The measured oracle beside edgeflow on the fitted runs ({source})\n\n"
                                            + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
