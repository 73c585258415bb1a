"""Detector evaluation of docs/formats.md (thesis section 3.1.3 made exact).

Frames come in as arrays (a simulator run's frames are scored by ``trunkslam.evaluate_detector_run``);
photo folders (``images/K.*`` and ``masks/K.png``, the layout of the cherry set) are read through OpenCV.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment

__all__ = [
    "EvalParams",
    "FrameResult",
    "DetectorScore",
    "overlap_matrix",
    "evaluate_frame",
    "photo_ground_truth",
    "evaluate_photo_frame",
    "evaluate_photos",
    "format_table",
]


@dataclass(frozen=True)
class EvalParams:
    """Constants of the evaluation protocol (docs/formats.md, "Detector evaluation").

    Attributes
    ----------
    n_points : int
        Points sampled evenly on the segment base -> top (20).
    dilate_px : float
        Each trunk mask is dilated by this radius (3 px, Euclidean disk).
    min_overlap : float
        Minimum overlap of an assignable pair (0.5).
    photo_min_area : int
        Photo folders: a connected trunk component of at least this many pixels is a salient trunk
        (200 px).
    """

    n_points: int = 20
    dilate_px: float = 3.0  # pixels
    min_overlap: float = 0.5  # fraction
    photo_min_area: int = 200  # pixels


@dataclass
class FrameResult:
    """Counts of one frame and the assignment (detection index -> tree_id, or -1).

    ``clean_trees`` lists the trunks whose assigned detection is clean; ``base_tree`` (photo folders
    only, else -1) is the salient component holding the annotated trunk's base, its lowest."""

    N: int = 0
    C: int = 0
    F: int = 0
    M: int = 0
    clean: int = 0
    noisy: int = 0
    assigned: list = field(default_factory=list)
    correct: list = field(default_factory=list)
    false_alarm: list = field(default_factory=list)
    clean_trees: list = field(default_factory=list)
    base_tree: int = -1


@dataclass
class DetectorScore:
    """Counts summed over frames and the rates of docs/formats.md."""

    method: str = ""
    frames: int = 0
    N: int = 0
    C: int = 0
    F: int = 0
    M: int = 0
    clean: int = 0
    noisy: int = 0
    false_alarm_lower_bound: bool = False
    ms_per_frame: float = float("nan")
    photos_annotated: int = 0
    photos_found: int = 0
    photos_base_clean: int = 0

    def add(self, r: FrameResult) -> None:
        self.frames += 1
        self.N += r.N
        self.C += r.C
        self.F += r.F
        self.M += r.M
        self.clean += r.clean
        self.noisy += r.noisy
        if r.base_tree >= 0:  # a photo of one annotated trunk, masked in one or more pieces
            self.photos_annotated += 1
            self.photos_found += r.C > 0
            self.photos_base_clean += r.base_tree in r.clean_trees

    @property
    def recall(self) -> float:
        return self.C / self.N if self.N else float("nan")  # P_recall = C / N (Eq. 3.1)

    @property
    def false_alarm(self) -> float:
        return self.F / (self.C + self.F) if (self.C + self.F) else float("nan")  # P_fa = F / (C + F)

    @property
    def miss(self) -> float:
        return self.M / self.N if self.N else float("nan")  # P_miss = M / N

    @property
    def precision(self) -> float:
        fa = self.false_alarm
        return 1.0 - fa if np.isfinite(fa) else float("nan")

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if (np.isfinite(p) and np.isfinite(r) and p + r > 0) else float("nan")

    @property
    def clean_rate(self) -> float:
        return self.clean / self.C if self.C else float("nan")

    @property
    def photo_found_rate(self) -> float:
        """Photo folders: the share of the photos whose annotated trunk has a correct detection on any piece."""
        return self.photos_found / self.photos_annotated if self.photos_annotated else float("nan")

    @property
    def photo_base_clean_rate(self) -> float:
        """Photo folders: of the photos whose trunk is found, the share whose base piece has a clean detection."""
        return self.photos_base_clean / self.photos_found if self.photos_found else float("nan")

    def to_dict(self) -> dict:
        """The counts and rates as JSON-ready values (NaN as None); the per-photo ones only for photo folders."""
        d = asdict(self)
        photo = ("photos_annotated", "photos_found", "photos_base_clean", "photo_found_rate", "photo_base_clean_rate")
        for k in ("recall", "false_alarm", "miss", "precision", "f1", "clean_rate") + photo[3:]:
            v = getattr(self, k)
            d[k] = None if not np.isfinite(v) else float(v)
        if not np.isfinite(d["ms_per_frame"]):
            d["ms_per_frame"] = None
        if not self.photos_annotated:  # frames of a run, or boxed photos: no one-trunk-per-photo figures
            for k in photo:
                del d[k]
        return d


