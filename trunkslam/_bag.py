"""ROS bags as recorded sequences: the one reader of ROS 1 and ROS 2 (sqlite3, MCAP) bags.

What ``trunkslam run --bag`` and ``trunkslam bag-info`` read (docs/formats.md, "ROS bags"), through the
pure-Python ``rosbags`` package (the optional extra ``bag``): ``sensor_msgs/Image`` and
``sensor_msgs/CompressedImage`` frames, ``nav_msgs/Odometry`` for the odometry, optionally a ground truth
(``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``) and a ``sensor_msgs/CameraInfo`` for the
intrinsics. The images and odometry go through the same checks and interpolation as an image folder's
(:func:`trunkslam._sequence.assemble_sequence`); the frames are read from the bag while the loop runs.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from trunkslam._sequence import assemble_sequence, decode_image, probe_image

__all__ = ["IMAGE_TYPES", "ODOMETRY_TYPES", "POSE_TYPES", "CAMERA_INFO_TYPES", "ENCODINGS", "bag_paths",
           "open_bag", "bag_info", "format_bag_info", "select_topic", "read_pose_topic", "camera_from_info",
           "BagFrames", "read_bag"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}   # raw image encodings -> channels

_INSTALL = "pip install 'trunkslam[bag]' (or pip install rosbags)"


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise RuntimeError(f"reading ROS bags needs the rosbags package: {_INSTALL}") from None
    return AnyReader


def _msgtype(t: str) -> str:
    """A type name in the ``pkg/msg/Name`` form (ROS 1 bags name it ``pkg/Name``)."""
    parts = str(t).split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else str(t)


def _short(t: str) -> str:
    return str(t).replace("/msg/", "/")


def bag_paths(path) -> list[Path]:
    """What ``rosbags`` opens for a bag path: a ROS 1 ``.bag`` file, or a ROS 2 bag's folder.

    A ROS 2 bag is the folder that holds ``metadata.yaml`` and its ``.db3`` or ``.mcap`` files; the path of
    one of those files is taken as its folder.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"bag (--bag) {p}: missing; give a ROS 1 .bag file or a ROS 2 bag folder")
    if p.is_file() and p.suffix in (".db3", ".mcap") and (p.parent / "metadata.yaml").is_file():
        p = p.parent
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise ValueError(f"bag {p}: a folder without metadata.yaml; a ROS 2 bag is the folder that ros2 bag "
                             f"record writes (metadata.yaml beside its .db3 or .mcap files)")
        return [p]
    if p.suffix != ".bag":
        raise ValueError(f"bag {p}: expected a ROS 1 .bag file or a ROS 2 bag folder (with metadata.yaml), "
                         f"got a {p.suffix or 'extensionless'} file")
    return [p]


@contextmanager
def open_bag(path):
    """``with open_bag(path) as reader``: the bag opened as a ``rosbags.highlevel.AnyReader``."""
    reader = _open(path)
    try:
        yield reader
    finally:
        reader.close()


def _open(path):
    """An opened ``rosbags.highlevel.AnyReader`` of the bag; close it."""
    AnyReader = _rosbags()
    paths = bag_paths(path)
    from rosbags.highlevel import AnyReaderError

    reader = AnyReader(paths)
    try:
        reader.open()
    except (AnyReaderError, OSError, KeyError, ValueError) as exc:
        raise ValueError(f"bag {path}: cannot be read ({exc})") from None
    return reader


def _topics(reader) -> dict[str, str]:
    """topic -> message type (``pkg/msg/Name``)."""
    out = {}
    for c in reader.connections:
        out.setdefault(c.topic, _msgtype(c.msgtype))
    return out


