"""Fit the shipped colour model (``landmarks/data/default_color_model.json``) from real and rendered bark.

Thesis section 2.2.1: a Gaussian mixture in RGB, EM from k-means, K by MDL (Eq. 2.6). Training pixels:
the trunk pixels of the even-numbered cherry photographs (``../shared/data/cherry``, odd K held out)
and the trunk pixels (``masks/``, tree_id + 1 > 0) of every ``--every``-th frame of simulator runs of
TUNING seeds only (the shipped model: seeds 1, 4 and 5 of every built-in scene; the figures in the README
are reported on seeds 2 and 3),
each image 5x5 median filtered as in section 2.2.1. The two sources are subsampled to fixed numbers
of pixels (``--cherry-pixels``, ``--sim-pixels``), so that the ratio is chosen, not the data's sizes.

    .venv/bin/python benchmarks/fit_default_color.py --runs /tmp/ts_tune/park_s1,... \
        -o landmarks/data/default_color_model.json

With ``--background``, a mixture of the runs' background colours (non-trunk pixels more than 3 px from
every trunk mask, ``--per-frame`` per frame) for ``DetectorParams.background_model``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cherry_pixels(folder: Path, params) -> tuple[np.ndarray, int]:
    import cv2

    from landmarks._color_fit import _training_pixels

    chunks, n = [], 0
    for img_path in sorted((folder / "images").iterdir(), key=lambda f: int(f.stem) if f.stem.isdigit() else -1):
        if not img_path.stem.isdigit() or int(img_path.stem) % 2:
            continue  # odd K: held out for evaluation
        m = cv2.imread(str(folder / "masks" / f"{img_path.stem}.png"), cv2.IMREAD_UNCHANGED)
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if m is None or img is None:
            continue
        if m.ndim == 3:
            m = cv2.cvtColor(m, cv2.COLOR_BGR2RGB)
        chunks.append(_training_pixels([cv2.cvtColor(img, cv2.COLOR_BGR2RGB)], [m], params))
        n += 1
    return np.concatenate(chunks), n


def _run_name(run, d) -> str:
    """'scene seed K' of a run directory, for the model's provenance."""
    scene = run.scene.get("name", Path(d).name) if isinstance(run.scene, dict) else Path(d).name
    return f"{scene} seed {run.seed}"


def _run_pixels(run_dirs, every: int, params, erode: int = 0) -> tuple[np.ndarray, int, list]:
    """Trunk pixels of every ``every``-th frame of the runs, 5x5 median filtered (section 2.2.1).

    ``erode`` > 0 keeps only pixels at least ``erode`` px inside a trunk mask (a (2 erode + 1)-square
    erosion of all trunks' union): the thesis selects tree-coloured patches *inside* trunks by hand,
    and at a trunk's outline the 5x5 median mixes in the colours of what lies behind (moss, fog, sky),
    which on thin distant trunks is most of their pixels.
    """
    import cv2
    import sim

    from landmarks._color_fit import _training_pixels

    chunks, n, names = [], 0, []
    for d in run_dirs:
        run = sim.read_run(d)
        names.append(_run_name(run, d))
        for i in range(0, run.n_frames, every):
            m = run.mask(i) > 0
            if erode > 0:
                m = cv2.erode(m.astype(np.uint8), np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)) > 0
            if m.sum() < 10:
                continue
            chunks.append(_training_pixels([run.frame(i)], [m.astype(np.uint8)], params))
            n += 1
    return np.concatenate(chunks), n, names