def _segments(detections) -> np.ndarray:
    """(D, 2, 2) array of [base, top] from Trunk objects or (base, top) pairs."""
    segs = []
    for k, d in enumerate(detections):
        if hasattr(d, "base") and hasattr(d, "top"):
            segs.append([d.base, d.top])
        else:
            a = np.asarray(d, dtype=np.float64)
            if a.shape != (2, 2):
                raise ValueError(f"detections[{k}]: expected a Trunk or a (base, top) pair, got shape {a.shape}")
            segs.append(a)
    return np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)


def _sample_points(segs: np.ndarray, n: int) -> np.ndarray:
    """(D, n, 2) points evenly spaced from base to top, both ends included (step 1)."""
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    return segs[:, None, 0, :] + t * (segs[:, None, 1, :] - segs[:, None, 0, :])


def overlap_matrix(detections, mask: np.ndarray, tree_ids, params: EvalParams | None = None) -> np.ndarray:
    """overlap(d, k): fraction of d's sample points on trunk k's mask dilated by 3 px (steps 1-2).

    Parameters
    ----------
    detections : list of Trunk or (base, top) pairs
    mask : ndarray (H, W) int
        0 = no trunk, tree_id + 1 = a pixel of that tree's trunk.
    tree_ids : sequence of int
    params : EvalParams, optional

    Returns
    -------
    ndarray (D, K) float
    """
    p = params or EvalParams()
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected a 2-D (H, W) label image, got shape {mask.shape}")
    segs = _segments(detections)
    ids = np.asarray(list(tree_ids), dtype=np.int64)
    D, K = segs.shape[0], ids.size
    if D == 0 or K == 0:
        return np.zeros((D, K))
    H, W = mask.shape
    pts = np.round(_sample_points(segs, p.n_points)).astype(np.int64)  # nearest pixel
    r = int(np.floor(p.dilate_px))
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (dx**2 + dy**2) <= p.dilate_px**2 + 1e-9
    dx, dy = dx[disk], dy[disk]
    uu = pts[..., 0, None] + dx  # (D, n, S)
    vv = pts[..., 1, None] + dy
    inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
    lab = np.where(inside, mask[np.clip(vv, 0, H - 1), np.clip(uu, 0, W - 1)], 0)
    out = np.zeros((D, K))
    for k, tid in enumerate(ids):
        hit = np.any(lab == tid + 1, axis=2)  # point within 3 px of trunk k's mask
        out[:, k] = hit.mean(axis=1)
    return out


def _assign(O: np.ndarray, min_overlap: float, base_dist: np.ndarray | None = None) -> list[tuple[int, int]]:
    """One-to-one assignment maximising the summed overlap among pairs with overlap >= 0.5.

    Ties (equal overlaps, common when two detections lie on one trunk) are broken in favour of
    the detection whose base is nearer the trunk's base: a term below 1e-6 is added, too small
    to change any assignment with different overlaps (overlaps are multiples of 1/20).
    """
    if O.size == 0:
        return []
    valid = O >= min_overlap
    if not valid.any():
        return []
    W = np.where(valid, O, 0.0)
    if base_dist is not None:
        W = W + np.where(valid, 1e-7 / (1.0 + base_dist), 0.0)
    rows, cols = linear_sum_assignment(W, maximize=True)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if valid[r, c]]


