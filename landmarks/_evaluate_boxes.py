"""Detector evaluation on photos with every trunk boxed (YOLO labels, bottom edge = base).

The rule of docs/formats.md, "Photos with boxes": a trunk counts when its box is at least
``min_box_height_px`` tall; a detection is correct when its base lies in the box widened by a quarter
of the box's width on each side, and within a quarter of the box's height of the box's bottom edge;
detections and boxes are paired one to one. Since every trunk is boxed, unpaired detections are false
alarms (not a lower bound, unlike the masked photos of ``evaluate_photos``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from landmarks._evaluate import DetectorScore, FrameResult, _segments, read_rgb

__all__ = ["BoxEvalParams", "read_yolo_boxes", "evaluate_box_frame", "box_photo_pairs", "evaluate_box_photos"]

_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class BoxEvalParams:
    """Constants of the box rule.

    Attributes
    ----------
    min_box_height_px : float
        A box at least this tall is a trunk to find (40 px); a smaller one is neither to be found nor
        a false alarm when a detection lands on it.
    widen_fraction : float
        The box is widened by this fraction of its width on each side for the base test (0.25).
    base_height_fraction : float
        The base must lie within this fraction of the box's height of its bottom edge (0.25).
    clean_width_fraction : float
        A correct detection is clean when its base lies within this fraction of the box's width of the
        true base point, the middle of the bottom edge (0.5).
    """

    min_box_height_px: float = 40.0  # pixels
    widen_fraction: float = 0.25  # of the box width
    base_height_fraction: float = 0.25  # of the box height
    clean_width_fraction: float = 0.5  # of the box width

    def __post_init__(self) -> None:
        for name in ("min_box_height_px", "widen_fraction", "base_height_fraction", "clean_width_fraction"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"BoxEvalParams.{name}: expected a finite number >= 0, got {v!r}")


def read_yolo_boxes(path, image_shape) -> np.ndarray:
    """Read a YOLO label file as pixel boxes.

    Parameters
    ----------
    path : str or Path
        One line per trunk, ``class cx cy w h``, all but the class relative to the image size.
    image_shape : tuple of int
        ``(height, width)`` of the image the labels belong to.

    Returns
    -------
    ndarray, shape (B, 4)
        ``(x0, y0, x1, y1)`` in pixels; ``(cx, y1)`` is the trunk's base point.

    Raises
    ------
    ValueError
        A line that is not five numbers, a negative size, or a box outside the image,
        naming the file and the line.
    """
    path = Path(path)
    h_img, w_img = int(image_shape[0]), int(image_shape[1])
    boxes = []
    for k, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            vals = []
        if len(parts) != 5 or len(vals) != 5 or not np.all(np.isfinite(vals)):
            raise ValueError(f"{path}:{k}: expected five numbers 'class cx cy w h', got {line.strip()!r}")
        _, cx, cy, w, h = vals
        if w < 0 or h < 0:  # a zero-size box (a labelling slip) is kept: it is below any height threshold
            raise ValueError(f"{path}:{k}: box width and height must be >= 0, got w={w} h={h}")
        x0, x1 = (cx - w / 2) * w_img, (cx + w / 2) * w_img
        y0, y1 = (cy - h / 2) * h_img, (cy + h / 2) * h_img
        tol = 1.0  # pixels: labelling tools round the edges
        if x0 < -tol or y0 < -tol or x1 > w_img + tol or y1 > h_img + tol:
            raise ValueError(f"{path}:{k}: box ({x0:.1f}, {y0:.1f}, {x1:.1f}, {y1:.1f}) px lies outside the "
                             f"{w_img} x {h_img} image; YOLO values are fractions of the image size")
        boxes.append((x0, y0, x1, y1))
    return np.asarray(boxes, dtype=np.float64).reshape(-1, 4)


def evaluate_box_frame(detections, boxes: np.ndarray, params: BoxEvalParams | None = None) -> FrameResult:
    """Score one photo whose every trunk is boxed.

    Parameters
    ----------
    detections : sequence of Trunk or (base, top) pairs
    boxes : ndarray, shape (B, 4)
        ``(x0, y0, x1, y1)`` in pixels (:func:`read_yolo_boxes`).
    params : BoxEvalParams, optional

    Returns
    -------
    FrameResult
        ``assigned`` maps each detection to its box index (-1 for none); ``N`` counts the boxes at least
        ``min_box_height_px`` tall.

    Notes
    -----
    1. A (detection, box) pair is feasible when the base (u, v) satisfies
       x0 - a w <= u <= x1 + a w and |v - y1| <= b h (a = ``widen_fraction``, b = ``base_height_fraction``).
    2. Detections and boxes are paired one to one, minimising the summed distance from each base to its
       box's base point (cx, y1) over feasible pairs (Hungarian assignment).
    3. A detection paired with a counted box is correct (clean when within ``clean_width_fraction`` w of
       the base point, else noisy); paired with a box below the height threshold it is ignored; unpaired
       it is a false alarm. Counted boxes left unpaired are misses.
    """
    p = params or BoxEvalParams()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    segs = _segments(detections)
    bases = segs[:, 0, :]
    D, B = len(bases), len(boxes)
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    counted = h >= p.min_box_height_px
    res = FrameResult(N=int(counted.sum()), assigned=[-1] * D)
    if D and B:
        u, v = bases[:, 0:1], bases[:, 1:2]
        feasible = ((u >= boxes[:, 0] - p.widen_fraction * w) & (u <= boxes[:, 2] + p.widen_fraction * w)
                    & (np.abs(v - boxes[:, 3]) <= p.base_height_fraction * h))
        base_pt = np.column_stack([0.5 * (boxes[:, 0] + boxes[:, 2]), boxes[:, 3]])
        dist = np.hypot(u - base_pt[:, 0], v - base_pt[:, 1])
        big = 1e9
        rows, cols = linear_sum_assignment(np.where(feasible, dist, big))
        for d, b in zip(rows, cols):
            if feasible[d, b]:
                res.assigned[d] = int(b)
        for d, b in enumerate(res.assigned):
            if b < 0:
                continue
            if counted[b]:
                res.C += 1
                res.correct.append(d)
                if dist[d, b] <= p.clean_width_fraction * w[b]:
                    res.clean += 1
                else:
                    res.noisy += 1
    res.false_alarm = [d for d in range(D) if res.assigned[d] < 0]
    res.F = len(res.false_alarm)
    found = {b for b in res.assigned if b >= 0}
    res.M = int(sum(1 for b in range(B) if counted[b] and b not in found))
    return res


def box_photo_pairs(photo_dir) -> list[tuple[Path, Path]]:
    """The (image, label) pairs of a folder holding ``images/K.*`` and ``labels/K.txt``.

    Raises
    ------
    ValueError
        The folder lacks ``images/`` or ``labels/``, or a label file has no image (naming it).
    """
    photo_dir = Path(photo_dir)
    img_dir, lab_dir = photo_dir / "images", photo_dir / "labels"
    if not img_dir.is_dir() or not lab_dir.is_dir():
        raise ValueError(f"{photo_dir}: expected a photo folder with images/ and labels/ (YOLO boxes)")
    images = {f.stem: f for f in img_dir.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES}
    pairs = []
    for lab in sorted(lab_dir.glob("*.txt"), key=lambda q: (len(q.stem), q.stem)):
        if lab.stem not in images:
            raise ValueError(f"{lab}: a label without an image (no images/{lab.stem}.* beside it)")
        pairs.append((images[lab.stem], lab))
    if not pairs:
        raise ValueError(f"{lab_dir}: no label files (labels/<image name>.txt)")
    return pairs


def evaluate_box_photos(photo_dir, method: str = "edgeflow", *, detector_params=None, color_model=None,
                        photos=None, limit: int | None = None, overlay_dir=None, progress: bool = False,
                        params: BoxEvalParams | None = None) -> DetectorScore:
    """Score a detector on a folder of photos with every trunk boxed.

    Parameters
    ----------
    photo_dir : str or Path
        ``images/K.*`` and ``labels/K.txt`` (YOLO: ``class cx cy w h`` relative to the image).
    method : str
        Detector method.
    detector_params, color_model
        Passed to :func:`landmarks.detect_trunks`.
    photos : collection of str, optional
        Score only the photos with these stems (e.g. a validation block).
    limit : int, optional
        Score only the first N photos (after ``photos``).
    overlay_dir : str or Path, optional
        Write ``<stem>.png`` here per photo: detections (green correct, red false alarm, grey ignored)
        over the boxes (white counted, grey below the height threshold).
    progress : bool
        Show a progress bar.
    params : BoxEvalParams, optional

    Returns
    -------
    DetectorScore
    """
    import time

    from landmarks._detector import detect_trunks

    p = params or BoxEvalParams()
    pairs = box_photo_pairs(photo_dir)
    if photos is not None:
        wanted = set(photos)
        pairs = [q for q in pairs if q[0].stem in wanted]
        if not pairs:
            raise ValueError(f"photos: none of the {len(wanted)} requested stems is in {photo_dir}")
    if limit is not None:
        pairs = pairs[:limit]
    if overlay_dir is not None:
        overlay_dir = Path(overlay_dir)
        if overlay_dir.exists() and not overlay_dir.is_dir():
            raise ValueError(f"overlay_dir: {overlay_dir} is a file; give a folder")
        overlay_dir.mkdir(parents=True, exist_ok=True)
    # every label is read and checked before any detection runs
    loaded = []
    for img_path, lab_path in pairs:
        rgb = read_rgb(img_path)
        loaded.append((img_path, read_yolo_boxes(lab_path, rgb.shape[:2])))
    score = DetectorScore(method=method)
    it = loaded
    if progress:
        from tqdm import tqdm

        it = tqdm(loaded, desc=f"eval {method}", unit="photo")
    total = 0.0
    for img_path, boxes in it:
        rgb = read_rgb(img_path)
        t0 = time.perf_counter()
        dets = detect_trunks(rgb, method=method, color_model=color_model, params=detector_params)
        total += (time.perf_counter() - t0) * 1e3
        r = evaluate_box_frame(dets, boxes, p)
        score.add(r)
        if overlay_dir is not None:
            _save_box_overlay(overlay_dir / f"{img_path.stem}.png", rgb, dets, boxes, r, p)
    score.ms_per_frame = total / len(loaded)
    return score


def _save_box_overlay(path, rgb, dets, boxes, r: FrameResult, p: BoxEvalParams) -> None:
    import cv2

    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    for x0, y0, x1, y1 in boxes:
        colour = (255, 255, 255) if (y1 - y0) >= p.min_box_height_px else (128, 128, 128)
        cv2.rectangle(img, (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1))), colour, 1)
    segs = _segments(dets)
    correct, false = set(r.correct), set(r.false_alarm)
    for d, (base, top) in enumerate(segs):
        colour = (0, 200, 0) if d in correct else (0, 0, 255) if d in false else (160, 160, 160)
        b = (int(round(base[0])), int(round(base[1])))
        cv2.line(img, b, (int(round(top[0])), int(round(top[1]))), colour, 2)
        cv2.drawMarker(img, b, colour, cv2.MARKER_DIAMOND, 10, 2)
    cv2.imwrite(str(path), img)
