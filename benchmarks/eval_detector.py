"""Detector accuracy and speed on simulator runs and on the cherry photos (the detector's targets).

For every scene and seed a run directory is rendered once (``sim.simulate``, cached under --cache),
then every method is scored with the protocol of docs/formats.md (``trunkslam.evaluate_detector_run``); the cherry
photos (``../shared/data/cherry``, skipped when absent) are scored with the photo-folder variant.
Speed: median wall time of ``detect_trunks`` per 640x480 frame (part 1 + grouping) and of the
grouping alone, over the first --speed-frames frames of each scene's first seed.

    .venv/bin/python benchmarks/eval_detector.py --scenes park,forest,lowcontrast,urban \
        --seeds 2 --frames 300 --methods edgeflow,gabor,asmar --json out.json

Tuning was done on seed 1; report on other seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from landmarks import evaluate_photos  # noqa: E402
from landmarks._evaluate import format_table  # noqa: E402
from trunkslam import evaluate_detector_run  # noqa: E402
from landmarks._detector import run_detector  # noqa: E402


def _run_dir(cache: Path, scene: str, seed: int, frames: int) -> Path:
    import sim._simulate as simulate_mod

    d = cache / f"{scene}_seed{seed}_{frames}"
    if not (d / "run.json").exists():
        print(f"rendering {scene} seed {seed} ({frames} frames) -> {d}", file=sys.stderr)
        simulate_mod.simulate(scene, d, frames=frames, seed=seed, force=True, progress=True)
    return d


def speed(run_dir: Path, methods, n: int = 30, color_model=None) -> dict:
    """Median total and grouping-only milliseconds per frame over the first ``n`` frames."""
    import sim

    run = sim.read_run(run_dir)
    out = {}
    for m in methods:
        tot, grp = [], []
        for i in range(min(n, run.n_frames)):
            s = run_detector(run.frame(i), method=m, color_model=color_model)
            tot.append(s.timings["total_ms"])
            grp.append(s.timings["total_ms"] - s.timings["edges_ms"])
        out[m] = {"median_total_ms": float(np.median(tot)), "median_grouping_ms": float(np.median(grp)),
                  "frames": len(tot)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="park,forest,lowcontrast,urban")
    ap.add_argument("--seeds", default="2", help="comma-separated seeds (tuning used seed 1)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--step", type=int, default=1, help="score every N-th frame")
    ap.add_argument("--methods", default="edgeflow,gabor,asmar")
    ap.add_argument("--cache", default="/tmp/trunkslam_eval_runs")
    ap.add_argument("--cherry", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "cherry"))
    ap.add_argument("--cherry-limit", type=int, default=None)
    ap.add_argument("--color-model", default=None,
                    help="colour model for the simulator runs (default: packaged); see README")
    ap.add_argument("--cherry-color-model", default=None, help="colour model for the photos (default: packaged)")
    ap.add_argument("--background-model", default=None,
                    help="mixture of background colours for DetectorParams.background_model (simulator runs)")
    ap.add_argument("--speed-frames", type=int, default=30)
    ap.add_argument("--json", default=None, help="write all results to this JSON file")
    a = ap.parse_args(argv)
    methods = a.methods.split(",")
    from landmarks._color import ColorModel

    sim_cm = ColorModel.load(a.color_model) if a.color_model else None
    det_params = None
    if a.background_model:
        from landmarks._detector import DetectorParams

        det_params = DetectorParams(background_model=ColorModel.load(a.background_model))
    photo_cm = ColorModel.load(a.cherry_color_model) if a.cherry_color_model else None
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    results = {"scenes": {}, "speed": {}, "cherry": None}
    for scene in a.scenes.split(","):
        for seed in [int(s) for s in a.seeds.split(",")]:
            d = _run_dir(cache, scene, seed, a.frames)
            scores = [evaluate_detector_run(d, m, frames=range(0, a.frames, a.step), color_model=sim_cm,
                                   detector_params=det_params, progress=True)
                      for m in methods]
            print(f"\n{scene}, seed {seed}, {len(range(0, a.frames, a.step))} frames")
            print(format_table(scores), flush=True)
            results["scenes"][f"{scene}/seed{seed}"] = {s.method: s.to_dict() for s in scores}
            if scene not in results["speed"] and a.speed_frames > 0:
                results["speed"][scene] = speed(d, methods, a.speed_frames, sim_cm)
                print(f"speed ({scene}):", json.dumps(results["speed"][scene]), flush=True)
    cherry = Path(a.cherry)
    if (cherry / "images").is_dir():
        scores = [evaluate_photos(cherry, m, color_model=photo_cm, limit=a.cherry_limit, progress=True)
                  for m in methods]
        print(f"\ncherry photos ({cherry})")
        print(format_table(scores))
        results["cherry"] = {s.method: s.to_dict() for s in scores}
    else:
        print(f"cherry photos not found at {cherry}: skipped", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
