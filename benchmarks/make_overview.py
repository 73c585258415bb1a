"""Draw docs/overview.png from the output of ``trunkslam demo``: one frame with its detections beside the
trajectory and map.

    .venv/bin/trunkslam demo --out runs/demo
    .venv/bin/python benchmarks/make_overview.py runs/demo --out docs/overview.png [--frame 150]

Left: frame ``--frame`` of ``runs/demo/run`` with the trunks edgeflow found there (both side contours, and
a diamond at each base). Right: the scene from above: the true trees (grey discs, their trunk radius
magnified), the true path, odometry alone, the EKF and gtsam trajectories and gtsam's landmarks (red
crosses), with each back end's ATE from its ``metrics.json``. The PNG is written with a 256-colour palette
so that it stays small enough to keep in the repository.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("demo", help="the output folder of `trunkslam demo` (holds run/, detections/, ekf/, gtsam/)")
    ap.add_argument("--out", default="docs/overview.png", help="PNG to write (default docs/overview.png)")
    ap.add_argument("--frame", type=int, default=150, help="frame shown on the left (default 150)")
    ap.add_argument("--dpi", type=int, default=90, help="resolution of the PNG (default 90)")
    return ap.parse_args(argv)


def _check(args) -> tuple[Path, Path]:
    demo = Path(args.demo)
    need = [demo / "run" / "run.json", demo / "gtsam" / "trajectory.tum", demo / "ekf" / "trajectory.tum",
            demo / "gtsam" / "landmarks.csv"]
    missing = [str(p) for p in need if not p.is_file()]
    if missing:
        raise ValueError(f"demo: {demo} is not a finished `trunkslam demo` output (missing {', '.join(missing)}); "
                         f"run `trunkslam demo --out {demo}` first")
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out: expected a .png path, got {out}")
    if not out.parent.is_dir():
        raise ValueError(f"--out: the folder {out.parent} does not exist; create it or choose another path")
    if args.dpi < 30 or args.dpi > 300:
        raise ValueError(f"--dpi: expected 30..300, got {args.dpi}")
    return demo, out


def draw(demo: Path, out: Path, frame: int, dpi: int) -> Path:
    """Draw the two panels and write ``out`` as a palette PNG; return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    import landmarks
    import sim
    import slam
    from slam._io import read_landmarks_csv, read_metrics_json, read_trajectory_tum

    run = sim.read_run(demo / "run")
    if not 0 <= frame < run.n_frames:
        raise ValueError(f"--frame: expected 0..{run.n_frames - 1}, got {frame}")
    det_path = demo / "detections" / f"{frame:06d}.json"
    _, trunks = landmarks.read_detections(det_path) if det_path.is_file() else ({}, None)
    if trunks is None:
        raise ValueError(f"{det_path}: missing; the demo's detection cache has no file for frame {frame}")

    fig = plt.figure(figsize=(11.0, 4.2), dpi=dpi)
    ax_img = fig.add_axes([0.01, 0.06, 0.50, 0.86])
    ax_map = fig.add_axes([0.56, 0.13, 0.42, 0.79])

    ax_img.imshow(run.frame(frame))
    for t in trunks:
        for side in (t.left, t.right):
            ax_img.plot(side[:, 0], side[:, 1], color="#ffd400", lw=2.0)
        ax_img.plot(*t.base, marker="D", ms=7, mfc="#ff2d2d", mec="white", mew=1.0)
    ax_img.set_axis_off()
    ax_img.set_title(f"park, frame {frame}: {len(trunks)} trunks found (edgeflow), bases marked", fontsize=10)

    trees = [t for t in run.trees if t.kind == "tree"]
    for t in trees:
        ax_map.add_patch(plt.Circle((t.x, t.y), 3 * t.radius, color="0.55", alpha=0.7, lw=0))
    odo = slam.dead_reckoning(run.odometry[1:], run.poses[0])
    ax_map.plot(run.poses[:, 0], run.poses[:, 1], color="black", lw=1.6, label="truth")
    ax_map.plot(odo[:, 0], odo[:, 1], color="0.5", lw=1.0, ls="--", label="odometry alone")
    for name, colour in (("ekf", "#1f77b4"), ("gtsam", "#d62728")):
        _, poses = read_trajectory_tum(demo / name / "trajectory.tum")
        ate = read_metrics_json(demo / name / "metrics.json")["ate_rmse_m"]
        label = {"ekf": "EKF", "gtsam": "gtsam"}[name]
        ax_map.plot(poses[:, 0], poses[:, 1], color=colour, lw=1.2, label=f"{label} (ATE {ate:.2f} m)")
    lms = read_landmarks_csv(demo / "gtsam" / "landmarks.csv")
    ax_map.plot([r["x"] for r in lms], [r["y"] for r in lms], "x", color="#d62728", ms=6, mew=1.6,
                label="gtsam landmarks")
    ax_map.set_aspect("equal")
    ax_map.set_xlabel("x (m)")
    ax_map.set_ylabel("y (m)")
    ax_map.set_title("trees (grey), trajectories and map, seen from above", fontsize=10)
    ax_map.legend(fontsize=7, loc="upper right", framealpha=0.85)
    ax_map.tick_params(labelsize=8)

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    img.save(out, optimize=True)
    return out


def main(argv=None) -> int:
    args = _parse(argv)
    try:
        demo, out = _check(args)
        path = draw(demo, out, args.frame, args.dpi)
    except ValueError as exc:
        print(f"make_overview.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
