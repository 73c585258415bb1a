"""Landmark repeatability: how reliably each true trunk is detected, and how well its base is placed.

The study the thesis asks for (chapter 4) before trees are trusted as SLAM landmarks: for every true
tree, over the frames in which it is salient (``labels/*.json`` of docs/formats.md), the detection rate,
the base-point error in pixels and the bearing error in degrees, as functions of range and of viewing
angle (the absolute bearing of the tree in the camera's view).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RepeatabilityParams", "sightings", "repeatability_summary", "write_repeatability"]


@dataclass(frozen=True)
class RepeatabilityParams:
    """Bins of the study.

    Parameters
    ----------
    range_bins_m : tuple of float
        Edges of the range bins, metres.
    angle_bins_deg : tuple of float
        Edges of the viewing-angle bins (|bearing|), degrees.
    """

    range_bins_m: tuple = (0.0, 4.0, 8.0, 12.0, 16.0, 20.0, 30.0, 60.0)
    angle_bins_deg: tuple = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 45.0)

    def __post_init__(self):
        for name in ("range_bins_m", "angle_bins_deg"):
            b = np.asarray(getattr(self, name), dtype=float)
            if b.ndim != 1 or len(b) < 2 or np.any(np.diff(b) <= 0):
                raise ValueError(f"RepeatabilityParams.{name}: expected increasing bin edges (>= 2), got "
                                 f"{getattr(self, name)}")


def sightings(run, detections_per_frame) -> list[dict]:
    """One record per (frame, salient trunk): detected or not, and the errors when detected.

    Parameters
    ----------
    run : sim.Run
        A run directory opened with ``sim.read_run`` (ground truth and camera).
    detections_per_frame : list of list of landmarks.Trunk
        The detector's output on each frame of the run.

    Returns
    -------
    list of dict
        Keys frame, tree_id, range_m, angle_deg, detected, base_err_px, bearing_err_deg, clean.

    Notes
    -----
    1. Detections are assigned to trunks by the evaluation protocol of docs/formats.md
       (``landmarks.evaluate_frame``: 20 points base -> top, masks dilated 3 px, Hungarian, overlap >= 0.5).
    2. For an assigned salient trunk: base error = |d.base - base_uv| (pixels); bearing error =
       camera bearing of d.base - true bearing, wrapped, degrees.
    """
    from landmarks._evaluate import evaluate_frame

    if len(detections_per_frame) != run.n_frames:
        raise ValueError(f"detections_per_frame: expected one list per frame ({run.n_frames}), got "
                         f"{len(detections_per_frame)}")
    out = []
    for i, dets in enumerate(detections_per_frame):
        labels = run.labels(i)
        res = evaluate_frame(dets, run.mask(i), labels)
        by_tree = {int(tid): j for j, tid in enumerate(res.assigned) if tid is not None and int(tid) >= 0}
        for t in labels["trunks"]:
            if not t.get("salient"):
                continue
            tid = int(t["tree_id"])
            rec = {"frame": i, "tree_id": tid, "range_m": float(t["range"]),
                   "angle_deg": abs(math.degrees(float(t["bearing"]))), "detected": tid in by_tree,
                   "base_err_px": None, "bearing_err_deg": None, "clean": None}
            if tid in by_tree:
                d = dets[by_tree[tid]]
                e = float(np.hypot(d.base[0] - t["base_uv"][0], d.base[1] - t["base_uv"][1]))
                b = float(run.camera.pixel_bearing([d.base])[0])
                db = math.degrees(math.atan2(math.sin(b - t["bearing"]), math.cos(b - t["bearing"])))
                rec.update(base_err_px=e, bearing_err_deg=db, clean=e < float(t["width_px"]) / 2)
            out.append(rec)
    return out


def _binned(records, key, edges):
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = [r for r in records if lo <= r[key] < hi]
        det = [r for r in sel if r["detected"]]
        be = np.array([r["base_err_px"] for r in det]) if det else np.array([])
        ae = np.abs(np.array([r["bearing_err_deg"] for r in det])) if det else np.array([])
        rows.append({"lo": float(lo), "hi": float(hi), "sightings": len(sel), "detected": len(det),
                     "detection_rate": len(det) / len(sel) if sel else None,
                     "base_err_px_median": float(np.median(be)) if len(be) else None,
                     "bearing_err_deg_median": float(np.median(ae)) if len(ae) else None,
                     "bearing_err_deg_p90": float(np.percentile(ae, 90)) if len(ae) else None})
    return rows


def repeatability_summary(records, params: RepeatabilityParams = RepeatabilityParams()) -> dict:
    """Per-tree and binned statistics of :func:`sightings` records."""
    trees = {}
    for r in records:
        trees.setdefault(r["tree_id"], []).append(r)
    per_tree = []
    for tid, rs in sorted(trees.items()):
        det = [r for r in rs if r["detected"]]
        per_tree.append({"tree_id": tid, "salient_frames": len(rs), "detected_frames": len(det),
                         "detection_rate": len(det) / len(rs),
                         "base_err_px_median": float(np.median([r["base_err_px"] for r in det])) if det else None,
                         "bearing_err_deg_median": (float(np.median([abs(r["bearing_err_deg"]) for r in det]))
                                                    if det else None),
                         "range_m_median": float(np.median([r["range_m"] for r in rs]))})
    det = [r for r in records if r["detected"]]
    overall = {"sightings": len(records), "detected": len(det),
               "detection_rate": len(det) / len(records) if records else None,
               "base_err_px_median": float(np.median([r["base_err_px"] for r in det])) if det else None,
               "bearing_err_deg_median": (float(np.median([abs(r["bearing_err_deg"]) for r in det]))
                                          if det else None),
               "clean_rate": float(np.mean([r["clean"] for r in det])) if det else None,
               "trees": len(per_tree),
               "trees_detected_at_least_half": int(sum(t["detection_rate"] >= 0.5 for t in per_tree))}
    return {"overall": overall, "by_range": _binned(records, "range_m", params.range_bins_m),
            "by_angle": _binned(records, "angle_deg", params.angle_bins_deg), "per_tree": per_tree}


def _fmt(v, d=2):
    return "n/a" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))


def _table(rows, unit):
    lines = [f"| {unit} | sightings | detected | rate | base err px (median) | bearing err deg (median) | "
             "bearing err deg (p90) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['lo']:g}-{r['hi']:g} | {r['sightings']} | {r['detected']} | "
                     f"{_fmt(r['detection_rate'])} | {_fmt(r['base_err_px_median'])} | "
                     f"{_fmt(r['bearing_err_deg_median'])} | {_fmt(r['bearing_err_deg_p90'])} |")
    return "\n".join(lines)


def write_repeatability(out_dir, summary: dict, records, title: str = "") -> Path:
    """Write ``repeatability.json``, ``repeatability.md`` and ``repeatability.png``; return the .md path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "repeatability.json").write_text(json.dumps({"summary": summary, "sightings": records}, indent=1))
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), dpi=100)
    for row, (key, label) in enumerate((("by_range", "range (m)"), ("by_angle", "viewing angle |bearing| (deg)"))):
        bins = summary[key]
        mid = [0.5 * (b["lo"] + b["hi"]) for b in bins]
        for col, (k, ylabel) in enumerate((("detection_rate", "detection rate"),
                                           ("base_err_px_median", "base error, median (px)"),
                                           ("bearing_err_deg_median", "bearing error, median (deg)"))):
            ax = axes[row, col]
            ys = [b[k] if b[k] is not None else np.nan for b in bins]
            ax.plot(mid, ys, "o-")
            ax.set_xlabel(label)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if k == "detection_rate":
                ax.set_ylim(0, 1.05)
    fig.suptitle(title or "Landmark repeatability")
    fig.tight_layout()
    fig.savefig(out / "repeatability.png")
    plt.close(fig)
    o = summary["overall"]
    md = "\n".join([f"# {title or 'Landmark repeatability'}", "",
                    f"{o['sightings']} salient sightings of {o['trees']} trees; detected {o['detected']} "
                    f"(rate {_fmt(o['detection_rate'])}); median base error {_fmt(o['base_err_px_median'])} px; "
                    f"median |bearing error| {_fmt(o['bearing_err_deg_median'])} deg; clean "
                    f"{_fmt(o['clean_rate'])}; trees detected in at least half of their salient frames: "
                    f"{o['trees_detected_at_least_half']} of {o['trees']}.", "",
                    "## By range", "", _table(summary["by_range"], "range m"), "",
                    "## By viewing angle", "", _table(summary["by_angle"], "angle deg"), "",
                    "![repeatability](repeatability.png)", ""])
    p = out / "repeatability.md"
    p.write_text(md)
    return p