def evaluate_frame(detections, mask: np.ndarray, labels: dict, params: EvalParams | None = None) -> FrameResult:
    """Score one frame (docs/formats.md steps 1-5).

    Parameters
    ----------
    detections : list of Trunk or (base, top) pairs
    mask : ndarray (H, W) uint16
        Trunk mask of the run (tree_id + 1 per pixel).
    labels : dict
        ``{"trunks": [{"tree_id", "base_uv", "width_px", "salient", ...}]}``.
    params : EvalParams, optional

    Returns
    -------
    FrameResult

    Notes
    -----
    Visible trunks are the tree_ids present in the mask (and any labelled salient trunk);
    a visible trunk without a label entry is treated as not salient ("don't care").
    """
    p = params or EvalParams()
    if not isinstance(labels, dict) or "trunks" not in labels:
        raise ValueError("labels: expected a dict with a 'trunks' list (docs/formats.md labels/*.json)")
    mask = np.asarray(mask)
    info = {int(t["tree_id"]): t for t in labels["trunks"]}
    present = set((np.unique(mask[mask > 0]).astype(np.int64) - 1).tolist())
    salient = {tid for tid, t in info.items() if t.get("salient")}
    ids = sorted(present | salient)
    dets = list(detections)
    O = overlap_matrix(dets, mask, ids, p)
    segs = _segments(dets)
    gt_base = np.array([info[t]["base_uv"] if t in info else [np.nan, np.nan] for t in ids], dtype=np.float64).reshape(-1, 2)
    dist = np.hypot(*(segs[:, None, 0, :] - gt_base[None, :, :]).transpose(2, 0, 1)) if segs.size else np.zeros((0, len(ids)))
    dist = np.where(np.isfinite(dist), dist, 1e9)
    pairs = _assign(O, p.min_overlap, dist)
    res = FrameResult(N=len(salient), assigned=[-1] * len(dets))
    matched = set()
    for d, k in pairs:
        tid = ids[k]
        res.assigned[d] = tid
        if tid in salient:
            matched.add(tid)
            res.C += 1
            res.correct.append(d)
            t = info[tid]
            base = _segments([dets[d]])[0, 0]
            dist = float(np.hypot(*(base - np.asarray(t["base_uv"], dtype=np.float64))))
            if dist < float(t["width_px"]) / 2.0:  # clean: |d.base - k.base_uv| < width_px / 2
                res.clean += 1
                res.clean_trees.append(tid)
            else:
                res.noisy += 1
    for d in range(len(dets)):
        if res.assigned[d] == -1:
            res.F += 1
            res.false_alarm.append(d)
    res.M = len(salient - matched)
    return res


def photo_ground_truth(trunk_mask: np.ndarray, params: EvalParams | None = None) -> tuple[np.ndarray, dict]:
    """Ground truth of an annotated photo (docs/formats.md, photo-folder variant).

    Parameters
    ----------
    trunk_mask : ndarray (H, W) bool
        Trunk pixels (see ``landmarks._color_fit.trunk_mask_from_array`` for the file conventions).

    Returns
    -------
    label_mask : ndarray (H, W) int32
        Component index + 1 per trunk pixel (8-connected components).
    labels : dict
        ``{"trunks": [...]}``: components of at least ``photo_min_area`` px are salient, with
        ``base_uv`` the centre of the component's lowest row (the bottom of its axis), ``width_px``
        its mean row width and ``bbox``; smaller components are visible but not salient.
    """
    p = params or EvalParams()
    m = np.asarray(trunk_mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"trunk_mask: expected a 2-D (H, W) mask, got shape {m.shape}")
    lab, n = ndimage.label(m, structure=np.ones((3, 3), bool))
    trunks = []
    for k, sl in enumerate(ndimage.find_objects(lab)):
        comp = lab[sl] == k + 1
        area = int(comp.sum())
        rows_w = comp.sum(axis=1)
        rows = np.flatnonzero(rows_w)
        bottom = rows[-1]
        cols = np.flatnonzero(comp[bottom])
        base = [float(sl[1].start + cols.mean()), float(sl[0].start + bottom)]
        trunks.append({
            "tree_id": k,
            "base_uv": base,
            "width_px": float(rows_w[rows].mean()),
            "bbox": [int(sl[1].start), int(sl[0].start), int(sl[1].stop - 1), int(sl[0].stop - 1)],
            "salient": area >= p.photo_min_area,
        })
    return lab.astype(np.int32), {"trunks": trunks}


