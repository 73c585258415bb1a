"""Run directories (docs/formats.md, format ``trunkslam-run/1``): the one writer and the one reader.

Numbers in the CSV files are written with ``repr`` (shortest text that reads back to the same
float), so poses, odometry and tree geometry round-trip exactly.

Layout::

    RUN/run.json  camera.yaml  trees.csv  poses.csv  odometry.csv  frames/NNNNNN.png  masks/NNNNNN.png  labels/NNNNNN.json
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sim._camera import PinholeCamera
from sim._camera_file import write_camera_yaml
from sim._layout import TREE_CSV_FIELDS, Tree

__all__ = ["RUN_FORMAT", "Run", "TreeRecord", "read_run", "write_run_json", "write_trees_csv",
           "write_poses_csv", "write_odometry_csv", "write_camera_file", "write_frame", "write_mask", "write_labels",
           "frame_name", "prepare_output", "finish_output", "discard_output"]

RUN_FORMAT = "trunkslam-run/1"


def frame_name(i: int, ext: str) -> str:
    """``000042.png`` style file name of frame i."""
    return f"{int(i):06d}.{ext}"


# ---------------------------------------------------------------------------------------- writer
def write_run_json(run_dir, *, frames: int, seed: int, scene: dict, camera: PinholeCamera,
                   odometry_noise: dict, extra: dict | None = None) -> Path:
    """Write ``run.json``: format, frames, seed, resolved scene, camera, odometry noise."""
    doc = {"format": RUN_FORMAT, "frames": int(frames), "seed": int(seed), "scene": scene,
           "camera": camera.to_dict(), "odometry_noise": odometry_noise}
    if extra:
        doc.update(extra)
    p = Path(run_dir) / "run.json"
    p.write_text(json.dumps(doc, indent=2) + "\n")
    return p


def write_camera_file(run_dir, camera: PinholeCamera) -> Path:
    """Write ``camera.yaml``: the run's camera as a camera file (docs/formats.md), the file a recorded
    sequence gives with ``--camera``."""
    return write_camera_yaml(Path(run_dir) / "camera.yaml", camera, camera_name="sim")


def write_trees_csv(run_dir, trees) -> Path:
    """Write ``trees.csv`` (tree_id,x,y,radius,height,lean_deg,lean_azimuth_deg,kind)."""
    p = Path(run_dir) / "trees.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TREE_CSV_FIELDS)
        for t in trees:
            row = t.csv_row() if hasattr(t, "csv_row") else t
            w.writerow([int(row["tree_id"])] + [repr(float(row[k])) for k in TREE_CSV_FIELDS[1:7]]
                       + [row["kind"]])
    return p


def write_poses_csv(run_dir, times, poses) -> Path:
    """Write ``poses.csv`` (frame,t,x,y,theta)."""
    p = Path(run_dir) / "poses.csv"
    P = np.asarray(poses, float)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("frame", "t", "x", "y", "theta"))
        for i, (t, q) in enumerate(zip(np.asarray(times, float), P)):
            w.writerow([i, repr(float(t)), repr(float(q[0])), repr(float(q[1])), repr(float(q[2]))])
    return p


def write_odometry_csv(run_dir, odometry) -> Path:
    """Write ``odometry.csv`` (frame,dx,dy,dtheta); row 0 must be zeros."""
    p = Path(run_dir) / "odometry.csv"
    Z = np.asarray(odometry, float)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("frame", "dx", "dy", "dtheta"))
        for i, z in enumerate(Z):
            w.writerow([i, repr(float(z[0])), repr(float(z[1])), repr(float(z[2]))])
    return p


def write_frame(run_dir, i: int, rgb) -> Path:
    """Write ``frames/NNNNNN.png`` from an RGB uint8 image."""
    p = Path(run_dir) / "frames" / frame_name(i, "png")
    if not cv2.imwrite(str(p), cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR),
                       [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"could not write {p}")
    return p


def write_mask(run_dir, i: int, mask) -> Path:
    """Write ``masks/NNNNNN.png``: 16-bit single channel, tree_id + 1 on trunk pixels."""
    p = Path(run_dir) / "masks" / frame_name(i, "png")
    m = np.asarray(mask)
    if m.dtype != np.uint16 or m.ndim != 2:
        raise ValueError(f"mask: expected a 2-D uint16 array, got {m.dtype} with shape {m.shape}")
    if not cv2.imwrite(str(p), m, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"could not write {p}")
    return p


def write_labels(run_dir, i: int, labels: dict) -> Path:
    """Write ``labels/NNNNNN.json``."""
    p = Path(run_dir) / "labels" / frame_name(i, "json")
    p.write_text(json.dumps(labels, separators=(",", ":")) + "\n")
    return p


def prepare_output(out_dir, force: bool = False) -> Path:
    """Check ``out_dir`` and create the temporary sibling the run is written into.

    Raises ``ValueError`` if ``out_dir`` is a non-empty directory (without ``force``) or a file, or if
    its parent cannot be created or written.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir (--out): {out} is a file, not a folder; give the path of a folder (it is "
                         f"created if missing)")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"out_dir (--out): {out} is not empty; choose another folder or pass --force "
                         f"(force=True) to replace it")
    parent = out.absolute().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{out.name}.partial-{os.getpid()}"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        for sub in ("frames", "masks", "labels"):
            (tmp / sub).mkdir()
    except OSError as exc:
        raise ValueError(f"out_dir (--out): cannot create or write the folder {parent} "
                         f"({exc.strerror or exc}); choose a folder you can write to") from None
    return tmp