def _background_pixels(run_dirs, every: int, params, per_frame: int, rng) -> tuple[np.ndarray, int, list]:
    """Non-trunk pixels (more than 3 px from every trunk's mask) of every ``every``-th frame,
    5x5 median filtered, ``per_frame`` drawn at random from each frame."""
    import cv2
    import sim

    chunks, n, names = [], 0, []
    for d in run_dirs:
        run = sim.read_run(d)
        names.append(_run_name(run, d))
        for i in range(0, run.n_frames, every):
            img = run.frame(i)
            u8 = img if img.dtype == np.uint8 else np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
            u8 = cv2.medianBlur(u8, params.median_size)
            near = cv2.dilate((run.mask(i) > 0).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
            sel = u8[~near].astype(np.float64)
            if len(sel):
                chunks.append(sel[rng.choice(len(sel), min(per_frame, len(sel)), replace=False)])
                n += 1
    return np.concatenate(chunks), n, names


def fit_background(a, params, rng) -> int:
    """--background: a mixture of background colours (sky, ground, foliage) of the tuning runs."""
    from landmarks._color_fit import fit_color_model

    runs = [p for p in a.runs.split(",") if p]
    px, n_frames, names = _background_pixels(runs, a.every, params, a.per_frame, rng)
    px = px[rng.choice(len(px), min(a.sim_pixels, len(px)), replace=False)]
    prov = {
        "description": (
            f"Background colours: {len(px)} pixels, 5x5 median filtered, drawn from the non-trunk pixels "
            f"(more than 3 px from every trunk mask) of {n_frames} frames (every {a.every}th) of simulator "
            f"runs of tuning seeds only: {', '.join(names)}. EM from k-means, K by MDL over "
            f"1..{a.max_components}. Used by DetectorParams.background_model (likelihood-ratio colour check)."
        ),
        "sources": {"sim_frames": n_frames, "sim_pixels": int(len(px)), "sim_runs": names},
        "tool": "benchmarks/fit_default_color.py --background",
    }
    model = fit_color_model(pixels=px, params=params, provenance=prov, progress=True)
    model.save(a.output)
    print(f"background K = {model.n_components} -> {a.output}")
    return 0


def fit_runs_only(a, params, rng, runs, argv) -> int:
    """--cherry-pixels 0: a tree model from the runs' trunk pixels alone (one environment's bark, as the
    thesis fits its GMM to bark samples of the environment it works in)."""
    from landmarks._color_fit import fit_color_model

    rendered, n_frames, names = _run_pixels(runs, a.every, params, a.erode)
    px = rendered[rng.choice(len(rendered), min(a.sim_pixels, len(rendered)), replace=False)]
    prov = {
        "description": (
            f"Fitted on {len(px)} of the {len(rendered)} trunk pixels (masks/ > 0"
            + (f", at least {a.erode} px inside a trunk" if a.erode else "") + "), 5x5 median filtered "
            f"(section 2.2.1), of {n_frames} frames (every {a.every}th) of simulator runs of tuning seeds "
            f"only: {', '.join(names)} (no photographs). Detector figures are reported on other seeds. EM "
            f"from k-means, K by MDL (Eq. 2.6) over 1..{a.max_components}."
        ),
        "sources": {"sim_frames": n_frames, "sim_pixels": int(len(rendered)), "sim_runs": names},
        "tool": "benchmarks/fit_default_color.py",
        "command": "benchmarks/fit_default_color.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    model = fit_color_model(pixels=px, params=params, provenance=prov, progress=True)
    model.save(a.output)
    print(f"K = {model.n_components} -> {a.output}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True, help="comma-separated run directories (tuning seeds only)")
    ap.add_argument("--every", type=int, default=4, help="use every N-th frame of each run")
    ap.add_argument("--cherry", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "cherry"))
    ap.add_argument("--cherry-pixels", type=int, default=30000,
                    help="pixels sampled from the photos (0: the runs' bark alone, no photos)")
    ap.add_argument("--sim-pixels", type=int, default=30000, help="pixels sampled from the renders")
    ap.add_argument("--max-components", type=int, default=8)
    ap.add_argument("--erode", type=int, default=0,
                    help="use only trunk pixels at least this many px inside a mask (0: every mask pixel, "
                         "as the shipped default model; scene_color_lowcontrast.json: 2)")
    ap.add_argument("--background", action="store_true",
                    help="fit a mixture of background (non-trunk) colours of the runs instead")
    ap.add_argument("--per-frame", type=int, default=400, help="--background: pixels drawn per frame")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args(argv)
    from landmarks._color_fit import ColorTrainParams, fit_color_model

    params = ColorTrainParams(max_components=a.max_components)
    rng = np.random.default_rng(0)
    if a.background:
        return fit_background(a, params, rng)
    runs = [p for p in a.runs.split(",") if p]
    if a.cherry_pixels == 0:  # a model of one environment's bark: the runs alone
        return fit_runs_only(a, params, rng, runs, argv)
    cherry, n_photos = _cherry_pixels(Path(a.cherry), params)
    rendered, n_frames, names = _run_pixels(runs, a.every, params, a.erode)
    parts = [x[rng.choice(len(x), min(k, len(x)), replace=False)]
             for x, k in ((cherry, a.cherry_pixels), (rendered, a.sim_pixels))]
    prov = {
        "description": (
            "Fitted on two samples of trunk pixels, 5x5 median filtered (section 2.2.1): "
            f"(a) {len(parts[0])} of the {len(cherry)} trunk pixels (mask colour (128,0,0)) of the "
            f"{n_photos} even-numbered cherry-orchard photographs (public repository "
            "MachineLearningVisionRG/AgriVision-Cherry on GitHub, 'Single Cherry Dataset', commit 25ab4bb; "
            "dormant cherry trees, ZED Mini, January 2022; no licence stated by its authors, only these "
            "derived numbers are shipped; odd-numbered photographs held out); (b) "
            f"{len(parts[1])} of the {len(rendered)} trunk pixels (masks/ > 0) of {n_frames} frames "
            f"(every {a.every}th) of simulator runs of tuning seeds only: {', '.join(names)}. "
            "Detector figures are reported on other seeds. EM from k-means, K by MDL (Eq. 2.6) over "
            f"1..{a.max_components}."
        ),
        "sources": {"cherry_photos": n_photos, "cherry_pixels": int(len(cherry)),
                    "sim_frames": n_frames, "sim_pixels": int(len(rendered)), "sim_runs": names},
        "tool": "benchmarks/fit_default_color.py",
        "command": "benchmarks/fit_default_color.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    model = fit_color_model(pixels=np.concatenate(parts), params=params, provenance=prov, progress=True)
    model.save(a.output)
    print(f"K = {model.n_components} -> {a.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
