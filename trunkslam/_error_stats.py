"""The detector's errors on simulator runs, sighting by sighting: what the detector-error model is fitted on.

For every frame of a run and its detections, every labelled trunk whose base projects into the image
becomes a sighting record (detected or not, the base error in u and v, its range, image width and visible
fraction), and every detection left over by the evaluation protocol of docs/formats.md becomes a split
(a second detection of a trunk already found) or a false alarm (with its ground point in the world, from
the true pose, so that its recurrence in the next frame can be followed). Merges (one detection whose
width at its base spans the bases of two salient trunks) are counted against the close pairs of salient
trunks. :func:`error_statistics` bins them by range and width; ``trunkslam._error_model`` fits the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from trunkslam._map_resolve import base_width_px

__all__ = ["ErrorStatsParams", "ErrorRecords", "measure_detection_errors", "merge_records",
           "error_statistics", "close_pairs"]


@dataclass(frozen=True)
class ErrorStatsParams:
    """How sightings are binned and what counts as a recurrence, a close pair and a merge.

    Parameters
    ----------
    range_bins_m : tuple of float
        Edges of the range bins, metres (a range beyond the last edge falls in the last bin).
    width_bins_px : tuple of float
        Edges of the trunk image-width bins (``width_px`` of the labels), pixels.
    visibility_bins : tuple of float
        Edges of the visible-fraction bins of the miss table (a salient trunk is at least half visible).
    recur_px : float
        A false alarm recurs when the next frame has a false alarm within this many pixels of where its
        ground point projects in that frame (image persistence: of the same pixel).
    close_gap_px : float
        Two salient trunks are a close pair when the gap between them at their bases,
        |u1 - u2| - (w1 + w2) / 2, is below this many pixels (the pairs a merge can take).
    merge_v_px : float
        A detection merges a trunk when its base-width span covers the trunk's base u and its base v lies
        within this many pixels (or one trunk width) of the trunk's base v.
    """

    range_bins_m: tuple = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 30.0, 45.0)
    width_bins_px: tuple = (0.0, 6.0, 10.0, 15.0, 25.0, 40.0, 80.0)
    visibility_bins: tuple = (0.5, 0.75, 0.9, 1.0)
    recur_px: float = 15.0
    close_gap_px: float = 10.0
    merge_v_px: float = 20.0

    def __post_init__(self):
        for name in ("range_bins_m", "width_bins_px", "visibility_bins"):
            b = np.asarray(getattr(self, name), dtype=float)
            if b.ndim != 1 or len(b) < 2 or np.any(np.diff(b) <= 0) or not np.all(np.isfinite(b)):
                raise ValueError(f"ErrorStatsParams.{name}: expected >= 2 increasing finite bin edges, got "
                                 f"{getattr(self, name)!r}")
        for name in ("recur_px", "close_gap_px", "merge_v_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ErrorStatsParams.{name}: expected a positive number of pixels, got {v!r}")


def bin_index(values, edges) -> np.ndarray:
    """Bin of each value: i with edges[i] <= x < edges[i + 1]; below the first edge 0, beyond the last the
    last bin."""
    e = np.asarray(edges, dtype=float)
    return np.clip(np.searchsorted(e, np.asarray(values, dtype=float), side="right") - 1, 0, len(e) - 2)


@dataclass
class ErrorRecords:
    """Sightings, splits, false alarms and merges of one or more runs (arrays, one row per item).

    Attributes
    ----------
    sightings : dict of ndarray
        One row per (frame, labelled trunk whose base projects into the image): ``run``, ``frame``,
        ``tree_id``, ``salient`` (bool), ``range_m``, ``width_px``, ``visible_fraction``, ``detected``
        (bool), ``du``, ``dv`` (detected base minus the labelled base, pixels; NaN when not detected).
    splits : dict of ndarray
        One row per split: ``run``, ``frame``, ``tree_id``, ``range_m``, ``width_px``, ``du``, ``dv`` (its
        base minus the trunk's labelled base, pixels).
    false_alarms : dict of ndarray
        One row per false alarm: ``run``, ``frame``, ``u``, ``v``, ``x``, ``y`` (its ground point in the
        world, NaN at or above the horizon), ``recurs_world`` (a false alarm in the next frame lies
        within ``recur_px`` of where this one's ground point projects), ``recurs_image`` (within
        ``recur_px`` of the same pixel), ``jitter_du``, ``jitter_dv`` (that recurrence's offset from the
        projection, pixels; NaN without one); the last frame of a run has no next frame: ``has_next``.
    frames : int
        Frames measured, over all runs.
    close_pairs, merges : int
        Close pairs of salient trunks (:func:`close_pairs`), and those merged into one detection (one of
        the two without a detection of its own, both covered by one detection), frame by frame.
    merge_offsets : list of (float, float)
        Each merge's detected base minus the midpoint of the two true bases, pixels.
    image_size : tuple of int
        (width, height) of the images, pixels.
    """

    sightings: dict = field(default_factory=dict)
    splits: dict = field(default_factory=dict)
    false_alarms: dict = field(default_factory=dict)
    frames: int = 0
    close_pairs: int = 0
    merges: int = 0
    merge_offsets: list = field(default_factory=list)
    image_size: tuple = (0, 0)


_SIGHTING_KEYS = ("run", "frame", "tree_id", "salient", "range_m", "width_px", "visible_fraction", "detected",
                  "du", "dv")
_SPLIT_KEYS = ("run", "frame", "tree_id", "range_m", "width_px", "du", "dv")
_FA_KEYS = ("run", "frame", "u", "v", "x", "y", "recurs_world", "recurs_image", "has_next", "jitter_du",
            "jitter_dv")


def _in_image(uv, width, height) -> bool:
    return uv is not None and 0.0 <= float(uv[0]) <= width - 1 and 0.0 <= float(uv[1]) <= height - 1


def close_pairs(trunks, gap_px: float) -> list[tuple[int, int]]:
    """Index pairs (i, j), i < j, of trunks whose gap at the base, |u_i - u_j| - (w_i + w_j) / 2, is below
    ``gap_px``; ``trunks`` are label dicts with ``base_uv`` and ``width_px``."""
    out = []
    for i in range(len(trunks)):
        for j in range(i + 1, len(trunks)):
            a, b = trunks[i], trunks[j]
            gap = abs(float(a["base_uv"][0]) - float(b["base_uv"][0])) - 0.5 * (float(a["width_px"])
                                                                                 + float(b["width_px"]))
            if gap < gap_px:
                out.append((i, j))
    return out


def measure_detection_errors(run, detections_per_frame, params: ErrorStatsParams = ErrorStatsParams(), *,
                             run_index: int = 0, progress: bool = False) -> ErrorRecords:
    """Sightings, splits, false alarms and merges of one run's detections against its ground truth.

    Parameters
    ----------
    run : sim.Run
        A simulator run (``sim.read_run``): labels, masks, true poses and camera.
    detections_per_frame : list of list of landmarks.Trunk
        The detector's trunks on each frame (e.g. the closed loop's cache, ``landmarks.read_detections``).
    params : ErrorStatsParams
    run_index : int
        Written into the ``run`` column, so that records of several runs can be merged.
    progress : bool
        Show a progress bar.

    Returns
    -------
    ErrorRecords

    Notes
    -----
    1. Each frame is scored with the evaluation protocol (``landmarks.evaluate_frame``: 20 points base ->
       top, masks dilated 3 px, one-to-one Hungarian assignment at overlap >= 0.5).
    2. Every labelled trunk whose ``base_uv`` lies in the image is a sighting, salient or not; the base
       error of its assigned detection is (du, dv) = d.base - base_uv.
    3. An unassigned detection that overlaps (>= 0.5) a trunk assigned to another detection is a split of
       that trunk; any other unassigned detection is a false alarm. Its ground point (the flat-ground
       back-projection of its base, :meth:`sim.PinholeCamera.ground_point`) is moved to the world with the
       true pose; it recurs when a false alarm of the next frame lies within ``recur_px`` of that point's
       projection there (world persistence: the same structure seen again), and, separately, within
       ``recur_px`` of the same pixel (image persistence).
    4. Close pairs of salient trunks (:func:`close_pairs`) are counted; a pair is merged when one of the two
       has no detection of its own and one detection covers both: its base-width span (its width at the base, centred on its base u) contains both base
       u's and its base v lies within ``max(merge_v_px, width)`` of both base v's.
    """
    from tqdm import tqdm

    from landmarks._evaluate import evaluate_frame, overlap_matrix
    from sim._camera import robot_to_world

    if len(detections_per_frame) != run.n_frames:
        raise ValueError(f"detections_per_frame: expected one list of trunks per frame ({run.n_frames}), got "
                         f"{len(detections_per_frame)}")
    cam = run.camera
    W, H = int(cam.width), int(cam.height)
    rec = ErrorRecords(sightings={k: [] for k in _SIGHTING_KEYS}, splits={k: [] for k in _SPLIT_KEYS},
                       false_alarms={k: [] for k in _FA_KEYS}, image_size=(W, H))
    fa_frames = []                                            # per frame: (N, 2) pixels and world points
    frames = tqdm(range(run.n_frames), desc="measure errors", unit="frame", disable=not progress, leave=False)
    for i in frames:
        labels, dets = run.labels(i), list(detections_per_frame[i])
        res = evaluate_frame(dets, run.mask(i), labels)
        by_tree = {int(t): d for d, t in enumerate(res.assigned) if t is not None and int(t) >= 0}
        info = {int(t["tree_id"]): t for t in labels["trunks"]}
        for t in labels["trunks"]:
            if not _in_image(t.get("base_uv"), W, H):
                continue
            tid = int(t["tree_id"])
            d = by_tree.get(tid)
            du = dv = math.nan
            if d is not None:
                du, dv = (float(dets[d].base[c]) - float(t["base_uv"][c]) for c in (0, 1))
            for k, v in zip(_SIGHTING_KEYS, (run_index, i, tid, bool(t.get("salient")), float(t["range"]),
                                             float(t["width_px"]), float(t["visible_fraction"]), d is not None,
                                             du, dv)):
                rec.sightings[k].append(v)
        left = [d for d in range(len(dets)) if res.assigned[d] == -1]
        assigned_ids = sorted(by_tree)
        O = overlap_matrix([dets[d] for d in left], run.mask(i), assigned_ids) if left and assigned_ids else None
        fa_uv = []
        for row, d in enumerate(left):
            k = int(np.argmax(O[row])) if O is not None else -1
            if O is not None and O[row, k] >= 0.5:              # a second detection of a found trunk: split
                t = info.get(assigned_ids[k])
                if t is not None and t.get("base_uv") is not None:
                    for key, v in zip(_SPLIT_KEYS, (run_index, i, int(t["tree_id"]), float(t["range"]),
                                                    float(t["width_px"]),
                                                    float(dets[d].base[0]) - float(t["base_uv"][0]),
                                                    float(dets[d].base[1]) - float(t["base_uv"][1]))):
                        rec.splits[key].append(v)
                    continue
            fa_uv.append(dets[d].base)
        uv = np.array(fa_uv, dtype=float).reshape(-1, 2)
        xy = robot_to_world(cam.ground_point(uv), run.poses[i]) if len(uv) else np.zeros((0, 2))
        fa_frames.append((uv, xy))
        sal = [t for t in labels["trunks"] if t.get("salient")]
        pairs = close_pairs(sal, params.close_gap_px)
        rec.close_pairs += len(pairs)
        spans = [(float(dt.base[0]), float(dt.base[1]), 0.5 * base_width_px(dt)) for dt in dets]
        for a, b in pairs:
            ta, tb = sal[a], sal[b]
            if int(ta["tree_id"]) in by_tree and int(tb["tree_id"]) in by_tree:
                continue                                       # both found on their own: no merge
            cover = [(u, v) for u, v, hw in spans if all(abs(u - float(t["base_uv"][0])) <= hw and abs(
                v - float(t["base_uv"][1])) <= max(params.merge_v_px, 2 * hw) for t in (ta, tb))]
            if cover:
                rec.merges += 1
                mid = 0.5 * (np.asarray(ta["base_uv"], float) + np.asarray(tb["base_uv"], float))
                rec.merge_offsets.append((cover[0][0] - mid[0], cover[0][1] - mid[1]))
    rec.frames = run.n_frames
    for i, (uv, xy) in enumerate(fa_frames):
        nxt = fa_frames[i + 1][0] if i + 1 < len(fa_frames) else None
        pred = np.full((len(uv), 2), np.nan)
        ok = np.all(np.isfinite(xy), axis=1)
        if nxt is not None and ok.any():
            from sim._camera import world_to_robot

            p_r = world_to_robot(xy[ok], run.poses[i + 1])
            pred[ok], _ = cam.project_robot(np.column_stack([p_r, np.zeros(len(p_r))]))
        for j in range(len(uv)):
            rw = ri = False
            jit = (math.nan, math.nan)
            if nxt is not None and len(nxt):
                di = np.hypot(*(nxt - uv[j]).T)
                ri = bool(di.min() <= params.recur_px)
                if np.all(np.isfinite(pred[j])):
                    dw = np.hypot(*(nxt - pred[j]).T)
                    m = int(np.argmin(dw))
                    rw = bool(dw[m] <= params.recur_px)
                    if rw:
                        jit = (float(nxt[m, 0] - pred[j, 0]), float(nxt[m, 1] - pred[j, 1]))
            for k, v in zip(_FA_KEYS, (run_index, i, float(uv[j, 0]), float(uv[j, 1]), float(xy[j, 0]),
                                       float(xy[j, 1]), rw, ri, nxt is not None, jit[0], jit[1])):
                rec.false_alarms[k].append(v)
    _as_arrays(rec)
    return rec


def _as_arrays(rec: ErrorRecords) -> None:
    for group in (rec.sightings, rec.splits, rec.false_alarms):
        for k in group:
            group[k] = np.asarray(group[k], dtype=bool if k in ("salient", "detected", "recurs_world",
                                                                "recurs_image", "has_next") else float)


def merge_records(parts) -> ErrorRecords:
    """The records of several runs as one (their ``run`` columns should differ)."""
    parts = list(parts)
    if not parts:
        raise ValueError("merge_records: expected at least one ErrorRecords, got none")
    sizes = {tuple(p.image_size) for p in parts}
    if len(sizes) != 1:
        raise ValueError(f"merge_records: the runs have different image sizes {sorted(sizes)}; fit one model "
                         "per image size")
    out = ErrorRecords(image_size=parts[0].image_size)
    for name in ("sightings", "splits", "false_alarms"):
        keys = getattr(parts[0], name).keys()
        setattr(out, name, {k: np.concatenate([getattr(p, name)[k] for p in parts]) for k in keys})
    out.frames = sum(p.frames for p in parts)
    out.close_pairs = sum(p.close_pairs for p in parts)
    out.merges = sum(p.merges for p in parts)
    out.merge_offsets = [o for p in parts for o in p.merge_offsets]
    return out


def _quantiles(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0, "q50": None, "q90": None, "q99": None}
    q = np.percentile(x, [50, 90, 99])
    return {"n": int(len(x)), "q50": float(q[0]), "q90": float(q[1]), "q99": float(q[2])}


def consecutive_pairs(run, frame, tree) -> np.ndarray:
    """Index pairs (j, j') of the sightings of the same tree in consecutive frames k, k + 1 of a run.

    Parameters
    ----------
    run, frame, tree : (N,) arrays
        Run index, frame and tree id of each sighting.

    Returns
    -------
    ndarray (P, 2) of int
        Each pair's earlier and later sighting (indices into the arrays).
    """
    key = {(int(r), int(f), int(t)): j for j, (r, f, t) in enumerate(zip(run, frame, tree))}
    pairs = [(j, key[(r, f + 1, t)]) for (r, f, t), j in key.items() if (r, f + 1, t) in key]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def error_statistics(rec: ErrorRecords, params: ErrorStatsParams = ErrorStatsParams()) -> dict:
    """Binned statistics of the records: base errors, misses, false alarms, splits and merges.

    Returns
    -------
    dict
        ``base_error``: per class (``salient``, ``other``) and per range bin (``by_range``) and width bin
        (``by_width``): the sightings, the detection rate, quantiles 50/90/99 of du, dv, |du|, |dv|, the
        error's length |e| and |e| / width, and the fraction with |e| beyond half the trunk's width;
        ``misses``: the miss rate of salient trunks per range bin x visible-fraction bin and the
        probability that a missed trunk is missed in the next frame too; ``false_alarms``: the rate per
        frame (mean, variance), the fraction below the horizon, the world and image recurrence
        probabilities; ``splits`` (per detected salient sighting) and ``merges`` (per close pair).
    """
    s = rec.sightings
    out = {"frames": rec.frames, "image_size": list(rec.image_size), "base_error": {}}
    if not len(s.get("frame", ())):
        raise ValueError("error_statistics: the records hold no sighting (no labelled trunk in any frame)")
    err = np.hypot(s["du"], s["dv"])
    for cls, sel in (("salient", s["salient"]), ("other", ~s["salient"])):
        groups = {}
        for key, values, edges in (("by_range", s["range_m"], params.range_bins_m),
                                   ("by_width", s["width_px"], params.width_bins_px)):
            b = bin_index(values, edges)
            rows = []
            for i in range(len(edges) - 1):
                m = sel & (b == i)
                d = m & s["detected"]
                w = s["width_px"][d]
                rows.append({"lo": float(edges[i]), "hi": float(edges[i + 1]), "sightings": int(m.sum()),
                             "detection_rate": float(d.sum() / m.sum()) if m.any() else None,
                             "du": _quantiles(s["du"][d]), "dv": _quantiles(s["dv"][d]),
                             "abs_du": _quantiles(np.abs(s["du"][d])), "abs_dv": _quantiles(np.abs(s["dv"][d])),
                             "abs_e": _quantiles(err[d]), "e_over_width": _quantiles(err[d] / np.maximum(w, 1e-9)),
                             "beyond_half_width": float(np.mean(err[d] >= 0.5 * w)) if d.any() else None})
            groups[key] = rows
        out["base_error"][cls] = groups
    sal = s["salient"]
    rb, vb = bin_index(s["range_m"], params.range_bins_m), bin_index(s["visible_fraction"], params.visibility_bins)
    table = [[None if not (sal & (rb == i) & (vb == j)).any() else
              float(1.0 - s["detected"][sal & (rb == i) & (vb == j)].mean())
              for j in range(len(params.visibility_bins) - 1)] for i in range(len(params.range_bins_m) - 1)]
    missed = ~s["detected"][sal]
    pairs = missed[consecutive_pairs(s["run"][sal], s["frame"][sal], s["tree_id"][sal])]
    missed_before = pairs[:, 0]
    out["misses"] = {"rate": float(1.0 - s["detected"][sal].mean()), "range_bins_m": list(params.range_bins_m),
                     "visibility_bins": list(params.visibility_bins), "rate_by_range_visibility": table,
                     "stay_missed": float(pairs[missed_before, 1].mean()) if missed_before.any() else None}
    fa = rec.false_alarms
    _, counts = np.unique(np.column_stack([fa["run"], fa["frame"]]).reshape(-1, 2), axis=0, return_counts=True)
    n_fa = len(fa["frame"])
    per_frame = n_fa / max(rec.frames, 1)
    nxt = fa["has_next"]
    out["false_alarms"] = {
        "count": n_fa, "per_frame": per_frame,
        "per_frame_variance": float(np.sum(counts ** 2) / max(rec.frames, 1) - per_frame ** 2),
        "below_horizon": float(np.mean(np.isfinite(fa["x"]))) if n_fa else None,
        "recurs_world": float(fa["recurs_world"][nxt].mean()) if nxt.any() else None,
        "recurs_image": float(fa["recurs_image"][nxt].mean()) if nxt.any() else None,
        "u": _quantiles(fa["u"]), "v": _quantiles(fa["v"])}
    det_sal = int((sal & s["detected"]).sum())
    out["splits"] = {"count": int(len(rec.splits["frame"])),
                     "per_detection": len(rec.splits["frame"]) / det_sal if det_sal else None,
                     "du_over_width": _quantiles(rec.splits["du"] / np.maximum(rec.splits["width_px"], 1e-9)),
                     "dv_over_width": _quantiles(rec.splits["dv"] / np.maximum(rec.splits["width_px"], 1e-9))}
    mo = np.array(rec.merge_offsets, dtype=float).reshape(-1, 2)
    out["merges"] = {"count": rec.merges, "close_pairs": rec.close_pairs,
                     "per_close_pair": rec.merges / rec.close_pairs if rec.close_pairs else None,
                     "du_from_midpoint": _quantiles(mo[:, 0]), "dv_from_midpoint": _quantiles(mo[:, 1])}
    return out
