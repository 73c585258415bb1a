"""Speed and edge-following benchmark of the detector's appearance stages (thesis 2.1-2.6).

Speed: median milliseconds per stage and in total over 640x480 frames (the cherry photographs resized
to 640x480, or the frames of a simulator run directory with --run), plus the process CPU time per
frame and the load average, because the machine is shared.

    .venv/bin/python benchmarks/bench_detector.py speed [--photos DIR | --run RUN] [--frames 60]

Total: the whole detector (``landmarks.detect_trunks`` with its defaults: both parts, the verification, the
coarse levels when they fit) per 640x480 frame, median wall time and process CPU time over --frames frames
spread over each run, one line per run, with the load average beside it (the 150 ms budget is a median over
a run on a quiet machine):

    .venv/bin/python benchmarks/bench_detector.py total --runs RUN[,RUN...] [--frames 60]

Edge following: on the held-out (odd K) cherry photographs at their native size, for every row of
the annotated trunk (mask colour (128, 0, 0), largest connected component) each side (the leftmost and
rightmost trunk pixel) counts as followed if an edge pixel of the map lies within --tol px of it in
that row; the fraction of followed rows is reported per side, for the Modified Edge Flow, the
Gabor-based edges, their union and an intensity-only Canny, and at control columns 10 px outside
each side (the density of unrelated edges).

    .venv/bin/python benchmarks/bench_detector.py follow [--photos DIR | --run RUN] [--tol 2] [--limit N]

With --run, the salient trunks (docs/formats.md) of --frames frames spread over a simulator run are used,
each side being the leftmost / rightmost pixel of the trunk's mask in each row.

Grouping: the time of the grouping steps alone (part 1's stages computed once per frame beforehand;
wall medians per step and the thread CPU time, which the other processes on the machine disturb less):

    .venv/bin/python benchmarks/bench_detector.py grouping --run RUN [--frames 20] [--repeat 2] [--method M]

Bases: the base error (detected base - true foot, pixels) of the correct detections with the thesis's
base (2.7.5.4) and with the base refinement (``landmarks._base``), per run:

    .venv/bin/python benchmarks/bench_detector.py bases --runs RUN[,RUN...] [--step 8] [--method edgeflow]

Compare: the detector at another commit (``git archive`` of its ``landmarks/`` into a temporary
directory, imported as ``landmarks_ref``) against the working tree, on the same frames in one
process, old and new alternated frame by frame: the trunk lists must be equal (every field of every
trunk within --tol), and the median wall time per frame (whole detector and grouping alone), the
calling thread's CPU time and the CPU critical path (part 1's ``cpu_critical_path``, the busier of
its two threads per phase, plus the calling thread's CPU time outside part 1: the time on two idle
cores) of each version are printed with their ratio (the machine is shared: only the ratio within
one run means something):

    .venv/bin/python benchmarks/bench_detector.py compare --ref COMMIT --runs RUN[,RUN...] [--frames 12]
        [--first 40] [--methods edgeflow,gabor,asmar] [--tol 1e-9]

(``--first 40`` adds frames 0..39 of every run: the frames ``eval_detector.py --speed-frames 40`` times.)
The check to run before every speed change of the detector (exit status 1 if any trunk list differs):

    .venv/bin/python benchmarks/bench_detector.py compare --ref HEAD \
        --runs /tmp/ts_eval2/park_seed2_300,/tmp/ts_eval2/forest_seed2_300 --frames 12 --first 40
    .venv/bin/python benchmarks/bench_detector.py compare --ref HEAD \
        --runs LOWCONTRAST_RUN,URBAN_RUN --frames 20

Caveat: in about 4 of 10 photos the annotation outline is burnt into the pixels and creates edges
exactly on the annotated sides; the numbers are optimistic by that much (Canny sees them too).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from landmarks import ColorModel, EdgeFlowParams, StageParams, compute_stages  # noqa: E402

DEFAULT_PHOTOS = ROOT.parent / "shared" / "data" / "cherry"


def _stems(photos: Path, odd_only: bool):
    stems = sorted((p.stem for p in (photos / "images").glob("*.jpg")), key=lambda s: int(s) if s.isdigit() else 0)
    if odd_only:
        stems = [s for s in stems if s.isdigit() and int(s) % 2 == 1]
    return stems


def _read(photos: Path, stem: str):
    img = cv2.cvtColor(cv2.imread(str(photos / "images" / f"{stem}.jpg")), cv2.COLOR_BGR2RGB)
    m = cv2.cvtColor(cv2.imread(str(photos / "masks" / f"{stem}.png")), cv2.COLOR_BGR2RGB)
    trunk = (m[..., 0] == 128) & (m[..., 1] == 0) & (m[..., 2] == 0)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(trunk.astype(np.uint8), connectivity=8)
    if n > 1:
        trunk = lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return img, trunk


def _frames_from_run(run: str, n: int):
    import sim

    if not hasattr(sim, "read_run"):
        raise SystemExit("sim.read_run is not available; use --photos")
    r = sim.read_run(run)
    idx = np.linspace(0, len(r) - 1, min(n, len(r))).round().astype(int)
    return r, idx, [r.frame(int(i)) for i in idx]


def _run_trunks(r, i: int):
    """Salient trunks of frame i of a simulator run: boolean masks (docs/formats.md labels)."""
    mask = r.mask(i)
    out = []
    for t in r.labels(i)["trunks"]:
        if t.get("salient"):
            m = mask == int(t["tree_id"]) + 1
            if m.sum() >= 200:
                out.append(m)
    return out


def speed(args) -> None:
    if args.run:
        _, _, frames = _frames_from_run(args.run, args.frames)
        source = f"{len(frames)} frames of simulator run {args.run}"
    else:
        photos = Path(args.photos)
        stems = _stems(photos, odd_only=False)[: args.frames]
        frames = [cv2.resize(_read(photos, s)[0], (640, 480), interpolation=cv2.INTER_AREA) for s in stems]
        source = f"{len(frames)} cherry photos resized to 640x480"
    w, h = frames[0].shape[1], frames[0].shape[0]
    params = StageParams(edgeflow=EdgeFlowParams(propagation=args.propagation))
    model = ColorModel.default()
    compute_stages(frames[0], model, params)  # warm-up: filter-bank cache, imports
    load0 = os.getloadavg()
    rows, cpu = [], []
    for _ in range(args.repeat):
        for f in frames:
            c0 = time.process_time()
            st = compute_stages(f, model, params)
            cpu.append((time.process_time() - c0) * 1e3)
            rows.append(st.timings)
    load1 = os.getloadavg()
    keys = list(rows[0].keys())
    print(f"appearance stages (thesis 2.1-2.6), {source} ({w}x{h}), {len(rows)} runs, "
          f"propagation={args.propagation}, colour model K={model.n_components}")
    print(f"load average before {load0[0]:.2f} / after {load1[0]:.2f} on {os.cpu_count()} cores")
    for k in keys:
        v = np.array([r[k] for r in rows])
        print(f"  {k:28s} median {np.median(v):7.1f} ms   p10 {np.percentile(v, 10):7.1f}   p90 {np.percentile(v, 90):7.1f}")
    print(f"  {'process CPU time / frame':28s} median {np.median(cpu):7.1f} ms (both threads)")


def _side_fraction(edges: np.ndarray, trunk: np.ndarray, tol: float, shift: float = 0.0):
    rows = np.nonzero(trunk.any(axis=1))[0]
    w = trunk.shape[1]
    cols = np.arange(w)
    hit_l, hit_r = [], []
    for v in rows:
        us = np.nonzero(trunk[v])[0]
        for side, u, out in ((-1, us[0] - 0.5, hit_l), (1, us[-1] + 0.5, hit_r)):
            u = u + side * shift
            near = np.abs(cols - u) <= tol
            out.append(bool(edges[v, near].any()))
    return float(np.mean(hit_l)), float(np.mean(hit_r))


def follow(args) -> None:
    model = ColorModel.default()
    names = ["edgeflow", "gabor", "union", "canny"]
    res = {n: [] for n in names}
    ctrl = {n: [] for n in names}
    t0 = time.time()
    if args.run:
        r, idx, frames = _frames_from_run(args.run, args.frames)
        items = [(f, _run_trunks(r, int(i))) for i, f in zip(idx, frames)]
        what = f"{len(items)} frames of simulator run {args.run} (salient trunks)"
    else:
        photos = Path(args.photos)
        stems = _stems(photos, odd_only=True)
        if args.limit:
            stems = stems[: args.limit]
        items = []
        for s in stems:
            img, trunk = _read(photos, s)
            items.append((img, [trunk]))
        what = f"{len(items)} held-out cherry photos (odd K, native size)"
    n_sides = 0
    for i, (img, trunks) in enumerate(items):
        if not trunks:
            continue
        st = compute_stages(img, model)
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        canny = cv2.Canny(cv2.GaussianBlur(gray, (0, 0), 1.4), 30, 90) > 0
        maps = {"edgeflow": st.edgeflow_edges, "gabor": st.gabor_edges,
                "union": st.edgeflow_edges | st.gabor_edges, "canny": canny}
        for trunk in trunks:
            n_sides += 2
            for n, e in maps.items():
                res[n] += list(_side_fraction(e, trunk, args.tol))
                ctrl[n] += list(_side_fraction(e, trunk, args.tol, shift=10.0))
        if (i + 1) % 20 == 0:
            print(f"  {i + 1}/{len(items)} images, {time.time() - t0:.0f} s", file=sys.stderr)
    print(f"edge following on {what}, {n_sides} trunk sides, tolerance {args.tol} px")
    print(f"  {'map':10s} {'mean':>6s} {'median':>7s} {'>=50%':>7s} {'>=80%':>7s}   control 10 px outside (mean)")
    for n in names:
        a = np.array(res[n])
        print(f"  {n:10s} {a.mean():6.3f} {np.median(a):7.3f} {np.mean(a >= 0.5):7.3f} {np.mean(a >= 0.8):7.3f}"
              f"   {np.mean(ctrl[n]):.3f}")


def bases(args) -> None:
    """Base errors of the correct detections, with the thesis's base and with the base refinement."""
    import sim
    from landmarks._base import BaseParams
    from landmarks._detector import DetectorParams, run_detector
    from landmarks._evaluate import evaluate_frame

    print(f"base errors, {args.method}, every {args.step}th frame; dv > 0: detected base below the true foot")
    for run_dir in args.runs.split(","):
        run = sim.read_run(run_dir)
        for name, bp in (("thesis base", BaseParams(extend=False)), ("base refinement", BaseParams())):
            params = DetectorParams(base=bp)
            N = C = clean = 0
            e = []
            for i in range(0, run.n_frames, args.step):
                s = run_detector(run.frame(i), method=args.method, params=params)
                lab = run.labels(i)
                res = evaluate_frame(s.trunks, run.mask(i), lab)
                info = {int(t["tree_id"]): t for t in lab["trunks"]}
                N, C, clean = N + res.N, C + res.C, clean + res.clean
                for d in res.correct:  # salient trunks matched: the protocol's correct detections
                    k = info[res.assigned[d]]
                    du, dv = np.asarray(s.trunks[d].base) - np.asarray(k["base_uv"], dtype=np.float64)
                    e.append((du, dv, float(k["width_px"])))
            e = np.array(e).reshape(-1, 3)
            av = np.abs(e[:, 1])
            print(f"  {Path(run_dir).name:24s} {name:16s} N {N:4d} recall {C / max(N, 1):.3f} clean {clean / max(C, 1):.3f}  "
                  f"|dv| px median {np.median(av):.1f} p75 {np.percentile(av, 75):.1f}, <= 3 px {np.mean(av <= 3):.2f}; "
                  f"dv median {np.median(e[:, 1]):+.1f}; above the foot by > w/2 {int(np.sum(e[:, 1] < -e[:, 2] / 2))}, "
                  f"below by > w/2 {int(np.sum(e[:, 1] > e[:, 2] / 2))}", flush=True)


