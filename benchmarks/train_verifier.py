"""Fit the learned verification of chosen trunks (``landmarks._verify``) on annotated detections.

The detector runs with the verification off and a single level (the input's own width, no coarse
levels of ``landmarks._pyramid``) on the tuning part of each annotated set; every chosen
trunk gets the regional attributes of ``landmarks._verify.trunk_features`` and a label from the set's
scoring rule (docs/formats.md): correct (1) or false alarm (0); detections the rule ignores (a box
under the height threshold, a trunk that is not salient, an unannotated part of a cherry photo) are
left out. A logistic regression (scikit-learn, standardised features, L2) is fitted with the three
sources weighted equally, and written as ``trunkslam-verifier/1`` JSON with its provenance.

    .venv/bin/python benchmarks/train_verifier.py --out landmarks/data/verifier_vine_sim.json \
        [--vine ../shared/data/vine --vine-photos 4477:4834] [--cherry ../shared/data/cherry --cherry-photos 0:160] \
        [--runs RUN,RUN,... --step 5] [--cache /tmp/trunkslam_verifier] [--C 1.0]

The shipped model (``landmarks/data/verifier_vine_sim.json``): vineyard SAM_4477..SAM_4833, cherry
K 0..159, simulator seeds 1 and 2 of park, forest and lowcontrast (``trunkslam simulate --scene S
--frames 150 --seed N``, every 5th frame, ``--step 5``); the validation and held-out blocks of the
photo sets are never read here. Its threshold (``VerifyParams.threshold``) was chosen on the
validation blocks (vineyard 4834:4980, cherry 160:240). The features of each sample are cached under --cache (keyed by the detector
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


def _labelled(steps, result) -> tuple[np.ndarray, np.ndarray]:
    """Features of the chosen trunks of one detection and their labels (1 correct, 0 false alarm)."""
    from landmarks._verify import trunk_features

    st = steps.stages
    X = trunk_features(steps.chosen, st.image, st.cdm, st.intensity, steps.edges)
    keep = sorted(set(result.correct) | set(result.false_alarm))
    y = np.array([1.0 if d in set(result.correct) else 0.0 for d in keep])
    return X[keep].reshape(-1, X.shape[1]), y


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

    from landmarks._detector import run_detector

    tag = hashlib.sha1(repr(params).encode()).hexdigest()[:10]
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
            steps = run_detector(rgb, method="edgeflow", color_model=cm, params=params)
            Xi, yi = _labelled(steps, scorer(steps.trunks))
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
    # One level, the input's own width, as the shipped model was fitted: the features are those of
    # ``steps.chosen`` and the labels index ``steps.trunks``, the same list only without coarse levels.
    base = DetectorParams()
    params = replace(base, verify=replace(base.verify, enabled=False), pyramid=replace(base.pyramid, levels=()))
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