def bag_info(path) -> list[dict]:
    """The topics of a bag: name, type, message count, rate and time span.

    Returns
    -------
    list of dict
        Per topic, sorted by name: ``topic``, ``type`` (``pkg/msg/Name``), ``count``, ``rate_hz`` ((count - 1)
        over the span of the bag's record times, None below 2 messages), ``start_s`` and ``end_s``
        (record times, seconds).
    """
    with open_bag(path) as reader:
        types = _topics(reader)
        times = {t: [] for t in types}
        for c, t, _ in reader.messages():
            times[c.topic].append(t)
    rows = []
    for topic in sorted(types):
        ts = np.array(times[topic], dtype=np.int64)
        span = (ts[-1] - ts[0]) * 1e-9 if len(ts) else 0.0
        rows.append({"topic": topic, "type": types[topic], "count": int(len(ts)),
                     "rate_hz": (len(ts) - 1) / span if len(ts) > 1 and span > 0 else None,
                     "start_s": ts[0] * 1e-9 if len(ts) else None, "end_s": ts[-1] * 1e-9 if len(ts) else None})
    return rows


def format_bag_info(path, rows) -> str:
    """``bag_info`` as the table ``trunkslam bag-info`` prints."""
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    w = max([5] + [len(r["topic"]) for r in rows])
    wt = max([4] + [len(_short(r["type"])) for r in rows])
    lines = [f"{path}: {len(rows)} topics", f"{'topic':<{w}}  {'type':<{wt}}  {'count':>7}  {'rate Hz':>8}  "
                                            f"{'start s':>16}  {'end s':>16}"]
    for r in rows:
        lines.append(f"{r['topic']:<{w}}  {_short(r['type']):<{wt}}  {r['count']:>7}  {f(r['rate_hz'], '8.2f'):>8}  "
                     f"{f(r['start_s'], '16.3f'):>16}  {f(r['end_s'], '16.3f'):>16}")
    return "\n".join(lines)


def select_topic(path, topics: dict, given, types, kind: str, option: str, exclude=()) -> str:
    """The topic of one kind: ``given`` (checked), else the bag's only topic of one of ``types``.

    Raises
    ------
    ValueError
        A topic not in the bag (the message lists the bag's topics), a topic of another type, no topic or
        several topics of the kind when none is given.
    """
    listing = ", ".join(f"{t} ({_short(m)})" for t, m in sorted(topics.items())) or "no topics"
    want = " or ".join(_short(t) for t in types)
    if given is not None:
        if given not in topics:
            raise ValueError(f"bag {path}: {option} {given}: no such topic; the bag holds {listing}")
        if topics[given] not in types:
            raise ValueError(f"bag {path}: {option} {given} is of type {_short(topics[given])}, which trunkslam "
                             f"does not read as the {kind}; expected {want}")
        return given
    found = sorted(t for t, m in topics.items() if m in types and t not in exclude)
    if len(found) == 1:
        return found[0]
    if not found:
        raise ValueError(f"bag {path}: no {kind} topic ({want}); the bag holds {listing}")
    raise ValueError(f"bag {path}: {len(found)} {kind} topics ({', '.join(found)}); choose one with {option}")