def grouping(args) -> None:
    """Grouping steps' time per frame with part 1's stages computed once per frame beforehand."""
    import sim

    import landmarks._stages as stages_module
    from landmarks._detector import run_detector

    run = sim.read_run(args.run)
    frames = [run.frame(i) for i in range(min(args.frames, run.n_frames))]
    real = stages_module.compute_stages
    done: dict = {}

    def cached(rgb, color_model=None, params=None, **kw):  # the same stages object for the same frame
        key = hash(rgb.tobytes())  # run_detector hands over a new array every call
        if key not in done:
            done[key] = real(rgb, color_model=color_model, params=params, **kw)
        return done[key]

    stages_module.compute_stages = cached
    try:
        for f in frames:
            run_detector(f, method=args.method)  # stages computed here, once
        load0 = os.getloadavg()
        rows, cpu = [], []
        for _ in range(args.repeat):
            for f in frames:
                c0 = time.thread_time()
                rows.append(run_detector(f, method=args.method).timings)
                cpu.append((time.thread_time() - c0) * 1e3)
        load1 = os.getloadavg()
    finally:
        stages_module.compute_stages = real
    print(f"grouping steps (thesis 2.7), {args.method}, {len(frames)} frames of {args.run} x {args.repeat}, "
          f"stages cached; load average before {load0[0]:.2f} / after {load1[0]:.2f}")
    for k in rows[0]:
        if k not in ("edges_ms", "total_ms"):
            print(f"  {k:20s} median {np.median([r[k] for r in rows]):7.1f} ms (wall)")
    grp = [r["total_ms"] - r["edges_ms"] for r in rows]
    print(f"  {'grouping total':20s} median {np.median(grp):7.1f} ms (wall)")
    print(f"  {'thread CPU time':20s} median {np.median(cpu):7.1f} ms")


