"""Closed-loop benchmark: the targets of the closed-loop issue, measured end to end.

1. ``park``, N frames (default 600) at 640x480: edgeflow + gtsam and EKF against the limit of the same
   run (oracle detector, no noise, known association, gtsam with the final batch step) and against
   odometry alone; map RMSE, spurious landmarks, the worst landmarks; the same detections bearing-only.
2. ``forest`` with its revisit, with the forest preset (``LoopParams.dense_stand()``): the online (not
   smoothed) gtsam position error just before the robot comes back to where it has been, and after it
   re-observes those trunks (``error_events.revisit_frame`` / ``revisit_errors``, as in ``bench_seeds.py``).
3. Time per frame of the whole loop, rendering included.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_closed_loop.py --frames 600 --out runs/bench_loop
    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_closed_loop.py --part forest --seed 2

Run directories are kept in ``--out`` and reused, so a second call only re-runs the back ends
(detections are cached too).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _sim(scene, out: Path, frames, seed):
    from sim import read_run, simulate

    if not (out / "run.json").exists():
        t0 = time.perf_counter()
        simulate(scene, out, frames=frames, seed=seed, force=True)
        dt = time.perf_counter() - t0
        (out.parent / f"{out.name}.render_s").write_text(f"{dt:.3f}")
    render_s = float((out.parent / f"{out.name}.render_s").read_text()) if (out.parent / f"{out.name}.render_s").exists() else float("nan")
    return read_run(out), render_s


def part_park(args):
    from dataclasses import replace

    from slam import SlamParams
    from trunkslam._closed_loop import LoopParams, closed_loop, run_backend
    from trunkslam._report import landmark_errors, metrics_table, write_report

    out = Path(args.out)
    run, render_s = _sim("park", out / f"park_s{args.seed}_{args.frames}", args.frames, args.seed)
    t0 = time.perf_counter()
    det = closed_loop(run, LoopParams(detector="edgeflow"), out / f"park_s{args.seed}_edgeflow")
    loop_s = time.perf_counter() - t0
    write_report(run, det)
    # the limit is the plain graph (no range-bias variables: the oracle's ranges are unbiased), as in
    # the figures before LoopParams.slam turned them on
    lim = closed_loop(run, LoopParams(detector="oracle", association="known", backends=("gtsam",),
                                      slam=SlamParams.ranged()), out / f"park_s{args.seed}_limit", progress=False)
    g, e, L = det.backends["gtsam"].metrics, det.backends["ekf"].metrics, lim.backends["gtsam"].metrics
    # bearing-only on the same detections (not the product's default)
    bo_params = LoopParams(detector="edgeflow", observation=replace(LoopParams().observation, use_range=False),
                           slam=SlamParams.closed_loop(bearing_only=True))
    bo = {name: run_backend(name, run, det.detections, bo_params, progress=False).metrics for name in ("gtsam", "ekf")}
    res = {"scene": "park", "seed": args.seed, "frames": run.n_frames,
           "edgeflow_gtsam_ate_m": g["ate_rmse_m"], "edgeflow_ekf_ate_m": e["ate_rmse_m"],
           "limit_ate_m": L["ate_rmse_m"], "odometry_ate_m": g["odometry_ate_rmse_m"],
           "gtsam_over_limit": g["ate_rmse_m"] / L["ate_rmse_m"], "ekf_over_gtsam": e["ate_rmse_m"] / g["ate_rmse_m"],
           "odometry_over_gtsam": g["odometry_ate_rmse_m"] / g["ate_rmse_m"],
           "gtsam_map_rmse_m": g["map_rmse_m"], "gtsam_spurious": g["spurious_landmarks"],
           "gtsam_landmarks": g["landmarks"], "trees_seen": g["trees_seen"], "trees_mapped": g["trees_mapped"],
           "ekf_map_rmse_m": e["map_rmse_m"], "ekf_spurious": e["spurious_landmarks"],
           "gtsam_worst_landmarks": landmark_errors(run, det.backends["gtsam"])[:6],
           "limit_worst_landmarks": landmark_errors(run, lim.backends["gtsam"])[:3],
           "bearing_only_gtsam_ate_m": bo["gtsam"]["ate_rmse_m"], "bearing_only_ekf_ate_m": bo["ekf"]["ate_rmse_m"],
           "bearing_only_gtsam_map_rmse_m": bo["gtsam"]["map_rmse_m"],
           "bearing_only_gtsam_trees_mapped": bo["gtsam"]["trees_mapped"],
           "bearing_only_gtsam_spurious": bo["gtsam"]["spurious_landmarks"],
           "detector": det.detector_score,
           "render_s_per_frame": render_s / run.n_frames,
           "loop_s_per_frame_after_render": loop_s / run.n_frames,
           "total_s_per_frame": (render_s + loop_s) / run.n_frames}
    print(metrics_table(det))
    print(json.dumps(res, indent=1, default=float))
    (out / f"park_s{args.seed}_summary.json").write_text(json.dumps(res, indent=1, default=float))


def part_forest(args):
    from error_events import RevisitParams, revisit_errors, revisit_frame
    from trunkslam._closed_loop import LoopParams, detect_run, run_backend

    out = Path(args.out)
    run, _ = _sim("forest", out / f"forest_s{args.seed}", args.forest_frames, args.seed)
    revisit = RevisitParams()
    k = revisit_frame(run.poses, revisit)
    if k is None:
        print("forest: the traversal never revisits a place; nothing to measure")
        return
    params = LoopParams.dense_stand(detector=args.detector, backends=("gtsam",))
    dets, score = detect_run(run, params, out / f"forest_s{args.seed}_{args.detector}")
    r = run_backend("gtsam", run, dets, params, record_online=True)
    err = np.hypot(*(r.online_poses[:, :2] - run.poses[:, :2]).T)
    before, after = revisit_errors(run.times, err, k, revisit)
    res = {"scene": "forest", "seed": args.seed, "frames": run.n_frames, "revisit_frame": k,
           "revisit": asdict(revisit), "online_error_before_m": before, "online_error_after_m": after,
           "closed": None if before is None or after is None else after < before,
           "final_ate_m": r.metrics["ate_rmse_m"], "odometry_ate_m": r.metrics["odometry_ate_rmse_m"],
           "detector": score}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    ax.plot(run.times, err, label="gtsam, online (current pose after each frame)")
    ax.axvline(run.times[k], color="k", ls="--", label=f"revisit (frame {k})")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / f"forest_s{args.seed}_online_error.png")
    plt.close(fig)
    print(json.dumps(res, indent=1, default=float))
    (out / f"forest_s{args.seed}_summary.json").write_text(json.dumps(res, indent=1, default=float))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("park", "forest", "all"), default="all")
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--forest-frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--detector", default="edgeflow")
    ap.add_argument("--out", default="runs/bench_loop")
    args = ap.parse_args()
    if args.part in ("park", "all"):
        part_park(args)
    if args.part in ("forest", "all"):
        part_forest(args)


if __name__ == "__main__":
    main()
