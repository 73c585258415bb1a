"""What a detector's errors cost the closed loop: cached detections replayed with one error class removed.

Each detection is assigned to a labelled trunk by docs/formats.md's protocol (``landmarks.evaluate_frame``,
through the run's masks); then the loop's back ends (``trunkslam._closed_loop.run_backend``, the scene's
loop preset) run on the same detections with, per variant, a ``+``-joined set of changes:

    u       the true base u (the labelled trunk's ``base_uv``) on every matched detection
    v       the true base v on every matched detection
    nofa    the unmatched detections (false alarms) left out
    ids     the true tree ids given (known association; false alarms, having no tree, left out) with the
            own association's cuts applied by hand (border-cut trunks for the back ends that drop them,
            flat-ground ranges beyond ``max_detection_range_m``)
    cur     nothing changed

Usage (one RUN:DETECTIONS pair per run; DETECTIONS is a loop cache's ``detections/`` folder)::

    .venv/bin/python benchmarks/error_split.py --preset dense_stand \\
        runs/forest_s2_640f_640x480:cache/forest_s2_640f_edgeflow/detections [...] \\
        --variants cur,u,v,u+v,nofa,u+v+nofa,ids,u+v+ids
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cache_pairs import run_detection_pairs  # noqa: E402

CHANGES = ("cur", "u", "v", "nofa", "ids")
FIELDS = ("ate_rmse_m", "odometry_ate_rmse_m", "map_rmse_m", "spurious_landmarks", "landmarks")


def parse_variant(spec: str) -> frozenset:
    """The set of changes of one variant (``"u+v+nofa"``); ValueError naming an unknown change."""
    parts = frozenset(p for p in spec.split("+") if p)
    bad = parts - set(CHANGES)
    if not parts or bad:
        raise ValueError(f"variant {spec!r}: expected '+'-joined changes from {CHANGES}, got {sorted(bad) or spec!r}")
    return parts - {"cur"}


def match_run(run, frames) -> list:
    """Per frame, per detection: (tree id, true base (u, v) or None), or None for an unmatched detection."""
    from landmarks._evaluate import evaluate_frame

    out = []
    for i, trunks in enumerate(frames):
        labels = run.labels(i)
        res = evaluate_frame(trunks, run.mask(i), labels)
        info = {int(t["tree_id"]): t for t in labels["trunks"]}
        row = []
        for tid in res.assigned:
            lab = info.get(int(tid)) if tid is not None and int(tid) >= 0 else None
            row.append(None if lab is None else
                       (int(tid), None if lab.get("base_uv") is None else tuple(map(float, lab["base_uv"]))))
        out.append(row)
    return out


def build(run, frames, match, parts: frozenset, backend: str, params) -> list:
    """The ``FrameDetections`` of every frame with the variant's changes applied."""
    from slam._observations import observations_from_pixels
    from trunkslam._closed_loop import FrameDetections, cut_by_border, within_range
    from trunkslam._map_resolve import base_width_px

    trees = {int(t.tree_id) for t in run.trees if t.kind == "tree"}
    width = int(run.camera.width)
    dets = []
    for trunks, row in zip(frames, match):
        new, ids = [], []
        for t, m in zip(trunks, row):
            if m is None and parts & {"nofa", "ids"}:
                continue
            if m is not None and m[1] is not None:
                u, v = t.base
                t = replace(t, base=(float(m[1][0] if "u" in parts else u), float(m[1][1] if "v" in parts else v)))
            new.append(t)
            ids.append(m[0] if m is not None and m[0] in trees else None)
        if "ids" in parts:
            keep = [j for j, t in enumerate(new) if backend in params.border_trunks or not cut_by_border(t, width)]
            new, ids = [new[j] for j in keep], [ids[j] for j in keep]
            if new:
                b = np.array([t.base for t in new], dtype=float).reshape(-1, 2)
                w = [base_width_px(t) for t in new] if params.observation.range_to_axis else None
                near = within_range(observations_from_pixels(b, run.camera, params.observation, widths_px=w),
                                    params.max_detection_range_m)
                if near is not None:
                    new, ids = [new[j] for j in near], [ids[j] for j in near]
        else:
            ids = [None] * len(new)
        dets.append(FrameDetections(np.array([t.base for t in new], dtype=float).reshape(-1, 2), ids, new, 0.0))
    return dets


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="RUN:DETECTIONS (a run directory and its cached detections)")
    ap.add_argument("--variants", default="cur,u,v,u+v,nofa,u+v+nofa,ids,u+v+ids",
                    help="comma-separated variants, each a '+'-joined set of changes (see the module's text)")
    ap.add_argument("--backends", default="gtsam,ekf", help="comma-separated back ends")
    ap.add_argument("--preset", default="dense_stand", choices=("default", "dense_stand"),
                    help="the loop's parameters: LoopParams() or LoopParams.dense_stand()")
    ap.add_argument("--out", default=None, help="JSON file for every result (optional)")
    a = ap.parse_args(argv)
    variants = [(v, parse_variant(v)) for v in a.variants.split(",")]
    pairs = run_detection_pairs(a.pairs)
    if a.out is not None and not Path(a.out).parent.is_dir():
        raise SystemExit(f"--out {a.out!r}: its folder does not exist; create it first")

    from landmarks._io import read_detections
    from sim import read_run
    from trunkslam._closed_loop import LoopParams, run_backend

    base = LoopParams.dense_stand() if a.preset == "dense_stand" else LoopParams()
    known = replace(base, detector="oracle", association="known")   # the ids come from the masks
    results = []
    for run_dir, det_dir in pairs:
        run = read_run(run_dir)
        frames = [read_detections(det_dir / f"{i:06d}.json")[1] for i in range(run.n_frames)]
        match = match_run(run, frames)
        for name, parts in variants:
            for be in a.backends.split(","):
                params = known if "ids" in parts else base
                m = run_backend(be, run, build(run, frames, match, parts, be, params), params,
                                progress=False).metrics
                results.append({"run": run_dir.name, "variant": name, "backend": be, **{k: m[k] for k in FIELDS}})
                print(f"{run_dir.name} {name} {be}: ATE {m['ate_rmse_m']:.3f} m, map {m['map_rmse_m']:.3f} m, "
                      f"spurious {m['spurious_landmarks']}", flush=True)
    for name, _ in variants:
        for be in a.backends.split(","):
            r = [x for x in results if x["variant"] == name and x["backend"] == be]
            print(f"mean {name} {be}: ATE {np.mean([x['ate_rmse_m'] for x in r]):.3f} m, map "
                  f"{np.mean([x['map_rmse_m'] for x in r]):.3f} m, spurious "
                  f"{np.mean([x['spurious_landmarks'] for x in r]):.1f}")
    if a.out is not None:
        Path(a.out).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