def _import_ref(commit: str, dest: Path):
    """``landmarks/`` at ``commit`` as the package ``landmarks_ref`` (imported from ``dest``)."""
    import importlib
    import re
    import subprocess
    import tarfile
    import io

    blob = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "landmarks"], check=True,
                          capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(blob)) as tf:
        tf.extractall(dest, filter="data")
    pkg = dest / "landmarks_ref"
    (dest / "landmarks").rename(pkg)
    for f in pkg.glob("*.py"):  # absolute imports and package data point at the copy
        t = f.read_text()
        t = re.sub(r"\bfrom landmarks\b", "from landmarks_ref", t)
        t = re.sub(r"\bimport landmarks\b", "import landmarks_ref", t)
        t = t.replace('files("landmarks")', 'files("landmarks_ref")')
        f.write_text(t)
    sys.path.insert(0, str(dest))
    return importlib.import_module("landmarks_ref._detector")


def _same_trunks(a, b, tol: float) -> bool:
    if len(a) != len(b):
        return False
    for s, t in zip(a, b):
        if not (np.allclose(s.base, t.base, rtol=0, atol=tol) and np.allclose(s.top, t.top, rtol=0, atol=tol)
                and abs(s.width - t.width) <= tol and abs(s.score - t.score) <= tol
                and s.left.shape == t.left.shape and s.right.shape == t.right.shape
                and np.allclose(s.left, t.left, rtol=0, atol=tol) and np.allclose(s.right, t.right, rtol=0, atol=tol)):
            return False
    return True