def _stamp(msg) -> int:
    """The header stamp of a message, nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _stamps(ns, record_ns) -> np.ndarray:
    """Seconds of the header stamps; the record times when every header stamp is zero (an unstamped topic)."""
    a = np.asarray(ns, dtype=np.int64)
    if len(a) and not np.any(a):
        a = np.asarray(record_ns, dtype=np.int64)
    return (a // 1_000_000_000).astype(float) + (a % 1_000_000_000) / 1e9


def _fmt_ns(ns: int) -> str:
    """Nanoseconds as seconds, exactly: 10.2 for 10_200_000_000."""
    return repr(int(ns) // 1_000_000_000 + (int(ns) % 1_000_000_000) / 1e9)


def read_pose_topic(reader, path, topic: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Times and planar poses of a pose topic (``nav_msgs/Odometry``: ``pose.pose``; ``PoseStamped``: ``pose``).

    Times are the header stamps (the record times for a topic whose stamps are all zero); yaw as in a TUM
    file (:func:`trunkslam._sequence.read_tum_poses`).

    Raises
    ------
    ValueError
        NaN or infinite values, a zero quaternion, stamps that do not increase, fewer than 2 messages; the
        message names the bag, the topic, the message's index and stamp.
    """
    conns = [c for c in reader.connections if c.topic == topic]
    stamps, record, rows = [], [], []
    for c, t, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, c.msgtype)
        pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        p, q = pose.position, pose.orientation
        vals = [p.x, p.y, q.x, q.y, q.z, q.w]
        stamps.append(_stamp(msg))
        record.append(t)
        k = len(rows)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"bag {path}: {topic}: message {k} (stamp {_fmt_ns(stamps[-1])} s): NaN or infinite "
                             f"value in the {what}; repair or drop the message")
        if math.hypot(*vals[2:]) < 1e-9:
            raise ValueError(f"bag {path}: {topic}: message {k}: the orientation quaternion is zero")
        rows.append(vals)
    if len(rows) < 2:
        raise ValueError(f"bag {path}: {topic}: expected at least 2 messages of {what}, got {len(rows)}")
    t = _stamps(stamps, record)
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise ValueError(f"bag {path}: {topic}: the {what} goes back in time at message {k} (stamp {float(t[k])!r} s "
                         f"after {float(t[k - 1])!r} s); the stamps must increase strictly")
    a = np.array(rows)
    qx, qy, qz, qw = a[:, 2], a[:, 3], a[:, 4], a[:, 5]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return t, np.column_stack([a[:, 0], a[:, 1], yaw])


def camera_from_info(msg, height_m: float, pitch_rad: float, source: str):
    """A ``sim.PinholeCamera`` from a ``sensor_msgs/CameraInfo`` (size, K, distortion) and a mount.

    Raises
    ------
    ValueError
        A non-positive focal length, a skewed K, an unknown distortion model or the wrong number of its
        coefficients, naming ``source``.
    """
    from sim import DISTORTION_MODELS, PinholeCamera

    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, float).reshape(3, 3)   # ROS 1: K, D
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{source}: camera info k: expected positive focal lengths, got fx = {K[0, 0]!r}, "
                         f"fy = {K[1, 1]!r}; the camera is not calibrated: give a whole camera file (--camera)")
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"{source}: camera info k: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {K.reshape(-1).tolist()}")
    model = str(msg.distortion_model) or "plumb_bob"
    D = [float(v) for v in np.asarray(msg.d if hasattr(msg, "d") else msg.D, float).reshape(-1)]
    if model not in DISTORTION_MODELS:
        raise ValueError(f"{source}: camera info distortion_model: expected one of {list(DISTORTION_MODELS)}, got "
                         f"{model!r}; give a whole camera file (--camera)")
    n = DISTORTION_MODELS[model]
    if len(D) not in (0, n):
        raise ValueError(f"{source}: camera info d: {model} takes {n} coefficients, got {len(D)}")
    return PinholeCamera(int(msg.width), int(msg.height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                         float(K[1, 2]), float(height_m), float(pitch_rad), distortion_model=model,
                         distortion=tuple(D) if D else (0.0,) * n)


def _decode_raw(msg) -> np.ndarray | None:
    """BGR uint8 of a ``sensor_msgs/Image`` of one of :data:`ENCODINGS`; None when its data is too short."""
    import cv2

    ch = ENCODINGS[msg.encoding.lower()]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if h < 1 or w < 1 or step < w * ch or len(data) < step * h:
        return None
    a = data[:step * h].reshape(h, step)[:, :w * ch].reshape(h, w, ch)
    enc = msg.encoding.lower()
    if enc == "bgr8":
        return a.copy()
    code = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}[enc]
    return cv2.cvtColor(np.ascontiguousarray(a), code)


