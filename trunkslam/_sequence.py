"""A recorded sequence: a user's image folder, camera file and odometry, read as a run the loop takes.

The folder layout and the files are those of docs/formats.md ("Recorded sequence"):
``DIR/times.csv`` (``image,t``) names the images in time order, the camera file gives the intrinsics,
distortion and mount (``sim.read_camera_yaml``), the odometry is a TUM trajectory at its own rate,
interpolated to the image times, and an optional ground truth is another TUM trajectory.
:class:`Sequence` offers what :func:`trunkslam._closed_loop.closed_loop` reads of a ``sim.Run``
(camera, times, odometry increments, frames) and None for the simulator's truth it does not have.
"""

from __future__ import annotations

import csv
import math
import struct
from pathlib import Path

import numpy as np

__all__ = ["Sequence", "read_sequence", "read_tum_poses", "poses_at", "odometry_increments"]


def read_tum_poses(path, what: str = "odometry") -> tuple[np.ndarray, np.ndarray]:
    """Times and planar poses of a TUM trajectory (``t x y z qx qy qz qw`` per line).

    Parameters
    ----------
    path : path
        The TUM file; blank lines and lines starting with ``#`` are skipped.
    what : str
        What the file is, for the messages (``odometry``, ``ground truth``).

    Returns
    -------
    t : (N,) array
        Times, seconds, strictly increasing.
    poses : (N, 3) array
        (x, y, yaw); yaw = atan2(2 (qw qz + qx qy), 1 - 2 (qy^2 + qz^2)) of the unit quaternion, the
        heading of the robot's x axis projected on the ground plane; z is ignored.

    Raises
    ------
    ValueError
        A missing file, a line without 8 numbers, NaN or infinite values, a zero quaternion, times that
        do not increase, fewer than 2 poses; the message names the file and the line.
    """
    p = Path(path)
    rows, lines = [], []
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ValueError(f"{what} file {p}: missing; give a TUM file 't x y z qx qy qz qw'") from None
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        v = line.replace(",", " ").split()
        try:
            vals = [float(x) for x in v]
        except ValueError:
            raise ValueError(f"{p}:{n}: expected 8 numbers 't x y z qx qy qz qw', got {line.strip()!r}") from None
        if len(vals) != 8:
            raise ValueError(f"{p}:{n}: expected 8 numbers 't x y z qx qy qz qw', got {len(vals)}")
        if not all(math.isfinite(x) for x in vals):
            raise ValueError(f"{p}:{n}: NaN or infinite value in the {what}; remove or repair the line")
        if math.hypot(*vals[4:8]) < 1e-9:
            raise ValueError(f"{p}:{n}: the quaternion (qx qy qz qw) is zero; write a unit quaternion")
        rows.append(vals)
        lines.append(n)
    if len(rows) < 2:
        raise ValueError(f"{p}: expected at least 2 poses of {what}, got {len(rows)}")
    a = np.array(rows)
    back = np.flatnonzero(np.diff(a[:, 0]) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise ValueError(f"{p}:{lines[k]}: the {what} goes back in time (t = {float(a[k, 0])!r} after "
                         f"{float(a[k - 1, 0])!r}); the times must increase strictly: sort the file and drop "
                         f"repeated stamps")
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return a[:, 0].copy(), np.column_stack([a[:, 1], a[:, 2], yaw])


def poses_at(times, t, poses) -> np.ndarray:
    """Poses (M, 3) at ``times`` by linear interpolation of (x, y) and of the unwrapped yaw.

    ``times`` must lie within [t[0], t[-1]]; a time equal to a stamp of ``t`` gives that pose's x, y.
    """
    q = np.asarray(times, float)
    yaw = np.unwrap(poses[:, 2])
    th = np.interp(q, t, yaw)
    return np.column_stack([np.interp(q, t, poses[:, 0]), np.interp(q, t, poses[:, 1]),
                            np.arctan2(np.sin(th), np.cos(th))])


def odometry_increments(poses) -> np.ndarray:
    """(dx, dy, dtheta) (N, 3) from pose k - 1 to pose k in the robot frame of k - 1; row 0 zeros."""
    P = np.asarray(poses, float)
    out = np.zeros_like(P)
    for k in range(1, len(P)):
        c, s = math.cos(P[k - 1, 2]), math.sin(P[k - 1, 2])
        dx, dy = P[k, 0] - P[k - 1, 0], P[k, 1] - P[k - 1, 1]
        dth = P[k, 2] - P[k - 1, 2]
        out[k] = (c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(dth), math.cos(dth)))
    return out