def compare(args) -> int:
    """Detections and time per frame of the detector at ``args.ref`` against the working tree."""
    import tempfile

    import sim
    from landmarks._detector import run_detector

    methods = args.methods.split(",")
    with tempfile.TemporaryDirectory(prefix="trunkslam_ref_") as tmp:
        ref = _import_ref(args.ref, Path(tmp))
        items = []
        for run_dir in args.runs.split(","):
            r = sim.read_run(run_dir)
            idx = np.linspace(0, r.n_frames - 1, min(args.frames, r.n_frames)).round().astype(int)
            if args.first:  # also frames 0..first-1: the speed frames of eval_detector.py
                idx = np.union1d(idx, np.arange(min(args.first, r.n_frames)))
            items += [(Path(run_dir).name, int(i), r.frame(int(i))) for i in idx]
        for m in methods:  # warm-up: filter-bank caches, imports
            ref.run_detector(items[0][2], method=m)
            run_detector(items[0][2], method=m)
        load0 = os.getloadavg()
        res = {m: {"old": [], "new": [], "diff": []} for m in methods}
        for k, (name, i, f) in enumerate(items):
            for m in methods:
                out = {}
                order = ("old", "new") if k % 2 == 0 else ("new", "old")  # alternate who goes first
                for who in order:
                    fn = ref.run_detector if who == "old" else run_detector
                    c0 = time.thread_time()
                    s = fn(f, method=m)
                    cpu = (time.thread_time() - c0) * 1e3
                    out[who] = s
                    # two idle cores: part 1's critical path (its busier thread per phase) + the rest of
                    # this thread's CPU time (grouping, resizing); asmar has no part 1 stages
                    st = s.stages.timings if s.stages is not None else {"cpu_critical_path": 0.0, "cpu_main": 0.0}
                    est = st["cpu_critical_path"] + cpu - st["cpu_main"]
                    res[m][who].append((s.timings["total_ms"], s.timings["total_ms"] - s.timings["edges_ms"], cpu, est))
                if not _same_trunks(out["old"].trunks, out["new"].trunks, args.tol):
                    res[m]["diff"].append(f"{name}#{i}")
        load1 = os.getloadavg()
    print(f"compare {args.ref} (old) against the working tree (new): {len(items)} frames "
          f"({args.runs}), load average before {load0[0]:.2f} / after {load1[0]:.2f} on {os.cpu_count()} cores")
    bad = 0
    for m in methods:
        o, n = np.array(res[m]["old"]), np.array(res[m]["new"])
        mo, mn = np.median(o, axis=0), np.median(n, axis=0)
        d = res[m]["diff"]
        bad += len(d)
        print(f"  {m:9s} wall total {mo[0]:6.1f} -> {mn[0]:6.1f} ms ({mn[0] / mo[0]:.2f}x), grouping {mo[1]:6.1f} -> "
              f"{mn[1]:6.1f} ms ({mn[1] / mo[1]:.2f}x); main-thread CPU {mo[2]:6.1f} -> {mn[2]:6.1f} ms "
              f"({mn[2] / mo[2]:.2f}x); CPU critical path {mo[3]:6.1f} -> {mn[3]:6.1f} ms ({mn[3] / mo[3]:.2f}x); "
              f"trunk lists differ in {len(d)} of {len(o)} frames" + (f": {', '.join(d[:12])}" if d else ""))
    return 1 if bad else 0