class BagFrames:
    """The frames of one image topic of a bag, read in order while the loop runs.

    Image k is the k-th message in stamp order. Reading k after k - 1 continues one pass over the bag;
    any other order starts a new pass at the message's record time.
    """

    def __init__(self, path, topic: str, msgtype: str, record_ns, stamps_s, order):
        self.path = Path(path)
        self.topic = topic
        self.msgtype = msgtype
        self._record = np.asarray(record_ns, dtype=np.int64)     # per message in bag order
        self._stamps = np.asarray(stamps_s, float)
        self._order = [int(j) for j in order]                     # image k -> message index in bag order
        self._reader = None
        self._gen = None
        self._next = 0

    def label(self, k: int) -> str:
        return f"{self.topic}@{self._stamps[self._order[k]]:.9f}"

    def location(self, k: int) -> str:
        return f"{self.path}:{self.label(k)}"

    def close(self) -> None:
        """Close the bag (it is opened again on the next read)."""
        if self._reader is not None:
            self._reader.close()
        self._reader = self._gen = None

    def _message(self, j: int):
        if self._reader is None:
            self._reader = _open(self.path)
            self._conns = [c for c in self._reader.connections if c.topic == self.topic]
        if self._gen is None or self._next > j or j - self._next > 64:
            start = int(self._record[j])
            self._gen = self._reader.messages(connections=self._conns, start=start)
            self._next = int(np.searchsorted(self._record, start, side="left"))
        for c, _, raw in self._gen:
            i, self._next = self._next, self._next + 1
            if i == j:
                return self._reader.deserialize(raw, c.msgtype)
        raise ValueError(f"{self.location(j)}: the message is gone from the bag")

    def read(self, k: int) -> np.ndarray | None:
        """BGR uint8 of image k, None when it cannot be decoded."""
        msg = self._message(self._order[k])
        if self.msgtype == "sensor_msgs/msg/CompressedImage":
            return decode_image(np.asarray(msg.data, np.uint8))
        return _decode_raw(msg)

    def probe(self, k: int):
        """(width, height, channels) of image k, None when it cannot be decoded
        (:func:`trunkslam._sequence.probe_image` of a CompressedImage; a raw Image's fields against the length
        of its data)."""
        msg = self._message(self._order[k])
        if self.msgtype == "sensor_msgs/msg/CompressedImage":
            return probe_image(np.asarray(msg.data, np.uint8))
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        ch = ENCODINGS[msg.encoding.lower()]
        ok = h > 0 and w > 0 and step >= w * ch and len(msg.data) >= step * h
        return (w, h, ch) if ok else None


def _image_stamps(reader, path, topic: str, msgtype: str):
    """Record times, header stamps and (for raw images) the encodings of an image topic's messages."""
    conns = [c for c in reader.connections if c.topic == topic]
    record, stamps = [], []
    for k, (c, t, raw) in enumerate(reader.messages(connections=conns)):
        msg = reader.deserialize(raw, c.msgtype)
        record.append(t)
        stamps.append(_stamp(msg))
        if msgtype == "sensor_msgs/msg/Image" and msg.encoding.lower().startswith("mono"):
            raise ValueError(f"bag {path}: {topic}: message {k}: grayscale image (encoding {msg.encoding!r}); "
                             f"the detector needs colour (RGB) images, since the tree colour distance map and "
                             f"the colour check (thesis 2.2, 2.7.5.2) are computed from each pixel's colour. "
                             f"Give the camera's colour topic (one of {', '.join(ENCODINGS)}, or compressed)")
        if msgtype == "sensor_msgs/msg/Image" and msg.encoding.lower() not in ENCODINGS:
            raise ValueError(f"bag {path}: {topic}: message {k}: image encoding {msg.encoding!r} is not read; "
                             f"expected one of {', '.join(ENCODINGS)} (or a CompressedImage topic)")
        if msgtype == "sensor_msgs/msg/CompressedImage" and "compresseddepth" in msg.format.lower():
            raise ValueError(f"bag {path}: {topic}: message {k}: a depth image ({msg.format!r}); give a colour "
                             f"image topic")
    if not record:
        raise ValueError(f"bag {path}: {topic}: no messages")
    return record, _stamps(stamps, record)


