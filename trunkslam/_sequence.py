"""A recorded sequence: a user's image folder, camera file and odometry, read as a run the loop takes.

The folder layout and the files are those of docs/formats.md ("Recorded sequence"):
``DIR/times.csv`` (``image,t``) names the images in time order, the camera file gives the intrinsics,
distortion and mount (``sim.read_camera_yaml``), the odometry is a TUM trajectory (or a CSV of
increments) at its own rate, interpolated to the image times, and an optional ground truth is another TUM
trajectory. A bag (:mod:`trunkslam._bag`) gives its images and odometry through the same
:func:`assemble_sequence`.
:class:`Sequence` offers what :func:`trunkslam._closed_loop.closed_loop` reads of a ``sim.Run``
(camera, times, odometry increments, frames) and None for the simulator's truth it does not have.
"""

from __future__ import annotations

import csv
import math
import struct
from pathlib import Path

import numpy as np

__all__ = ["Sequence", "read_sequence", "read_tum_poses", "read_increments_csv", "read_odometry", "poses_at",
           "odometry_increments", "decode_image", "probe_image", "FolderFrames", "check_frames", "assemble_sequence"]


def _row_numbers(fields, text: str, where: str, n: int, spec: str, what: str) -> list[float]:
    """The n finite numbers of one line of a trajectory file, or a ValueError naming ``where`` (file:line)."""
    try:
        vals = [float(x) for x in fields]
    except ValueError:
        raise ValueError(f"{where}: expected {n} numbers {spec}, got {text!r}") from None
    if len(vals) != n:
        raise ValueError(f"{where}: expected {n} numbers {spec}, got {len(vals)}")
    if not all(math.isfinite(x) for x in vals):
        raise ValueError(f"{where}: NaN or infinite value in the {what}; remove or repair the line")
    return vals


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
        vals = _row_numbers(line.replace(",", " ").split(), line.strip(), f"{p}:{n}", 8,
                            "'t x y z qx qy qz qw'", what)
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