def finish_output(tmp, out_dir) -> Path:
    """Move the finished temporary directory into place (replacing an old run when forced)."""
    out = Path(out_dir)
    if out.is_dir():
        old = out.absolute().parent / f".{out.name}.old-{os.getpid()}"
        out.rename(old)
        Path(tmp).rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        Path(tmp).rename(out)
    return out


def discard_output(tmp) -> None:
    """Remove an unfinished temporary run directory."""
    shutil.rmtree(tmp, ignore_errors=True)


# ---------------------------------------------------------------------------------------- reader
@dataclass(frozen=True)
class TreeRecord:
    """One row of ``trees.csv``."""

    tree_id: int
    x: float
    y: float
    radius: float
    height: float
    lean_deg: float
    lean_azimuth_deg: float
    kind: str

    def as_tree(self, taper: float = 1.0, species: str = "") -> Tree:
        """The geometric :class:`sim._layout.Tree` (the taper is not in trees.csv: pass
        ``run.trees_detail[tree_id]["taper"]``)."""
        return Tree(self.tree_id, self.x, self.y, self.radius, self.height, self.lean_deg,
                    self.lean_azimuth_deg, self.kind, species, float(taper))


class Run:
    """A run directory opened for reading (see :func:`read_run`).

    Attributes
    ----------
    path : Path
    meta : dict
        ``run.json``.
    camera : PinholeCamera
    n_frames, seed : int
    scene, odometry_noise : dict
    trees : list of TreeRecord
        All rows; ``[t for t in run.trees if t.kind == "tree"]`` are the trees.
    trees_detail : dict
        tree_id -> {"species", "taper"} from ``run.json``'s extra ``trees_detail`` (empty if absent).
    times : (N,) array
    poses : (N, 3) array
        True (x, y, theta).
    odometry : (N, 3) array
        Noisy (dx, dy, dtheta) from frame-1 to frame in the robot frame of frame-1; row 0 zeros.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.meta = _read_json(self.path / "run.json")
        fmt = self.meta.get("format")
        if fmt != RUN_FORMAT:
            raise ValueError(f"{self.path / 'run.json'}: format: expected {RUN_FORMAT!r}, got {fmt!r}")
        try:
            self.camera = PinholeCamera.from_dict(self.meta["camera"])
            self.n_frames = int(self.meta["frames"])
            self.seed = int(self.meta["seed"])
        except KeyError as exc:
            raise ValueError(f"{self.path / 'run.json'}: missing key {exc.args[0]!r}") from None
        self.scene = dict(self.meta.get("scene", {}))
        self.odometry_noise = dict(self.meta.get("odometry_noise", {}))
        self.trees = _read_trees(self.path / "trees.csv")
        self.trees_detail = {int(d["tree_id"]): {k: v for k, v in d.items() if k != "tree_id"}
                             for d in self.meta.get("trees_detail", [])}
        P, p_lines = _read_table(self.path / "poses.csv", ("frame", "t", "x", "y", "theta"))
        O, o_lines = _read_table(self.path / "odometry.csv", ("frame", "dx", "dy", "dtheta"))
        for name, T, lines in (("poses.csv", P, p_lines), ("odometry.csv", O, o_lines)):
            bad = np.flatnonzero(T[: self.n_frames, 0] != np.arange(min(len(T), self.n_frames)))
            if len(bad):
                k = int(bad[0])
                raise ValueError(f"{self.path / name}:{lines[k]}: expected frame {k}, got {T[k, 0]:g}; the "
                                 f"frames must run 0..{self.n_frames - 1} in order")
            if len(T) != self.n_frames:
                raise ValueError(f"{self.path / name}: expected frames 0..{self.n_frames - 1} "
                                 f"(run.json frames = {self.n_frames}), got {len(T)} rows; the file is cut or "
                                 f"run.json does not belong to it: simulate the run again")
        self.times = P[:, 1].copy()
        self.poses = P[:, 2:5].copy()
        self.odometry = O[:, 1:4].copy()

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, frames={self.n_frames}, scene={self.scene.get('name')!r})"

    def _check(self, i) -> int:
        if not (isinstance(i, (int, np.integer)) and 0 <= int(i) < self.n_frames):
            raise ValueError(f"frame index: expected an integer in [0, {self.n_frames - 1}], got {i!r}")
        return int(i)

    def frame_path(self, i: int) -> Path:
        """Path of ``frames/NNNNNN.png``."""
        return self.path / "frames" / frame_name(self._check(i), "png")

    def mask_path(self, i: int) -> Path:
        """Path of ``masks/NNNNNN.png``."""
        return self.path / "masks" / frame_name(self._check(i), "png")

    def labels_path(self, i: int) -> Path:
        """Path of ``labels/NNNNNN.json``."""
        return self.path / "labels" / frame_name(self._check(i), "json")

    def frame(self, i: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) of frame i."""
        p = self.frame_path(i)
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{p}: missing or unreadable image")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def mask(self, i: int) -> np.ndarray:
        """uint16 (H, W) trunk mask of frame i (0 or tree_id + 1)."""
        p = self.mask_path(i)
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if m is None or m.dtype != np.uint16 or m.ndim != 2:
            raise ValueError(f"{p}: missing or not a 16-bit single-channel PNG")
        return m

    def labels(self, i: int) -> dict:
        """The ``labels/NNNNNN.json`` dict of frame i."""
        return _read_json(self.labels_path(i))

    def tree(self, tree_id: int) -> TreeRecord:
        """The trees.csv row with this id."""
        for t in self.trees:
            if t.tree_id == tree_id:
                return t
        raise ValueError(f"tree_id: no tree {tree_id} in {self.path / 'trees.csv'}")


