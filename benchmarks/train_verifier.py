"""Fit the learned verification of chosen trunks (``landmarks._verify``) on annotated detections.

The detector runs with the verification off on the tuning part of each annotated set, each of its
levels alone (the input's own width and the coarse levels of ``landmarks._pyramid``, as the
verification sees them before the levels are merged); every chosen trunk of a level gets the regional
attributes of ``landmarks._verify.trunk_features`` and a label from the set's scoring rule
(docs/formats.md) applied to that level's trunks: correct (1) or false alarm (0); a coarse trunk that
would replace a correct trunk of the finer levels without being correct itself is a false alarm too
(kept, it costs that trunk). Detections the rule ignores (a box
under the height threshold, a trunk that is not salient, an unannotated part of a cherry photo) are
left out. A logistic regression (scikit-learn, standardised features, L2) is fitted with the three
sources weighted equally, and written as ``trunkslam-verifier/1`` JSON with its provenance.

    .venv/bin/python benchmarks/train_verifier.py --out landmarks/data/verifier_vine_sim.json \
        [--vine ../shared/data/vine --vine-photos 4477:4834] [--cherry ../shared/data/cherry --cherry-photos 0:160] \
        [--runs RUN,RUN,... --step 5] [--cache /tmp/trunkslam_verifier] [--C 1.0]

The shipped model (``landmarks/data/verifier_vine_sim.json``): vineyard SAM_4477..SAM_4833, cherry
K 0..159, simulator seeds 1 and 2 of park, forest and lowcontrast (``trunkslam simulate --scene S
--frames 150 --seed N``, every 5th frame, ``--step 5``); the validation and held-out blocks of the
photo sets are never read here. Its threshold (``VerifyParams.threshold``) was chosen by
cross-validation on the tuning blocks (folds of 40 consecutive photo numbers). The features of each sample are cached under --cache (keyed by the detector
parameters), so refits with another C are quick.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def _number(stem: str) -> int:
    nums = re.findall(r"\d+", stem)
    return int(nums[-1]) if nums else -1


def _block(spec: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+):(\d+)", spec)
    if m is None:
        raise ValueError(f"expected START:STOP photo numbers, got {spec!r}")
    return int(m.group(1)), int(m.group(2))


def _labelled(steps, result, displaces=None) -> tuple[np.ndarray, np.ndarray]:
    """Features of the chosen trunks of one detection and their labels (1 correct, 0 false alarm).

    ``steps`` is a detection of a single level (no coarse levels), so its ``trunks`` are its
    ``chosen`` in order and the scorer's indices are those of ``chosen``. ``displaces`` (one bool per
    trunk, optional) marks the trunks of a coarse level that would replace a correct trunk of the
    finer levels: those not correct themselves are false alarms, even where the rule ignores them."""
    from landmarks._verify import trunk_features

    st = steps.stages
    X = trunk_features(steps.chosen, st.image, st.cdm, st.intensity, steps.edges)
    correct = set(result.correct)
    extra = set(np.flatnonzero(displaces).tolist()) if displaces is not None else set()
    keep = sorted(correct | set(result.false_alarm) | extra)
    y = np.array([1.0 if d in correct else 0.0 for d in keep])
    return X[keep].reshape(-1, X.shape[1]), y


def _levels(rgb, cm, params):
    """The detections of each level the detector runs on an image (its own width, then the coarse ones).

    The verification runs on each level's chosen trunks before the levels are merged, so each level
    is a sample of its own, scored alone."""
    from dataclasses import replace

    from landmarks._detector import coarse_widths, run_detector

    single = replace(params, pyramid=replace(params.pyramid, levels=()))
    fine = run_detector(rgb, method="edgeflow", color_model=cm, params=single)
    out = [fine]
    for w in coarse_widths(fine.work_image.shape[:2], params.pyramid):
        out.append(run_detector(rgb, method="edgeflow", color_model=cm, params=replace(single, working_width=w)))
    return out


def _level_labels(levels, scorer, widen: float):
    """Features and labels of every level of one image (:func:`_labelled`), with the displacing test.

    A coarse trunk displaces when it clashes (``landmarks._pyramid.clashes``) with a trunk of the
    finer levels merged so far (verification off) that its own level's scoring found correct."""
    from landmarks._pyramid import clashes, merge_levels

    out, merged, good = [], [], set()
    for k, st in enumerate(levels):
        res = scorer(st.trunks)
        disp = None
        if k:
            disp = np.array([any(id(q) in good for q in clashes(merged, t, widen)) for t in st.trunks], bool)
        out.append(_labelled(st, res, disp))
        good |= {id(st.trunks[i]) for i in res.correct}
        merged = list(st.trunks) if k == 0 else merge_levels(merged, st.trunks, widen)
    return np.concatenate([q[0] for q in out]), np.concatenate([q[1] for q in out])