def read_increments_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Times and planar poses of an odometry given as increments (docs/formats.md, "Odometry increments").

    Parameters
    ----------
    path : path
        A CSV file with the header ``t,dx,dy,dtheta``: per row its time (s) and the motion (m, m, rad)
        since the previous row, in the robot frame at the previous row.

    Returns
    -------
    t : (N,) array
        Times, seconds, strictly increasing.
    poses : (N, 3) array
        The increments integrated from (0, 0, 0) at the first row's time (whose own increment, a motion
        from before the file begins, is not used).

    Raises
    ------
    ValueError
        A missing file, another header, a row without 4 numbers, NaN or infinite values, times that do not
        increase, fewer than 2 rows; the message names the file and the line.
    """
    from sim import integrate_odometry

    p = Path(path)
    try:
        f = p.open(newline="")
    except FileNotFoundError:
        raise ValueError(f"odometry file {p}: missing; give a CSV t,dx,dy,dtheta (increments) or a TUM file") from None
    with f:
        reader = csv.reader(f)
        head = next(reader, None)
        if head is None or [h.strip() for h in head] != ["t", "dx", "dy", "dtheta"]:
            raise ValueError(f"{p}:1: expected the header t,dx,dy,dtheta of odometry increments, got "
                             f"{','.join(head or []) or 'nothing'}; a TUM trajectory needs the extension .tum or .txt")
        rows, lines = [], []
        for r in reader:
            if not r or r[0].lstrip().startswith("#"):
                continue
            vals = _row_numbers(r, ",".join(r), f"{p}:{reader.line_num}", 4, "t,dx,dy,dtheta", "odometry")
            if rows and vals[0] <= rows[-1][0]:
                raise ValueError(f"{p}:{reader.line_num}: the odometry goes back in time (t = {vals[0]!r} after "
                                 f"{rows[-1][0]!r}); the times must increase strictly")
            rows.append(vals)
            lines.append(reader.line_num)
    if len(rows) < 2:
        raise ValueError(f"{p}: expected at least 2 rows of odometry increments, got {len(rows)}")
    a = np.array(rows)
    inc = a[:, 1:].copy()
    inc[0] = 0.0
    return a[:, 0].copy(), integrate_odometry(inc)


def read_odometry(path) -> tuple[np.ndarray, np.ndarray]:
    """Times and planar poses of an odometry file: increments for ``.csv`` (:func:`read_increments_csv`),
    else a TUM trajectory (:func:`read_tum_poses`)."""
    if Path(path).suffix.lower() == ".csv":
        return read_increments_csv(path)
    return read_tum_poses(path, "odometry")


_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _buffer(data) -> np.ndarray:
    return np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8)


def _is_jpeg(buf) -> bool:
    return len(buf) >= 2 and buf[0] == 0xFF and buf[1] == 0xD8


def _jpeg_ends(buf) -> bool:
    """Whether a JPEG ends with its end marker FF D9 (zero padding aside): a file cut short does not."""
    tail = buf[-4096:]
    nz = np.flatnonzero(tail)
    return len(nz) >= 2 and tail[nz[-2]] == 0xFF and tail[nz[-1]] == 0xD9 and nz[-1] - nz[-2] == 1


def decode_image(data) -> np.ndarray | None:
    """BGR uint8 (H, W, 3) of an encoded image (PNG, JPEG, any format OpenCV reads); None when it cannot be
    decoded, or when a JPEG lacks its end marker (a truncated file, which OpenCV would fill in grey)."""
    import cv2

    buf = _buffer(data)
    if len(buf) == 0 or (_is_jpeg(buf) and not _jpeg_ends(buf)):
        return None
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}   # IHDR colour type -> channels (grey, RGB, palette, grey+alpha, RGBA)


def _png_size(b: memoryview):
    """(width, height, channels) of a PNG whose chunks are all whole with their CRCs right, from IHDR to IEND."""
    import zlib

    pos, size, idat = 8, None, False
    while pos + 12 <= len(b):
        n = int.from_bytes(b[pos:pos + 4], "big")
        kind = bytes(b[pos + 4:pos + 8])
        end = pos + 12 + n
        if end > len(b) or zlib.crc32(b[pos + 4:pos + 8 + n]) != int.from_bytes(b[end - 4:end], "big"):
            return None
        if size is None:
            if kind != b"IHDR" or n != 13:
                return None
            size = (*struct.unpack(">II", b[pos + 8:pos + 16]), _PNG_CHANNELS.get(b[pos + 17], 3))
        idat |= kind == b"IDAT"
        if kind == b"IEND":
            return size if idat else None
        pos = end
    return None


def _jpeg_size(b: memoryview):
    """(width, height, channels) from a JPEG's frame header (the first SOF marker before the scan)."""
    i = 2
    while i + 4 <= len(b):
        if b[i] != 0xFF:
            return None
        m = b[i + 1]
        if m == 0xFF:
            i += 1
        elif m == 0x01 or 0xD0 <= m <= 0xD8:
            i += 2
        elif m in _JPEG_SOF:
            if i + 10 > len(b):
                return None
            h, w = struct.unpack(">HH", b[i + 5:i + 9])
            return w, h, int(b[i + 9])                     # Nf: the frame's number of components
        elif m == 0xDA:
            return None
        else:
            i += 2 + int.from_bytes(b[i + 2:i + 4], "big")
    return None


