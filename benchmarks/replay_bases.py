"""Replay the base refinement (``landmarks._base``, not in the thesis) on cached trunk choices.

The base refinement runs after the trunk choice of thesis 2.7.5.4 and changes nothing before it, so
its input (the chosen pairs, the colour distance map, the intensity and the RGB image of each frame)
can be computed once and the refinement replayed with many ``BaseParams`` variants in seconds. Each
variant is scored with docs/formats.md's protocol (``evaluate_frame``) and its noisy detections are split
by the signed base error against the true base (v positive = below the foot):

    high   base more than half a true width above the true base
    low    base more than half a true width below it
    u      off mainly in u (neither of the above)

    .venv/bin/python benchmarks/replay_bases.py cache --runs RUN[,RUN...] --step 6 --out DIR
    .venv/bin/python benchmarks/replay_bases.py score --cache DIR \\
        --variant "rule='mean',max_rows=3.0,max_rows_px=60" --variant "" --variant "surround_th=0.05"

(``--variant ""`` is the default ``BaseParams()``; every variant is comma-separated field=value, Python
literals.) The cache holds the chosen pairs of the code it was made with: re-make it after any change
before the base refinement. The default ``"surround"`` rule was chosen this way.
"""

from __future__ import annotations

import argparse
import ast
import collections
import os
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

import landmarks._detector as _det  # noqa: E402
from landmarks._base import BaseParams, extend_bases  # noqa: E402
from landmarks._detector import Trunk, run_detector  # noqa: E402
from landmarks._evaluate import evaluate_frame  # noqa: E402


def cache_run(run_dir: str, step: int, out: Path, method: str = "edgeflow") -> Path:
    """Run the detector on every ``step``-th frame and store the base refinement's inputs (pickle)."""
    import sim
    from landmarks._color import ColorModel

    run = sim.read_run(run_dir)
    cm = ColorModel.for_scene(run.scene)
    seen = {}
    orig = _det.extend_bases

    def spy(pairs, cdm, intensity, params=None, image=None):
        seen.update(pairs=list(pairs), cdm=cdm, intensity=intensity, image=image)
        return orig(pairs, cdm, intensity, params, image=image)

    frames = []
    _det.extend_bases = spy
    try:
        for i in range(0, run.n_frames, step):
            seen.clear()
            s = run_detector(run.frame(i), method=method, color_model=cm)
            if s.scale != (1.0, 1.0):
                raise ValueError("replay_bases: runs must be at the working resolution (640 px wide)")
            st = s.stages
            frames.append(dict(frame=i, pairs=seen.get("pairs", []), cdm=st.cdm, intensity=st.intensity,
                               image=st.image, mask=run.mask(i), labels=run.labels(i)))
    finally:
        _det.extend_bases = orig
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{Path(run_dir).name}.pkl"
    with open(path, "wb") as f:
        pickle.dump(dict(run=Path(run_dir).name, frames=frames), f, protocol=4)
    return path


def parse_variant(spec: str) -> BaseParams:
    """``BaseParams`` with the comma-separated ``field=value`` items of ``spec`` (Python literals)."""
    kw = {}
    for item in filter(None, (x.strip() for x in spec.split(","))):
        key, eq, val = item.partition("=")
        if not eq:
            raise ValueError(f"--variant: expected field=value, got {item!r}")
        kw[key.strip()] = ast.literal_eval(val.strip())
    return BaseParams(**kw)


def score(cached: list, params: BaseParams) -> dict:
    """N, C, F, clean and the noisy kinds (high / low / u) of one variant, per run."""
    out = {}
    for d in cached:
        c = collections.Counter()
        for fr in d["frames"]:
            ex = extend_bases(fr["pairs"], fr["cdm"], fr["intensity"], params, image=fr["image"])
            ts = sorted((Trunk.from_pair(q) for q in ex), key=lambda t: t.base[0])  # as choose_trunks
            res = evaluate_frame(ts, fr["mask"], fr["labels"])
            c.update(N=res.N, C=res.C, F=res.F, clean=res.clean)
            info = {int(t["tree_id"]): t for t in fr["labels"]["trunks"]}
            for k, tid in enumerate(res.assigned):
                if tid < 0 or not info[tid].get("salient"):
                    continue
                w = float(info[tid]["width_px"])
                du, dv = np.asarray(ts[k].base) - np.asarray(info[tid]["base_uv"], float)
                if np.hypot(du, dv) >= w / 2:  # noisy (docs/formats.md step 5)
                    c["high" if dv < -w / 2 else "low" if dv > w / 2 else "u"] += 1
        out[d["run"]] = c
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a1 = sub.add_parser("cache", help="run the detector once per frame and store the refinement's inputs")
    a1.add_argument("--runs", required=True, help="comma-separated run directories")
    a1.add_argument("--step", type=int, default=6)
    a1.add_argument("--method", default="edgeflow", choices=("edgeflow", "gabor"))
    a1.add_argument("--out", required=True, help="cache directory")
    a2 = sub.add_parser("score", help="replay BaseParams variants on a cache")
    a2.add_argument("--cache", required=True)
    a2.add_argument("--runs", default=None, help="comma-separated run names in the cache (default: all)")
    a2.add_argument("--variant", action="append", default=None,
                    help="BaseParams fields, e.g. \"rule='mean',mu_th=10.0\" (repeatable; \"\" = defaults)")
    a = ap.parse_args(argv)
    if a.cmd == "cache":
        for rd in a.runs.split(","):
            print("cached", cache_run(rd, a.step, Path(a.out), a.method), flush=True)
        return 0
    files = sorted(Path(a.cache).glob("*.pkl"))
    if a.runs:
        files = [Path(a.cache) / f"{r}.pkl" for r in a.runs.split(",")]
    cached = []
    for f in files:
        with open(f, "rb") as fh:
            cached.append(pickle.load(fh))
    for spec in a.variant or [""]:
        per = score(cached, parse_variant(spec))
        tot = sum(per.values(), collections.Counter())
        C = max(tot["C"], 1)
        print(f"[{spec or 'defaults'}] N {tot['N']} recall {tot['C'] / max(tot['N'], 1):.3f} F {tot['F']} "
              f"clean {tot['clean']}/{tot['C']} ({tot['clean'] / C:.1%}); noisy high {tot['high']} low {tot['low']} "
              f"u {tot['u']}; clean per run " + " ".join(f"{r}:{c['clean']}/{c['C']}" for r, c in per.items()),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
