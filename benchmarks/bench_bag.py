"""A run from a ROS bag against the same run from an image folder: what reading the bag adds.

Usage:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_bag.py --run RUN_DIR [--reps 3] [--format ros2]
        [--images raw|png] [--work DIR]

RUN_DIR is a simulator run (e.g. `trunkslam simulate --scene park --frames 600 --seed 1 --out RUN_DIR`).
It is written once as an image folder (the run's PNG frames linked, times.csv, camera.yaml, odometry and
ground truth as TUM) and once as a bag (`trunkslam export-bag`); then, alternately, `trunkslam run --images`
and `trunkslam run --bag` (each into a fresh output folder, so that every frame is detected again) are
timed end to end, `--reps` times each. Also timed, in this process: the input alone (open and check the
sequence, then read every frame as the loop does). Prints the medians and the ratio bag / folder (target:
the bag adds less than 10 %), and checks that both give the same ATE.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")


def write_folder(run, d: Path) -> dict:
    """The run as an image folder a user would give: the frames linked, times.csv, camera, TUM files."""
    import math

    from sim import integrate_odometry

    img = d / "images"
    img.mkdir(parents=True)
    lines = ["image,t"]
    for k in range(run.n_frames):
        name = f"{k:06d}.png"
        os.symlink(Path(run.frame_path(k)).resolve(), img / name)
        lines.append(f"{name},{float(run.times[k])!r}")
    (img / "times.csv").write_text("\n".join(lines) + "\n")

    def tum(path, poses):
        with open(path, "w") as f:
            for t, (x, y, th) in zip(run.times.tolist(), poses.tolist()):
                f.write(f"{t!r} {x!r} {y!r} 0.0 0.0 0.0 {math.sin(th / 2)!r} {math.cos(th / 2)!r}\n")
        return path

    return {"images": img, "camera": run.path / "camera.yaml",
            "odometry": tum(d / "odom.tum", integrate_odometry(run.odometry)), "gt": tum(d / "gt.tum", run.poses)}


def _noise(run):
    return [str(run.odometry_noise[k]) for k in ("xy_sigma_per_sqrt_m", "theta_sigma_per_sqrt_m",
                                                "theta_sigma_per_sqrt_rad")]


def time_cli(args) -> float:
    exe = str(Path(sys.executable).parent / "trunkslam")
    t0 = time.perf_counter()
    subprocess.run([exe, *args, "--quiet"], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def time_input(open_seq) -> float:
    """Open (and check) a sequence, then read every frame in order: the input stage of a run."""
    t0 = time.perf_counter()
    seq = open_seq()
    for k in range(seq.n_frames):
        seq.frame(k)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a simulator run directory")
    ap.add_argument("--reps", type=int, default=3, help="timed runs of each kind (default 3)")
    ap.add_argument("--format", default="ros2", choices=("ros2", "ros2-mcap", "ros1"), help="bag format")
    ap.add_argument("--images", default="raw", choices=("raw", "png"), help="the bag's images")
    ap.add_argument("--work", default=None, help="folder for the folder, the bag and the outputs (default: a "
                                                 "temporary one, removed at the end)")
    args = ap.parse_args(argv)

    from sim import read_run
    from trunkslam._bag import read_bag
    from trunkslam._bag_export import export_bag
    from trunkslam._sequence import read_sequence

    run = read_run(args.run)
    tmp = None if args.work else tempfile.TemporaryDirectory()
    work = Path(args.work or tmp.name)
    work.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    folder = write_folder(run, work / "folder")
    t0 = time.perf_counter()
    bag = export_bag(run, work / ("bag.bag" if args.format == "ros1" else "bag"), fmt=args.format,
                     images=args.images)
    t_export = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in ([bag] if bag.is_file() else bag.iterdir()))
    common = ["--camera", str(folder["camera"]), "--odometry-noise", *_noise(run)]
    runs = {"folder": [], "bag": []}
    for r in range(args.reps):
        runs["folder"].append(time_cli(["run", "--images", str(folder["images"]), "--odometry", str(folder["odometry"]),
                                        "--ground-truth", str(folder["gt"]), *common, "--out", str(work / f"f{r}")]))
        runs["bag"].append(time_cli(["run", "--bag", str(bag), "--ground-truth-topic", "/ground_truth", *common,
                                     "--out", str(work / f"b{r}")]))
        print(f"rep {r}: folder {runs['folder'][-1]:.1f} s, bag {runs['bag'][-1]:.1f} s", flush=True)
    inputs = {"folder": [], "bag": []}
    for _ in range(args.reps):
        inputs["folder"].append(time_input(lambda: read_sequence(folder["images"], folder["camera"],
                                                                 folder["odometry"], folder["gt"])))
        inputs["bag"].append(time_input(lambda: read_bag(bag, folder["camera"], ground_truth_topic="/ground_truth")))
    ate = {k: {be: json.loads((work / f"{k[0]}0" / be / "metrics.json").read_text())["ate_rmse_m"]
               for be in ("ekf", "gtsam")} for k in runs}
    med = {k: statistics.median(v) for k, v in runs.items()}
    med_in = {k: statistics.median(v) for k, v in inputs.items()}
    print(f"run={args.run} frames={run.n_frames} size={run.camera.width}x{run.camera.height} bag={args.format}/"
          f"{args.images} ({size / 1e6:.0f} MB, exported in {t_export:.1f} s) reps={args.reps} "
          f"cpus={os.cpu_count()} load_average_at_start={load0:.1f}")
    print(f"trunkslam run, median of {args.reps}: folder {med['folder']:.1f} s, bag {med['bag']:.1f} s, "
          f"bag / folder = {med['bag'] / med['folder']:.3f} (target < 1.10); all: folder "
          f"{', '.join(f'{v:.1f}' for v in runs['folder'])}, bag {', '.join(f'{v:.1f}' for v in runs['bag'])}")
    print(f"input alone (open, check, read every frame), median of {args.reps}: folder {med_in['folder']:.2f} s, "
          f"bag {med_in['bag']:.2f} s ({1e3 * med_in['folder'] / run.n_frames:.1f} / "
          f"{1e3 * med_in['bag'] / run.n_frames:.1f} ms per frame)")
    print(f"ATE: folder {ate['folder']}, bag {ate['bag']}; same to 1e-9: "
          f"{all(abs(ate['folder'][b] - ate['bag'][b]) < 1e-9 for b in ate['folder'])}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
