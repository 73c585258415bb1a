"""A simulator run written as a ROS bag: the one writer of docs/formats.md, "ROS bags".

``trunkslam export-bag RUN_DIR OUT`` (:func:`export_bag`) writes the frames, the camera's calibration,
the noisy odometry and the true poses of a run directory as a ROS 2 bag (sqlite3 or MCAP storage) or a
ROS 1 bag, with the pure-Python ``rosbags`` package, so that ``trunkslam run --bag`` reads back what the
run directory holds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["BAG_FORMATS", "IMAGE_MODES", "TOPICS", "export_bag"]

BAG_FORMATS = ("ros2", "ros2-mcap", "ros1")
IMAGE_MODES = ("raw", "png")
TOPICS = {"image": "/camera/image_raw", "compressed": "/camera/image_raw/compressed",
          "camera_info": "/camera/camera_info", "odometry": "/odom", "ground_truth": "/ground_truth"}


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def _quaternion(theta: float):
    return 0.0, 0.0, math.sin(theta / 2.0), math.cos(theta / 2.0)


class _Messages:
    """The message classes of a type store and the stamp and pose parts they share."""

    def __init__(self, ts):
        self.ts = ts
        self.T = ts.types

    def header(self, t: float, frame_id: str):
        Time, Header = self.T["builtin_interfaces/msg/Time"], self.T["std_msgs/msg/Header"]
        ns = _ns(t)
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if "seq" in Header.__dataclass_fields__:                      # ROS 1
            return Header(seq=0, stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    def pose(self, x: float, y: float, theta: float):
        P, Pt, Q = (self.T[k] for k in ("geometry_msgs/msg/Pose", "geometry_msgs/msg/Point",
                                        "geometry_msgs/msg/Quaternion"))
        qx, qy, qz, qw = _quaternion(theta)
        return P(position=Pt(x=float(x), y=float(y), z=0.0), orientation=Q(x=qx, y=qy, z=qz, w=qw))

    def odometry(self, t, pose):
        T = self.T
        zero3 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero3, angular=zero3), covariance=np.zeros(36))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(*pose), covariance=np.zeros(36)),
            twist=twist)

    def pose_stamped(self, t, pose):
        return self.T["geometry_msgs/msg/PoseStamped"](header=self.header(t, "map"), pose=self.pose(*pose))

    def camera_info(self, t, cam):
        T = self.T
        K = np.asarray(cam.K, float).reshape(-1)
        P = np.array([K[0], 0.0, K[2], 0.0, 0.0, K[4], K[5], 0.0, 0.0, 0.0, 1.0, 0.0])
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        C = T["sensor_msgs/msg/CameraInfo"]
        mats = {"d": np.asarray(cam.distortion_coefficients, float), "k": K, "r": np.eye(3).reshape(-1), "p": P}
        if "D" in C.__dataclass_fields__:                             # ROS 1 spells them D, K, R, P
            mats = {k.upper(): v for k, v in mats.items()}
        return C(header=self.header(t, "camera"), height=int(cam.height), width=int(cam.width),
                 distortion_model=cam.distortion_model, binning_x=0, binning_y=0, roi=roi, **mats)

    def image(self, t, rgb):
        h, w = rgb.shape[:2]
        return self.T["sensor_msgs/msg/Image"](header=self.header(t, "camera"), height=h, width=w, encoding="rgb8",
                                               is_bigendian=0, step=3 * w, data=np.ascontiguousarray(rgb).reshape(-1))

    def compressed(self, t, png_bytes):
        return self.T["sensor_msgs/msg/CompressedImage"](header=self.header(t, "camera"), format="rgb8; png compressed bgr8",
                                                         data=np.frombuffer(png_bytes, np.uint8))


def export_bag(run, out, *, fmt: str = "ros2", images: str = "raw", progress: bool = False) -> Path:
    """Write a simulator run as a ROS bag.

    Parameters
    ----------
    run : sim.Run or path
        A run directory (``sim.read_run``).
    out : path
        The bag to write: a folder for ROS 2, a ``.bag`` file for ROS 1; it must not exist.
    fmt : str
        ``ros2`` (sqlite3 storage), ``ros2-mcap`` or ``ros1``.
    images : str
        ``raw``: ``sensor_msgs/Image`` rgb8 on ``/camera/image_raw``; ``png``: ``sensor_msgs/CompressedImage``
        (the frame files' PNG bytes as they are) on ``/camera/image_raw/compressed``. Both are lossless.
    progress : bool

    Returns
    -------
    Path
        ``out``.

    Notes
    -----
    Per frame k, stamped (header and record time) at the run's time t_k in nanoseconds: the image, its
    ``sensor_msgs/CameraInfo`` on ``/camera/camera_info`` (size, K, distortion; the mount has no field there),
    the odometry on ``/odom`` (``nav_msgs/Odometry``, frame ``odom``: the run's noisy steps integrated from
    (0, 0, 0), zero covariances) and the true pose on ``/ground_truth`` (``geometry_msgs/PoseStamped``, frame
    ``map``). A ROS 2 bag is written as rosbag2 version 8.
    """
    from tqdm import tqdm

    from sim import integrate_odometry, read_run

    if fmt not in BAG_FORMATS:
        raise ValueError(f"format: expected one of {BAG_FORMATS}, got {fmt!r}")
    if images not in IMAGE_MODES:
        raise ValueError(f"images: expected one of {IMAGE_MODES}, got {images!r}")
    out = Path(out)
    if out.exists():
        raise ValueError(f"output bag {out}: exists; choose a new path (a bag is never overwritten)")
    if fmt == "ros1" and out.suffix != ".bag":
        raise ValueError(f"output bag {out}: a ROS 1 bag is a file named *.bag")
    if not out.parent.is_dir():
        raise ValueError(f"output bag {out}: the folder {out.parent} does not exist")
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise RuntimeError("writing ROS bags needs the rosbags package: pip install 'trunkslam[bag]' "
                           "(or pip install rosbags)") from None
    if not hasattr(run, "frame"):
        run = read_run(run)
    odo = integrate_odometry(run.odometry)
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer

        ts = get_typestore(Stores.ROS1_NOETIC)
        writer, serialize = Writer(out), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        ts = get_typestore(Stores.ROS2_HUMBLE)
        writer = Writer(out, version=8, storage_plugin=StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3)
        serialize = ts.serialize_cdr
    M = _Messages(ts)
    img_type = "sensor_msgs/msg/Image" if images == "raw" else "sensor_msgs/msg/CompressedImage"
    with writer:
        conns = {"image": writer.add_connection(TOPICS["image" if images == "raw" else "compressed"], img_type,
                                                typestore=ts),
                 "info": writer.add_connection(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", typestore=ts),
                 "odom": writer.add_connection(TOPICS["odometry"], "nav_msgs/msg/Odometry", typestore=ts),
                 "gt": writer.add_connection(TOPICS["ground_truth"], "geometry_msgs/msg/PoseStamped", typestore=ts)}
        for k in tqdm(range(run.n_frames), desc="export bag", unit="frame", disable=not progress, leave=False):
            t = float(run.times[k])
            if images == "raw":
                img = M.image(t, run.frame(k))
            else:
                img = M.compressed(t, Path(run.frame_path(k)).read_bytes())
            for key, msg in (("info", M.camera_info(t, run.camera)), ("image", img),
                             ("odom", M.odometry(t, odo[k])), ("gt", M.pose_stamped(t, run.poses[k]))):
                writer.write(conns[key], _ns(t), serialize(msg, msg.__msgtype__))
    return out