def evaluate_photo_frame(detections, trunk_mask: np.ndarray, params: EvalParams | None = None) -> FrameResult:
    """Score one annotated photo; false alarms are a lower bound (docs/formats.md).

    Notes
    -----
    Everything outside the annotated components is "not annotated". A detection counts as a false
    alarm only if it is not assigned and either overlaps (>= 0.5) an annotated trunk that another
    detection was assigned to, or the mean u of its sample points lies within the bounding-box
    columns of an annotated trunk. Other unassigned detections are ignored.
    """
    p = params or EvalParams()
    lab, labels = photo_ground_truth(trunk_mask, p)
    res = evaluate_frame(detections, lab, labels, p)
    dets = list(detections)
    sal = [t for t in labels["trunks"] if t["salient"]]
    if sal:  # the annotated trunk's base: the lowest row of its lowest salient piece
        res.base_tree = max(sal, key=lambda t: t["base_uv"][1])["tree_id"]
    if not res.false_alarm:
        return res
    ids = [t["tree_id"] for t in sal]
    O = overlap_matrix([dets[d] for d in res.false_alarm], lab, ids, p) if ids else np.zeros((len(res.false_alarm), 0))
    kept = []
    for row, d in enumerate(res.false_alarm):
        twice = bool(ids) and bool(np.any(O[row] >= p.min_overlap))
        seg = _segments([dets[d]])
        u_mean = float(_sample_points(seg, p.n_points)[0, :, 0].mean())
        in_cols = any(t["bbox"][0] <= u_mean <= t["bbox"][2] for t in sal)
        if twice or in_cols:
            kept.append(d)
    res.false_alarm = kept
    res.F = len(kept)
    return res