def total(args) -> None:
    import statistics

    from landmarks import detect_trunks

    for run in args.runs.split(","):
        _, _, frames = _frames_from_run(run, args.frames)
        detect_trunks(frames[0])   # warm-up: imports, the packaged models, OpenCV's thread pool
        load0 = os.getloadavg()[0]
        wall, cpu = [], []
        for f in frames:
            t0, c0 = time.perf_counter(), time.process_time()
            detect_trunks(f)
            wall.append(1000 * (time.perf_counter() - t0))
            cpu.append(1000 * (time.process_time() - c0))
        print(f"{Path(run).name}: {len(frames)} frames, wall median {statistics.median(wall):6.1f} ms "
              f"(p90 {np.percentile(wall, 90):6.1f}), process CPU median {statistics.median(cpu):6.1f} ms; "
              f"load average {load0:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    a = sub.add_parser("speed")
    a.add_argument("--photos", default=str(DEFAULT_PHOTOS))
    a.add_argument("--run", default=None, help="simulator run directory (needs sim.read_run)")
    a.add_argument("--frames", type=int, default=60)
    a.add_argument("--repeat", type=int, default=1)
    a.add_argument("--propagation", choices=["rows", "2d"], default="rows")
    b = sub.add_parser("follow")
    b.add_argument("--photos", default=str(DEFAULT_PHOTOS))
    b.add_argument("--tol", type=float, default=2.0)
    b.add_argument("--limit", type=int, default=0)
    b.add_argument("--run", default=None, help="simulator run directory (salient trunks of its labels)")
    b.add_argument("--frames", type=int, default=60)
    c = sub.add_parser("bases")
    c.add_argument("--runs", required=True, help="comma-separated simulator run directories")
    c.add_argument("--step", type=int, default=8)
    c.add_argument("--method", default="edgeflow")
    g = sub.add_parser("grouping")
    g.add_argument("--run", required=True, help="simulator run directory")
    g.add_argument("--frames", type=int, default=20)
    g.add_argument("--repeat", type=int, default=2)
    g.add_argument("--method", default="edgeflow")
    t = sub.add_parser("total", help="the whole detector's time per frame over simulator runs")
    t.add_argument("--runs", required=True, help="comma-separated simulator run directories")
    t.add_argument("--frames", type=int, default=60, help="frames per run, spread over the run")
    k = sub.add_parser("compare")
    k.add_argument("--ref", default="HEAD", help="commit whose landmarks/ is the reference (default HEAD)")
    k.add_argument("--runs", required=True, help="comma-separated simulator run directories")
    k.add_argument("--frames", type=int, default=12, help="frames per run, spread over the run")
    k.add_argument("--methods", default="edgeflow,gabor,asmar")
    k.add_argument("--tol", type=float, default=1e-9, help="largest difference of any trunk field")
    k.add_argument("--first", type=int, default=0,
                   help="also the first N frames of every run (eval_detector.py --speed-frames N times them)")
    args = ap.parse_args(argv)
    if args.mode == "compare":
        return compare(args)
    if args.mode == "total":
        total(args)
        return 0
    if args.mode == "grouping":
        grouping(args)
        return 0
    if args.mode == "bases":
        bases(args)
        return 0
    if not args.run:
        if not Path(args.photos, "images").is_dir():
            raise SystemExit(f"no photos at {args.photos}; pass --photos DIR (images/K.jpg, masks/K.png)")
    speed(args) if args.mode == "speed" else follow(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