def _read_times(d: Path):
    p = d / "times.csv"
    try:
        with p.open(newline="") as f:
            reader = csv.reader(f)
            head = next(reader, None)
            if head is None or [h.strip() for h in head] != ["image", "t"]:
                raise ValueError(f"{p}:1: expected the header image,t, got {','.join(head or []) or 'nothing'}")
            names, times = [], []
            for r in reader:
                if not r:
                    continue
                if len(r) != 2:
                    raise ValueError(f"{p}:{reader.line_num}: expected 2 values (image,t), got {len(r)}")
                try:
                    t = float(r[1])
                except ValueError:
                    raise ValueError(f"{p}:{reader.line_num}: t: expected a time in seconds, got {r[1]!r}") from None
                if not math.isfinite(t):
                    raise ValueError(f"{p}:{reader.line_num}: t: expected a finite time, got {r[1]!r}")
                if times and t <= times[-1]:
                    raise ValueError(f"{p}:{reader.line_num}: t = {t!r} does not follow {times[-1]!r}; list "
                                     f"the images in time order, one time each")
                if not (d / r[0].strip()).is_file():
                    raise ValueError(f"{p}:{reader.line_num}: image {r[0].strip()!r} is not in {d}")
                names.append(r[0].strip())
                times.append(t)
    except FileNotFoundError:
        raise ValueError(f"{p}: missing; the image folder needs a times.csv (image,t) that lists its images "
                         f"with their time stamps (docs/formats.md)") from None
    if not names:
        raise ValueError(f"{p}: lists no images")
    return names, np.array(times)


def _image_size(p: Path):
    """(width, height) of an image: from the PNG header, else by decoding it."""
    with p.open("rb") as f:
        head = f.read(24)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    import cv2

    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{p}: not an image OpenCV can read")
    return img.shape[1], img.shape[0]


