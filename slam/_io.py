"""The one writer and reader of the SLAM outputs of docs/formats.md: trajectory.tum, landmarks.csv, metrics.json.

Undefined metrics (e.g. the pose NEES without ground truth or covariances) are written as JSON ``null``
and read back as NaN.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from slam._consistency import CONSISTENCY_KEYS
from slam._metrics import METRIC_KEYS

__all__ = ["write_trajectory_tum", "read_trajectory_tum", "write_landmarks_csv", "read_landmarks_csv",
           "write_metrics_json", "read_metrics_json", "write_slam_outputs", "LANDMARK_COLUMNS"]

LANDMARK_COLUMNS = ("landmark_id", "x", "y", "cov_xx", "cov_xy", "cov_yy", "n_obs", "tree_id")


def write_trajectory_tum(path, t, poses) -> Path:
    """Write "t x y z qx qy qz qw" lines (z = 0, yaw-only quaternion qz = sin(theta/2), qw = cos(theta/2))."""
    t = np.asarray(t, dtype=float).reshape(-1)
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) != len(t):
        raise ValueError(f"poses: expected shape ({len(t)}, 3) matching t, got {p.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise ValueError("poses/t: expected finite values, got NaN/inf")
    path = Path(path)
    with open(path, "w") as f:
        for ti, (x, y, th) in zip(t, p):
            f.write(f"{ti:.6f} {x:.6f} {y:.6f} 0.000000 0.000000 0.000000 {math.sin(th / 2):.9f} "
                    f"{math.cos(th / 2):.9f}\n")
    return path


def read_trajectory_tum(path):
    """Read a TUM trajectory; return (t (N,), poses (N, 3)) with theta = 2 atan2(qz, qw) wrapped."""
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip() or line.startswith("#"):
                continue
            v = line.split()
            if len(v) != 8:
                raise ValueError(f"{path}:{n}: expected 8 numbers 't x y z qx qy qz qw', got {len(v)}")
            rows.append([float(s) for s in v])
    a = np.array(rows).reshape(-1, 8)
    th = 2 * np.arctan2(a[:, 6], a[:, 7])
    return a[:, 0], np.column_stack([a[:, 1], a[:, 2], np.arctan2(np.sin(th), np.cos(th))])


def write_landmarks_csv(path, landmarks: dict, n_obs: dict | None = None, tree_ids: dict | None = None) -> Path:
    """Write landmark_id,x,y,cov_xx,cov_xy,cov_yy,n_obs,tree_id (tree_id -1 when unmatched)."""
    path = Path(path)
    n_obs = n_obs or {}
    tree_ids = tree_ids or {}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(LANDMARK_COLUMNS)
        for lid in sorted(landmarks):
            xy, cov = landmarks[lid]
            cov = np.asarray(cov, dtype=float)
            w.writerow([int(lid), f"{xy[0]:.6f}", f"{xy[1]:.6f}", f"{cov[0, 0]:.9g}", f"{cov[0, 1]:.9g}",
                        f"{cov[1, 1]:.9g}", int(n_obs.get(lid, 0)), int(tree_ids.get(lid, -1))])
    return path


def read_landmarks_csv(path) -> list[dict]:
    """Read landmarks.csv into a list of dicts with typed values."""
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        if tuple(r.fieldnames or ()) != LANDMARK_COLUMNS:
            raise ValueError(f"{path}: expected the header {','.join(LANDMARK_COLUMNS)}, got {r.fieldnames}")
        out = []
        for row in r:
            out.append({"landmark_id": int(row["landmark_id"]), "x": float(row["x"]), "y": float(row["y"]),
                        "cov_xx": float(row["cov_xx"]), "cov_xy": float(row["cov_xy"]),
                        "cov_yy": float(row["cov_yy"]), "n_obs": int(row["n_obs"]),
                        "tree_id": int(row["tree_id"])})
    return out


def write_metrics_json(path, metrics: dict) -> Path:
    """Write metrics.json with the keys of docs/formats.md (NaN -> null): every key of ``METRIC_KEYS``, and
    those of ``CONSISTENCY_KEYS`` that ``metrics`` holds (the verdict of :func:`slam.consistency`)."""
    missing = [k for k in METRIC_KEYS if k not in metrics]
    if missing:
        raise ValueError(f"metrics: missing keys {missing}; metrics.json needs {list(METRIC_KEYS)}")
    out = {}
    for k in METRIC_KEYS:
        v = metrics[k]
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            out[k] = int(v)
        else:
            v = float(v)
            out[k] = v if math.isfinite(v) else None
    for k in CONSISTENCY_KEYS:
        if k in metrics:
            v = metrics[k]
            if isinstance(v, str):
                out[k] = v
            elif k == "consistency_reasons":
                out[k] = [str(r) for r in v]
            else:
                v = float(v)
                out[k] = (int(v) if k == "residual_dof" else v) if math.isfinite(v) else None
    path = Path(path)
    path.write_text(json.dumps(out, indent=2) + "\n")
    return path


def read_metrics_json(path) -> dict:
    """Read metrics.json (null -> NaN); raise ValueError if a key of docs/formats.md is missing."""
    d = json.loads(Path(path).read_text())
    missing = [k for k in METRIC_KEYS if k not in d]
    if missing:
        raise ValueError(f"{path}: missing keys {missing}")
    return {k: (float("nan") if d[k] is None else d[k]) for k in METRIC_KEYS}


def write_slam_outputs(out_dir, t, poses, landmarks, n_obs, tree_ids, metrics) -> Path:
    """Write trajectory.tum, landmarks.csv and metrics.json into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_trajectory_tum(out / "trajectory.tum", t, poses)
    write_landmarks_csv(out / "landmarks.csv", landmarks, n_obs, tree_ids)
    write_metrics_json(out / "metrics.json", metrics)
    return out