def read_bag(path, camera, image_topic=None, odom_topic=None, *, ground_truth=None, ground_truth_topic=None,
             camera_info_topic=None, odometry_noise=None, progress: bool = False):
    """Open a ROS bag as a recorded sequence, checking every input before any work.

    Parameters
    ----------
    path : path
        A ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP storage).
    camera : path or sim.PinholeCamera
        The camera file. One that holds only ``mount`` takes its intrinsics from the bag's
        ``sensor_msgs/CameraInfo`` (``camera_info_topic``, or the bag's only one; its first message).
    image_topic, odom_topic : str, optional
        ``sensor_msgs/Image`` or ``CompressedImage``, and ``nav_msgs/Odometry`` topics; each may be left out
        when the bag holds exactly one topic of its kind (the ground truth's topic aside).
    ground_truth : path, optional
        The true trajectory as a TUM file, or
    ground_truth_topic : str, optional
        a ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped`` topic of the bag.
    camera_info_topic : str, optional
    odometry_noise : dict or sim.OdometryNoise, optional
    progress : bool
        A progress bar over the image check.

    Returns
    -------
    trunkslam.Sequence
        Its frames are read from the bag (``BagFrames``) while the loop runs.

    Notes
    -----
    1. Topics are chosen and their types checked (:func:`select_topic`).
    2. The odometry and the ground truth are read (:func:`read_pose_topic`), the images' header stamps
       and encodings collected; images are ordered by stamp and a repeated stamp's later images dropped.
    3. :func:`trunkslam._sequence.assemble_sequence`: the overlap of image and odometry times, every image
       probed (size checked, undecodable ones left out), the interpolation to the image times.
    """
    from sim import PinholeCamera, read_camera_mount, read_camera_yaml
    from trunkslam._sequence import read_tum_poses

    if ground_truth is not None and ground_truth_topic is not None:
        raise ValueError("--ground-truth and --ground-truth-topic: give the ground truth once, as a file or a topic")
    mount = None
    if not isinstance(camera, PinholeCamera):
        mount = read_camera_mount(camera)
        camera = read_camera_yaml(camera) if mount is None else None
    if mount is None and camera_info_topic is not None:
        raise ValueError(f"--camera-info-topic: only with a camera file that holds only its mount; {camera!r} "
                         f"is calibrated already")
    with open_bag(path) as reader:
        topics = _topics(reader)
        gt_topic = None
        if ground_truth_topic is not None:
            gt_topic = select_topic(path, topics, ground_truth_topic, POSE_TYPES, "ground truth", "--ground-truth-topic")
        img_topic = select_topic(path, topics, image_topic, IMAGE_TYPES, "image", "--image-topic")
        odo_topic = select_topic(path, topics, odom_topic, ODOMETRY_TYPES, "odometry", "--odom-topic",
                                 exclude=(gt_topic,))
        if mount is not None:
            info_topic = select_topic(path, topics, camera_info_topic, CAMERA_INFO_TYPES, "camera info",
                                      "--camera-info-topic")
            conns = [c for c in reader.connections if c.topic == info_topic]
            first = next(reader.messages(connections=conns), None)
            if first is None:
                raise ValueError(f"bag {path}: {info_topic}: no messages")
            camera = camera_from_info(reader.deserialize(first[2], first[0].msgtype), *mount,
                                      source=f"bag {path}: {info_topic}")
        odo = (*read_pose_topic(reader, path, odo_topic, "odometry"), f"{path}:{odo_topic}")
        gt = None
        if gt_topic is not None:
            gt = (*read_pose_topic(reader, path, gt_topic, "ground truth"), f"{path}:{gt_topic}")
        record, stamps = _image_stamps(reader, path, img_topic, topics[img_topic])
    if ground_truth is not None:
        gt = (*read_tum_poses(ground_truth, "ground truth"), ground_truth)
    order = np.argsort(stamps, kind="stable")
    keep = np.concatenate([[True], np.diff(stamps[order]) > 0])          # a repeated stamp: its first image
    order = order[keep]
    frames = BagFrames(path, img_topic, topics[img_topic], record, stamps, order)
    seq = assemble_sequence(path, frames, stamps[order], camera, odo, gt, odometry_noise,
                            image_source=f"{path}:{img_topic}", progress=progress)
    seq.repeated = int(np.sum(~keep))
    return seq