def _samples(a):
    """(source, key, loader) of every sample; loader returns (rgb, scorer, color_model)."""
    from landmarks._color import ColorModel
    from landmarks._color_fit import trunk_mask_from_array
    from landmarks._evaluate import _photo_pairs, evaluate_frame, evaluate_photo_frame, read_rgb
    from landmarks._evaluate_boxes import box_photo_pairs, evaluate_box_frame, read_yolo_boxes

    out = []
    if a.vine and Path(a.vine).is_dir():
        lo, hi = _block(a.vine_photos)
        for img, lab in box_photo_pairs(a.vine):
            if lo <= _number(img.stem) < hi:
                def load(img=img, lab=lab):
                    rgb = read_rgb(img)
                    boxes = read_yolo_boxes(lab, rgb.shape[:2])
                    return rgb, (lambda d: evaluate_box_frame(d, boxes)), None
                out.append(("vine", img.stem, load))
    if a.cherry and Path(a.cherry).is_dir():
        import cv2

        lo, hi = _block(a.cherry_photos)
        for img, m in _photo_pairs(Path(a.cherry)):
            if lo <= _number(img.stem) < hi:
                def load(img=img, m=m):
                    raw = cv2.imread(str(m), cv2.IMREAD_UNCHANGED)
                    if raw.ndim == 3:
                        raw = cv2.cvtColor(raw[..., :3], cv2.COLOR_BGR2RGB)
                    tm = trunk_mask_from_array(raw, str(m))
                    return read_rgb(img), (lambda d: evaluate_photo_frame(d, tm)), None
                out.append(("cherry", img.stem, load))
    if a.runs:
        import sim

        for rd in a.runs.split(","):
            run = sim.read_run(rd)
            cm = ColorModel.for_scene(run.scene)
            for i in range(0, run.n_frames, a.step):
                def load(run=run, i=i, cm=cm):
                    return run.frame(i), (lambda d: evaluate_frame(d, run.mask(i), run.labels(i))), cm
                out.append(("sim", f"{Path(rd).name}_{i:06d}", load))
    return out


def collect(a, params):
    """Features and labels of every sample, cached per sample."""
    from tqdm import tqdm

    from landmarks._verify import FEATURES

    tag = hashlib.sha1((repr(params) + repr(FEATURES) + "per level, displacing").encode()).hexdigest()[:10]
    cache = Path(a.cache) / tag
    cache.mkdir(parents=True, exist_ok=True)
    X, y, src = [], [], []
    for source, key, load in tqdm(_samples(a), desc="features", unit="image"):
        f = cache / f"{source}_{key}.npz"
        if f.exists():
            z = np.load(f)
            Xi, yi = z["X"], z["y"]
        else:
            rgb, scorer, cm = load()
            Xi, yi = _level_labels(_levels(rgb, cm, params), scorer, params.pyramid.widen)
            np.savez(f, X=Xi, y=yi)
        X.append(Xi)
        y.append(yi)
        src += [source] * len(yi)
    return np.concatenate(X), np.concatenate(y), np.array(src)


def fit(X, y, src, C: float = 1.0):
    """Logistic regression on standardised features, each source weighted equally."""
    from sklearn.linear_model import LogisticRegression

    from landmarks._verify import VerifierModel

    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    scale[scale < 1e-9] = 1.0
    w = np.zeros(len(y))
    for s in np.unique(src):
        w[src == s] = len(y) / (len(np.unique(src)) * np.sum(src == s))
    lr = LogisticRegression(C=C, max_iter=2000)
    lr.fit((X - mean) / scale, y, sample_weight=w)
    return VerifierModel(mean, scale, lr.coef_[0].copy(), float(lr.intercept_[0]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="model JSON to write (trunkslam-verifier/1)")
    ap.add_argument("--vine", default=str(SHARED / "vine"), help="boxed vineyard photos (skipped if absent)")
    ap.add_argument("--vine-photos", default="4477:4834", help="tuning block of photo numbers START:STOP")
    ap.add_argument("--cherry", default=str(SHARED / "cherry"), help="masked cherry photos (skipped if absent)")
    ap.add_argument("--cherry-photos", default="0:160", help="tuning block of photo numbers START:STOP")
    ap.add_argument("--runs", default="", help="comma-separated simulator run directories (tuning seeds)")
    ap.add_argument("--step", type=int, default=5, help="every N-th frame of each run")
    ap.add_argument("--cache", default="/tmp/trunkslam_verifier", help="per-sample feature cache")
    ap.add_argument("--C", type=float, default=1.0, help="inverse L2 strength of the logistic regression")
    a = ap.parse_args(argv)
    from dataclasses import replace

    from landmarks._detector import DetectorParams

    out = Path(a.out)
    if out.exists() and out.is_dir():
        raise ValueError(f"--out: {out} is a folder; give a .json file")
    params = replace(DetectorParams(), verify=replace(DetectorParams().verify, enabled=False))
    X, y, src = collect(a, params)
    if len(np.unique(y)) < 2:
        raise ValueError("need both correct detections and false alarms to fit; add samples")
    model = fit(X, y, src, a.C)
    counts = ", ".join(f"{s}: {int(np.sum(src == s))} detections, {int(y[src == s].sum())} correct"
                       for s in np.unique(src))
    runs = ", ".join(Path(r).name for r in a.runs.split(",") if r)
    prov = (f"benchmarks/train_verifier.py, C = {a.C}; vineyard photos {a.vine_photos} (humain-lab/vine-trunk, "
            f"Badeka et al. 2020), cherry photos {a.cherry_photos} (AgriVision-Cherry), simulator runs [{runs}] "
            f"every {a.step}th frame; {counts}. Only these numbers are derived from the photos.")
    from landmarks._verify import VerifierModel

    VerifierModel(model.mean, model.scale, model.coef, model.intercept, prov).save(out)
    print(prov)
    from landmarks._verify import FEATURES

    for name, c in sorted(zip(FEATURES, model.coef), key=lambda t: -abs(t[1])):
        print(f"  {name:20s} {c:+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