def _read_json(p: Path) -> dict:
    try:
        return json.loads(Path(p).read_text())
    except FileNotFoundError:
        raise ValueError(f"{p}: missing (not a complete trunkslam run directory?)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: malformed JSON: {exc}") from None


def _csv_rows(p: Path, header):
    """The data rows of a CSV file with this exact header, as (line number, row) pairs.

    Every row must have one value per column; blank lines are skipped. Errors name ``file:line``.
    """
    try:
        with Path(p).open(newline="") as f:
            reader = csv.reader(f)
            first = next(reader, None)
            if first is None or tuple(first) != tuple(header):
                raise ValueError(f"{p}:1: expected the header {','.join(header)}, got "
                                 f"{','.join(first) if first else 'nothing'}; not a file of a trunkslam run")
            rows = []
            for r in reader:
                if not r:
                    continue
                if len(r) != len(header):
                    raise ValueError(f"{p}:{reader.line_num}: expected {len(header)} values "
                                     f"({','.join(header)}), got {len(r)}; the file is cut or edited: simulate "
                                     f"the run again")
                rows.append((reader.line_num, r))
    except FileNotFoundError:
        raise ValueError(f"{p}: missing (not a complete trunkslam run directory?)") from None
    except csv.Error as exc:
        raise ValueError(f"{p}: malformed CSV ({exc})") from None
    return rows


def _finite(p: Path, line: int, column: str, text: str) -> float:
    """The number ``text`` of a CSV cell; ValueError naming file:line and the column unless finite."""
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{p}:{line}: {column}: expected a number, got {text!r}; the file is corrupt: "
                         f"simulate the run again") from None
    if not math.isfinite(v):
        raise ValueError(f"{p}:{line}: {column}: expected a finite number, got {text!r}; the file is corrupt: "
                         f"simulate the run again")
    return v


def _read_table(p: Path, header) -> tuple[np.ndarray, list]:
    """A numeric CSV (poses.csv, odometry.csv) as an (N, len(header)) array and the file's line numbers."""
    rows = _csv_rows(p, header)
    values = [[_finite(p, line, col, v) for col, v in zip(header, r)] for line, r in rows]
    return np.array(values, float).reshape(-1, len(header)), [line for line, _ in rows]


def _read_trees(p: Path) -> list:
    out = []
    for line, r in _csv_rows(p, TREE_CSV_FIELDS):
        tid = _finite(p, line, TREE_CSV_FIELDS[0], r[0])
        if tid != int(tid) or not r[7].strip():
            raise ValueError(f"{p}:{line}: expected an integer tree_id and a kind, got {r[0]!r} and {r[7]!r}")
        out.append(TreeRecord(int(tid), *(_finite(p, line, k, v) for k, v in zip(TREE_CSV_FIELDS[1:7], r[1:7])),
                              r[7]))
    return out


def read_run(path) -> Run:
    """Open a run directory written by :func:`sim.simulate` (format ``trunkslam-run/1``).

    Raises
    ------
    ValueError
        Missing directory or files, wrong format, inconsistent frame counts.
    """
    p = Path(path)
    if not p.is_dir():
        raise ValueError(f"run directory {p} does not exist")
    return Run(p)