class Sequence:
    """A recorded sequence opened for the loop (see :func:`read_sequence`).

    Attributes
    ----------
    path : Path
        The image folder.
    camera : sim.PinholeCamera
        From the camera file.
    n_frames : int
        Images within the odometry's time range.
    images : list of str
        Their file names.
    times : (N,) array
        Their times, seconds.
    odometry : (N, 3) array
        (dx, dy, dtheta) from frame - 1 to frame in the robot frame of frame - 1 (row 0 zeros), from the
        odometry interpolated to the image times.
    odometry_poses : (N, 3) array
        The odometry's poses at the image times.
    odometry_noise : dict
        The noise model the back ends assume for the odometry (keys of ``sim.OdometryNoise``).
    poses : (N, 3) array or None
        Ground truth at the image times, when given.
    start_pose : (3,) array
        Where the estimate starts: the true first pose, else the odometry's.
    dropped : int
        Images left out because they lie outside the odometry's time range.
    trees : None
        A recorded sequence has no map of its trees.
    scene : dict
        ``{}``: no scene, so the detector takes the shipped colour model unless one is given.
    seed : int
        0.
    """

    trees = None
    seed = 0

    def __init__(self, path, camera, images, times, odometry_poses, odometry_noise, poses=None, dropped=0):
        self.path = Path(path)
        self.camera = camera
        self.images = list(images)
        self.times = np.asarray(times, float)
        self.n_frames = len(self.images)
        self.odometry_poses = np.asarray(odometry_poses, float)
        self.odometry = odometry_increments(self.odometry_poses)
        self.odometry_noise = dict(odometry_noise)
        self.poses = None if poses is None else np.asarray(poses, float)
        self.start_pose = (self.poses if self.poses is not None else self.odometry_poses)[0].copy()
        self.dropped = int(dropped)
        self.scene = {}

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return f"Sequence({str(self.path)!r}, frames={self.n_frames}, ground_truth={self.poses is not None})"

    def frame_path(self, i: int) -> Path:
        """Path of image i."""
        if not (isinstance(i, (int, np.integer)) and 0 <= int(i) < self.n_frames):
            raise ValueError(f"frame index: expected an integer in [0, {self.n_frames - 1}], got {i!r}")
        return self.path / self.images[int(i)]

    def frame(self, i: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) of image i."""
        import cv2

        p = self.frame_path(i)
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{p}: missing or unreadable image")
        if (img.shape[1], img.shape[0]) != (self.camera.width, self.camera.height):
            raise ValueError(f"{p}: {img.shape[1]}x{img.shape[0]} pixels, the camera file says "
                             f"{self.camera.width}x{self.camera.height}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_sequence(images, camera, odometry, ground_truth=None, odometry_noise=None) -> Sequence:
    """Open a recorded sequence, checking every input before any work.

    Parameters
    ----------
    images : path
        The image folder, with its ``times.csv`` (``image,t``).
    camera : path or sim.PinholeCamera
        The camera file (``sim.read_camera_yaml``) or a camera.
    odometry : path
        The odometry as a TUM trajectory, at its own rate.
    ground_truth : path, optional
        The true trajectory as a TUM file; it must cover the times of the images kept.
    odometry_noise : dict or sim.OdometryNoise, optional
        The odometry's noise model, what the back ends assume (default ``sim.OdometryNoise()``).

    Returns
    -------
    Sequence
        The images within the odometry's time range (the others are counted in ``dropped``).

    Raises
    ------
    ValueError
        A missing or malformed file; image times that do not overlap the odometry's (both ranges are
        given); a ground truth that does not cover the images; odometry with NaN or going back in time;
        an image whose size differs from the calibration.
    """
    from sim import OdometryNoise, PinholeCamera, read_camera_yaml

    d = Path(images)
    if not d.is_dir():
        raise ValueError(f"images (--images): {d} is not a folder; give the folder of the images and times.csv")
    cam = camera if isinstance(camera, PinholeCamera) else read_camera_yaml(camera)
    noise = OdometryNoise() if odometry_noise is None else odometry_noise
    noise = noise.to_dict() if isinstance(noise, OdometryNoise) else dict(noise)
    names, t_img = _read_times(d)
    t_odo, P_odo = read_tum_poses(odometry, "odometry")
    keep = (t_img >= t_odo[0]) & (t_img <= t_odo[-1])
    if not np.any(keep):
        raise ValueError(f"images and odometry do not overlap in time: {d / 'times.csv'} spans "
                         f"[{float(t_img[0])!r}, {float(t_img[-1])!r}] s, {odometry} spans "
                         f"[{float(t_odo[0])!r}, {float(t_odo[-1])!r}] s; give both on the same clock")
    names = [n for n, k in zip(names, keep) if k]
    t_img = t_img[keep]
    if len(names) < 2:
        raise ValueError(f"images: only {len(names)} image lies within the odometry's time range "
                         f"[{float(t_odo[0])!r}, {float(t_odo[-1])!r}] s; a run needs at least 2")
    for n in names:
        w, h = _image_size(d / n)
        if (w, h) != (cam.width, cam.height):
            raise ValueError(f"{d / n}: {w}x{h} pixels, the camera file says {cam.width}x{cam.height}; give the "
                             f"calibration of this camera at this resolution")
    gt = None
    if ground_truth is not None:
        t_gt, P_gt = read_tum_poses(ground_truth, "ground truth")
        if t_img[0] < t_gt[0] or t_img[-1] > t_gt[-1]:
            raise ValueError(f"ground truth {ground_truth} spans [{float(t_gt[0])!r}, {float(t_gt[-1])!r}] s and "
                             f"does not cover the images' [{float(t_img[0])!r}, {float(t_img[-1])!r}] s; give a "
                             f"ground truth of the whole run")
        gt = poses_at(t_img, t_gt, P_gt)
    return Sequence(d, cam, names, t_img, poses_at(t_img, t_odo, P_odo), noise, gt, int(np.sum(~keep)))