def _photo_pairs(photo_dir: Path) -> list[tuple[Path, Path]]:
    img_dir, mask_dir = photo_dir / "images", photo_dir / "masks"
    if not img_dir.is_dir() or not mask_dir.is_dir():
        raise ValueError(f"{photo_dir}: expected a photo folder with images/ and masks/ (like ../shared/data/cherry)")
    pairs = []
    for f in sorted(img_dir.iterdir(), key=lambda q: (len(q.stem), q.stem)):
        if f.suffix.lower() not in (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff"):
            continue
        m = mask_dir / f"{f.stem}.png"
        if m.exists():
            pairs.append((f, m))
    if not pairs:
        raise ValueError(f"{photo_dir}: no image in images/ has a mask masks/<same name>.png")
    return pairs


def read_rgb(path) -> np.ndarray:
    """Read an image file as RGB uint8; ValueError with the path if unreadable."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such image file")
    data = np.fromfile(str(path), dtype=np.uint8)
    a = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if a is None:
        raise ValueError(f"{path}: cannot decode the image (corrupt or not an image)")
    return cv2.cvtColor(a, cv2.COLOR_BGR2RGB)


def evaluate_photos(photo_dir, method: str = "edgeflow", *, detector_params=None, color_model=None,
                    limit: int | None = None, progress: bool = False,
                    params: EvalParams | None = None, photos=None) -> DetectorScore:
    """Score a detector on a folder of photos with trunk masks (false alarms are a lower bound).

    ``photos`` (a collection of image stems) scores only those photos, e.g. a validation block;
    ``limit`` the first N (after ``photos``)."""
    import time

    import cv2

    from landmarks._color_fit import trunk_mask_from_array
    from landmarks._detector import detect_trunks

    pairs = _photo_pairs(Path(photo_dir))
    if photos is not None:
        wanted = set(photos)
        pairs = [q for q in pairs if q[0].stem in wanted]
        if not pairs:
            raise ValueError(f"photos: none of the {len(wanted)} requested stems is in {photo_dir}")
    if limit is not None:
        pairs = pairs[:limit]
    score = DetectorScore(method=method, false_alarm_lower_bound=True)
    it = pairs
    if progress:
        from tqdm import tqdm

        it = tqdm(pairs, desc=f"eval {method}", unit="photo")
    total = 0.0
    for img_path, mask_path in it:
        rgb = read_rgb(img_path)
        raw = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f"{mask_path}: cannot read the mask")
        if raw.ndim == 3:
            raw = cv2.cvtColor(raw[..., :3], cv2.COLOR_BGR2RGB)
        tm = trunk_mask_from_array(raw, str(mask_path))
        if tm.shape != rgb.shape[:2]:
            raise ValueError(f"{mask_path}: mask shape {tm.shape} differs from image {rgb.shape[:2]}")
        t0 = time.perf_counter()
        dets = detect_trunks(rgb, method=method, color_model=color_model, params=detector_params)
        total += (time.perf_counter() - t0) * 1e3
        score.add(evaluate_photo_frame(dets, tm, params))
    score.ms_per_frame = total / len(pairs)
    return score


def format_table(scores) -> str:
    """The thesis's table (3.1/3.2 combined) with one column per method."""
    rows = [
        ("N", lambda s: f"{s.N}"),
        ("C", lambda s: f"{s.C}"),
        ("F", lambda s: f"{s.F}" + ("*" if s.false_alarm_lower_bound else "")),
        ("M", lambda s: f"{s.M}"),
        ("recall", lambda s: _pct(s.recall)),
        ("false alarm", lambda s: _pct(s.false_alarm) + ("*" if s.false_alarm_lower_bound else "")),
        ("miss", lambda s: _pct(s.miss)),
        ("clean", lambda s: f"{s.clean} ({_pct(s.clean_rate)})"),
        ("noisy", lambda s: f"{s.noisy}"),
        ("precision", lambda s: _pct(s.precision)),
        ("F1", lambda s: f"{s.f1:.3f}" if s.f1 == s.f1 else "n/a"),
        ("frames", lambda s: f"{s.frames}"),
        ("ms/frame", lambda s: f"{s.ms_per_frame:.0f}" if s.ms_per_frame == s.ms_per_frame else "n/a"),
    ]
    if any(s.photos_annotated for s in scores):  # photo folders with masks: the trunk per photo
        rows += [("photos found", lambda s: f"{s.photos_found} ({_pct(s.photo_found_rate)})"),
                 ("base clean", lambda s: f"{s.photos_base_clean} ({_pct(s.photo_base_clean_rate)})")]
    w0 = max(len(r[0]) for r in rows)
    cols = [[f(s) for _, f in rows] for s in scores]
    widths = [max(len(s.method), *(len(c) for c in col)) for s, col in zip(scores, cols)]
    lines = [" " * w0 + "  " + "  ".join(s.method.rjust(w) for s, w in zip(scores, widths))]
    for k, (name, _) in enumerate(rows):
        lines.append(name.ljust(w0) + "  " + "  ".join(col[k].rjust(w) for col, w in zip(cols, widths)))
    if any(s.false_alarm_lower_bound for s in scores):
        lines.append("* photo folder: only annotated trunks are ground truth; false alarms are a lower bound")
    return "\n".join(lines)


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.1f}%"
