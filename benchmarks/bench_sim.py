"""Simulator speed: a full `trunkslam simulate` run (render + masks + labels + PNG/JSON writing).

Usage:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_sim.py [--scene park] [--frames 300] [--size 640x480]

Prints the wall time of the whole run (world building included), the per-frame rate, the process's CPU
time (a fairer number on a shared machine: llvmpipe renders with threads), and the median per-frame
render time (RGB + segmentation + labels, in memory) over the same poses.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="park")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--render-frames", type=int, default=60, help="frames for the in-memory median")
    args = ap.parse_args(argv)

    from sim import build_world, simulate, trajectory
    from sim._simulate import parse_size

    def cpu():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    size = parse_size(args.size)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), cpu()
        simulate(args.scene, Path(tmp) / "run", frames=args.frames, size=size, progress=False)
        wall, cpu_s = time.perf_counter() - t0, cpu() - c0
    w = build_world(args.scene, size=size)
    _, poses = trajectory(w.spec.traversal)
    n = min(args.render_frames, len(poses))
    idx = [int(i * (len(poses) - 1) / max(n - 1, 1)) for i in range(n)]
    w.render(poses[0])
    dts = []
    for i in idx:
        t = time.perf_counter()
        w.render(poses[i], i)
        dts.append(time.perf_counter() - t)
    w.close()
    print(f"scene={args.scene} frames={args.frames} size={args.size} backend={os.environ.get('MUJOCO_GL')} "
          f"cpus={os.cpu_count()} python={platform.python_version()} load_average_at_start={load0:.1f}")
    print(f"simulate: {wall:.1f} s wall for {args.frames} frames = {args.frames / wall:.2f} frames/s "
          f"({1000 * wall / args.frames:.0f} ms/frame incl. world building and writing); "
          f"CPU time {cpu_s:.1f} s (all threads of this process)")
    print(f"render (in memory, RGB + segmentation + labels): median {1000 * statistics.median(dts):.0f} ms/frame "
          f"over {n} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