def probe_image(data):
    """(width, height, channels) of an encoded image that can be decoded, None when it cannot; cheaper than
    decoding. One or two channels are a grey image (with alpha).

    A PNG's chunks are checked whole with their CRCs, from IHDR to IEND; a JPEG's end marker and frame
    header are read and its data decoded at an eighth of its size; any other format is decoded in full.
    """
    import cv2

    buf = _buffer(data)
    b = memoryview(buf)
    if bytes(b[:8]) == _PNG:
        return _png_size(b)
    if _is_jpeg(buf):
        if not _jpeg_ends(buf) or cv2.imdecode(buf, cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            return None
        return _jpeg_size(b)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if len(buf) else None   # one decode: size and channels
    return None if img is None else (img.shape[1], img.shape[0], 1 if img.ndim == 2 else img.shape[2])


class FolderFrames:
    """The images of an image folder, by their file names."""

    def __init__(self, path, names):
        self.path = Path(path)
        self.names = list(names)

    def label(self, k: int) -> str:
        """The name by which image k is reported."""
        return self.names[k]

    def location(self, k: int) -> Path:
        """Where image k is."""
        return self.path / self.names[k]

    def _bytes(self, k: int):
        try:
            return np.fromfile(self.location(k), np.uint8)
        except OSError:
            return None

    def read(self, k: int) -> np.ndarray | None:
        """BGR uint8 of image k, None when it cannot be read or decoded."""
        data = self._bytes(k)
        return None if data is None else decode_image(data)

    def probe(self, k: int):
        """(width, height, channels) of image k, None when it cannot be read or decoded (:func:`probe_image`)."""
        data = self._bytes(k)
        return None if data is None else probe_image(data)


class Sequence:
    """A recorded sequence opened for the loop (see :func:`read_sequence`, :func:`trunkslam.read_bag`).

    Attributes
    ----------
    path : Path
        The image folder or the bag.
    camera : sim.PinholeCamera
        From the camera file.
    n_frames : int
        Images kept: within the odometry's time range and decodable.
    images : list of str
        Their names: file names in the folder, or ``topic@stamp`` in a bag.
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
    undecodable : list of str
        Names of the images left out because they could not be decoded.
    repeated : int
        Images of a bag left out because an earlier image has the same stamp.
    trees : None
        A recorded sequence has no map of its trees.
    scene : dict
        ``{}``: no scene, so the detector takes the shipped colour model unless one is given.
    seed : int
        0.
    """

    trees = None
    seed = 0
    repeated = 0

    def __init__(self, path, camera, frames, index, times, odometry_poses, odometry_noise, poses=None,
                 dropped=0, undecodable=()):
        self.path = Path(path)
        self.camera = camera
        self._frames = frames
        self._index = [int(k) for k in index]
        self.images = [frames.label(k) for k in self._index]
        self.times = np.asarray(times, float)
        self.n_frames = len(self._index)
        self.odometry_poses = np.asarray(odometry_poses, float)
        self.odometry = odometry_increments(self.odometry_poses)
        self.odometry_noise = dict(odometry_noise)
        self.poses = None if poses is None else np.asarray(poses, float)
        self.start_pose = (self.poses if self.poses is not None else self.odometry_poses)[0].copy()
        self.dropped = int(dropped)
        self.undecodable = list(undecodable)
        self.scene = {}

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return f"Sequence({str(self.path)!r}, frames={self.n_frames}, ground_truth={self.poses is not None})"

    def _check(self, i):
        if not (isinstance(i, (int, np.integer)) and 0 <= int(i) < self.n_frames):
            raise ValueError(f"frame index: expected an integer in [0, {self.n_frames - 1}], got {i!r}")
        return self._index[int(i)]

    def frame_path(self, i: int):
        """Where image i is: its file (a folder), or ``BAG:topic@stamp`` (a bag)."""
        return self._frames.location(self._check(i))

    def frame(self, i: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) of image i."""
        import cv2

        img = self._frames.read(self._check(i))
        if img is None:
            raise ValueError(f"{self.frame_path(i)}: missing or unreadable image")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def check_frames(frames, index, camera, progress: bool = False) -> list[int]:
    """Probe every image of ``index`` (``frames.probe``: :func:`probe_image` of its bytes); return those that
    cannot be decoded (the others are checked for size).

    Raises
    ------
    ValueError
        An image whose size differs from the camera file's, or a grey one, naming it: the detector needs
        colour, since the tree colour distance map and the colour check (thesis 2.2, 2.7.5.2) are computed
        from each pixel's colour (the rule of ``trunkslam detect``).
    """
    from tqdm import tqdm

    bad = []
    for k in tqdm(index, desc="check images", unit="image", disable=not progress, leave=False):
        size = frames.probe(k)
        if size is None:
            bad.append(k)
        elif tuple(size[:2]) != (camera.width, camera.height):
            raise ValueError(f"{frames.location(k)}: {size[0]}x{size[1]} pixels, the camera file says "
                             f"{camera.width}x{camera.height}; give the calibration of this camera at this "
                             f"resolution")
        elif size[2] < 3:
            raise ValueError(f"{frames.location(k)}: grayscale image ({size[2]} channel"
                             f"{'s' if size[2] > 1 else ''}); the detector needs colour (RGB) images, since the "
                             f"tree colour distance map and the colour check (thesis 2.2, 2.7.5.2) are computed "
                             f"from each pixel's colour. Record the camera's colour images.")
    return bad


def assemble_sequence(path, frames, t_img, camera, odometry, ground_truth=None, odometry_noise=None, *,
                      image_source: str, progress: bool = False) -> Sequence:
    """The checks and the interpolation a folder and a bag share.

    Parameters
    ----------
    path : path
        The folder or the bag, for the messages.
    frames : FolderFrames or a bag's frames
        ``read(k)`` (BGR or None), ``label(k)``, ``location(k)`` of image k.
    t_img : (M,) array
        Image times, strictly increasing.
    camera : sim.PinholeCamera
    odometry : (t, poses) or (t, poses, source)
        The odometry's times and planar poses, with what it came from (for the messages).
    ground_truth : (t, poses, source), optional
    odometry_noise : dict or sim.OdometryNoise, optional
    image_source : str
        What the image times came from, for the messages.
    progress : bool
        A progress bar over the image check.

    Notes
    -----
    1. The images within the odometry's time range are kept (refused when none lies there: both ranges
       are given).
    2. Every kept image is probed (:func:`check_frames`): one of another size is refused, one that cannot
       be decoded is left out and named in ``Sequence.undecodable``.
    3. The odometry (and the ground truth, which must cover the images) is interpolated to the image times.
    """
    from sim import OdometryNoise

    noise = OdometryNoise() if odometry_noise is None else odometry_noise
    noise = noise.to_dict() if isinstance(noise, OdometryNoise) else dict(noise)
    t_odo, P_odo, odo_src = odometry
    t_img = np.asarray(t_img, float)
    keep = (t_img >= t_odo[0]) & (t_img <= t_odo[-1])
    if not np.any(keep):
        raise ValueError(f"images and odometry do not overlap in time: {image_source} spans "
                         f"[{float(t_img[0])!r}, {float(t_img[-1])!r}] s, {odo_src} spans "
                         f"[{float(t_odo[0])!r}, {float(t_odo[-1])!r}] s; give both on the same clock")
    index = list(np.flatnonzero(keep))
    if len(index) < 2:
        raise ValueError(f"images: only {len(index)} image lies within the odometry's time range "
                         f"[{float(t_odo[0])!r}, {float(t_odo[-1])!r}] s; a run needs at least 2")
    bad = check_frames(frames, index, camera, progress)
    skip = set(bad)
    index = [k for k in index if k not in skip]
    if len(index) < 2:
        raise ValueError(f"{path}: {len(bad)} images cannot be decoded (first: "
                         f"{', '.join(frames.label(k) for k in bad[:3])}) and fewer than 2 are left")
    t_keep = t_img[index]
    gt = None
    if ground_truth is not None:
        t_gt, P_gt, gt_src = ground_truth
        if t_keep[0] < t_gt[0] or t_keep[-1] > t_gt[-1]:
            raise ValueError(f"ground truth {gt_src} spans [{float(t_gt[0])!r}, {float(t_gt[-1])!r}] s and "
                             f"does not cover the images' [{float(t_keep[0])!r}, {float(t_keep[-1])!r}] s; give a "
                             f"ground truth of the whole run")
        gt = poses_at(t_keep, t_gt, P_gt)
    return Sequence(path, camera, frames, index, t_keep, poses_at(t_keep, t_odo, P_odo), noise, gt,
                    int(np.sum(~keep)), [frames.label(k) for k in bad])


def read_sequence(images, camera, odometry, ground_truth=None, odometry_noise=None, *,
                  progress: bool = False) -> Sequence:
    """Open a recorded sequence, checking every input before any work.

    Parameters
    ----------
    images : path
        The image folder, with its ``times.csv`` (``image,t``).
    camera : path or sim.PinholeCamera
        The camera file (``sim.read_camera_yaml``) or a camera.
    odometry : path
        The odometry at its own rate: a TUM trajectory, or increments for a ``.csv``
        (:func:`read_odometry`).
    ground_truth : path, optional
        The true trajectory as a TUM file; it must cover the times of the images kept.
    odometry_noise : dict or sim.OdometryNoise, optional
        The odometry's noise model, what the back ends assume (default ``sim.OdometryNoise()``).
    progress : bool
        A progress bar over the image check.

    Returns
    -------
    Sequence
        The images within the odometry's time range (the others are counted in ``dropped``) that can be
        decoded (the others are named in ``undecodable``).

    Raises
    ------
    ValueError
        A missing or malformed file; image times that do not overlap the odometry's (both ranges are
        given); a ground truth that does not cover the images; odometry with NaN or going back in time;
        an image whose size differs from the calibration.
    """
    from sim import PinholeCamera, read_camera_yaml

    d = Path(images)
    if not d.is_dir():
        raise ValueError(f"images (--images): {d} is not a folder; give the folder of the images and times.csv")
    cam = camera if isinstance(camera, PinholeCamera) else read_camera_yaml(camera)
    names, t_img = _read_times(d)
    t_odo, P_odo = read_odometry(odometry)
    gt = None
    if ground_truth is not None:
        gt = (*read_tum_poses(ground_truth, "ground truth"), ground_truth)
    return assemble_sequence(d, FolderFrames(d, names), t_img, cam, (t_odo, P_odo, odometry), gt,
                             odometry_noise, image_source=str(d / "times.csv"), progress=progress)
