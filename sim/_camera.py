"""Pinhole camera rigidly mounted on a ground robot (the frames of ``docs/formats.md``).

Frames
------
- World: x east, y north, z up; the ground is z = 0.
- Robot: origin on the ground, x forward, y left, z up; pose (x, y, theta) in the world.
- Camera: optical centre ``height_m`` above the robot origin, optical axis along robot +x pitched down
  by ``pitch_rad``, no roll. OpenCV convention: x_c right, y_c down, z_c forward; pixel (0, 0) is the
  centre of the top-left pixel.

MuJoCo's camera looks along its own -z with +y up, so its axes are (x_c, -y_c, -z_c) of ours; the
symmetric frustum of ``fovy`` puts the principal point at the image centre ((W - 1) / 2, (H - 1) / 2)
in pixel-centre coordinates, with square pixels (fx = fy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PinholeCamera", "DISTORTION_MODELS", "pose_to_matrix", "world_to_robot", "robot_to_world"]

#: Lens distortion models of the camera file (ROS ``distortion_model`` names) and their number of
#: coefficients: OpenCV's (k1, k2, p1, p2, k3), (k1, k2, p1, p2, k3, k4, k5, k6), fisheye (k1, k2, k3, k4).
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


def _as_points(points, dim: int, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name}: expected an array of shape (N, {dim}), got shape {np.shape(points)}")
    return arr


def pose_to_matrix(pose) -> np.ndarray:
    """Homogeneous 3x3 SE(2) matrix of a pose (x, y, theta)."""
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def world_to_robot(points_xy, pose) -> np.ndarray:
    """Express world points (N, 2) in the frame of a robot at ``pose`` = (x, y, theta)."""
    p = _as_points(points_xy, 2, "points_xy")
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    d = p - np.array([x, y])
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def robot_to_world(points_xy, pose) -> np.ndarray:
    """Express robot-frame points (N, 2) in the world for a robot at ``pose`` = (x, y, theta)."""
    p = _as_points(points_xy, 2, "points_xy")
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([c * p[:, 0] - s * p[:, 1] + x, s * p[:, 0] + c * p[:, 1] + y])


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics and mount of the robot's monocular camera.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fx, fy, cx, cy : float
        Pinhole intrinsics in pixels (OpenCV convention).
    height_m : float
        Height of the optical centre above the robot origin (on the ground), metres.
    pitch_rad : float
        Downward pitch of the optical axis, radians (positive looks down).
    distortion_model : str
        Lens distortion model, a key of :data:`DISTORTION_MODELS` (ROS names).
    distortion : tuple of float
        Its coefficients in OpenCV's order; () or all zeros: no distortion (the simulator's camera).

    Notes
    -----
    With distortion, :meth:`pixel_rays` undistorts the pixels (``cv2.undistortPoints``, or
    ``cv2.fisheye.undistortPoints`` for ``equidistant``) and :meth:`project_robot` distorts the
    projections (``cv2.projectPoints``, ``cv2.fisheye.projectPoints``). Without it both are the plain
    pinhole formulas.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_m: float = 1.0
    pitch_rad: float = 0.0
    distortion_model: str = "plumb_bob"
    distortion: tuple = ()

    def __post_init__(self):
        if self.distortion_model not in DISTORTION_MODELS:
            raise ValueError(f"camera distortion_model: expected one of {list(DISTORTION_MODELS)}, got "
                             f"{self.distortion_model!r}")
        d = tuple(float(v) for v in self.distortion)
        if len(d) not in (0, DISTORTION_MODELS[self.distortion_model]) or not all(math.isfinite(v) for v in d):
            raise ValueError(f"camera distortion: expected () or {DISTORTION_MODELS[self.distortion_model]} "
                             f"finite coefficients for {self.distortion_model}, got {self.distortion!r}")
        object.__setattr__(self, "distortion", d)
        if int(self.width) < 8 or int(self.height) < 8:
            raise ValueError(f"camera size: expected width, height >= 8 px, got {self.width}x{self.height}")
        for name in ("fx", "fy"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"camera {name}: expected a positive focal length in pixels, got {v}")
        for name in ("cx", "cy", "height_m", "pitch_rad"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"camera {name}: expected a finite number, got {getattr(self, name)}")
        if not -math.pi / 2 < float(self.pitch_rad) < math.pi / 2:
            raise ValueError(f"camera pitch_rad: expected a value in (-pi/2, pi/2), got {self.pitch_rad}")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_fovy(cls, width: int, height: int, fovy_deg: float, height_m: float = 1.0,
                  pitch_rad: float = 0.0) -> "PinholeCamera":
        """The camera MuJoCo renders for a ``<camera fovy=...>`` at this image size.

        fy = (H / 2) / tan(fovy / 2), fx = fy (square pixels), principal point at the image centre.
        """
        if not 1.0 <= float(fovy_deg) <= 170.0:
            raise ValueError(f"fovy_deg: expected a vertical field of view in [1, 170] degrees, got {fovy_deg}")
        f = (height / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)
        return cls(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0,
                   float(height_m), float(pitch_rad))

    @classmethod
    def from_dict(cls, d: dict) -> "PinholeCamera":
        """From the ``camera`` object of ``run.json``."""
        keys = ("width", "height", "fx", "fy", "cx", "cy", "height_m", "pitch_rad")
        missing = [k for k in keys if k not in d]
        if missing:
            raise ValueError(f"camera: missing keys {missing}; expected {list(keys)}")
        return cls(int(d["width"]), int(d["height"]), *(float(d[k]) for k in keys[2:]))

    def to_dict(self) -> dict:
        """The ``camera`` object of ``run.json``."""
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy),
                "height_m": float(self.height_m), "pitch_rad": float(self.pitch_rad)}

    @property
    def distortion_coefficients(self) -> np.ndarray:
        """The distortion coefficients, zeros filled in to the model's number."""
        d = np.zeros(DISTORTION_MODELS[self.distortion_model])
        d[: len(self.distortion)] = self.distortion
        return d

    @property
    def distorted(self) -> bool:
        """True when a distortion coefficient is not zero."""
        return any(v != 0.0 for v in self.distortion)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_robot_cam(self) -> np.ndarray:
        """Rotation whose columns are the camera axes (x_c right, y_c down, z_c forward) in the robot frame."""
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        x_c = np.array([0.0, -1.0, 0.0])
        z_c = np.array([c, 0.0, -s])       # optical axis, pitched down
        y_c = np.cross(z_c, x_c)           # = (-s, 0, -c): image-down
        return np.column_stack([x_c, y_c, z_c])

    @property
    def t_robot_cam(self) -> np.ndarray:
        """Optical centre in the robot frame."""
        return np.array([0.0, 0.0, float(self.height_m)])

    # ------------------------------------------------------------------ projection
    def project_robot(self, points_robot) -> tuple[np.ndarray, np.ndarray]:
        """Project robot-frame 3-D points (N, 3) to pixels.

        Returns
        -------
        uv : (N, 2) float array
            Pixel coordinates u = fx X/Z + cx, v = fy Y/Z + cy (NaN where Z <= 0).
        depth : (N,) float array
            Z in the camera frame, metres (<= 0 behind the camera).
        """
        P = _as_points(points_robot, 3, "points_robot")
        Pc = (P - self.t_robot_cam) @ self.R_robot_cam      # P_c = R^T (P_r - t)
        Z = Pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(Z > 0, self.fx * Pc[:, 0] / Z + self.cx, np.nan)
            v = np.where(Z > 0, self.fy * Pc[:, 1] / Z + self.cy, np.nan)
        uv = np.column_stack([u, v])
        front = Z > 0
        if self.distorted and np.any(front):
            import cv2

            obj = (Pc[front] / Z[front, None]).reshape(-1, 1, 3)
            zero = np.zeros(3)
            if self.distortion_model == "equidistant":
                img, _ = cv2.fisheye.projectPoints(obj, zero, zero, self.K, self.distortion_coefficients)
            else:
                img, _ = cv2.projectPoints(obj, zero, zero, self.K, self.distortion_coefficients)
            uv[front] = img.reshape(-1, 2)
        return uv, Z

    def project_world(self, points_world, pose) -> tuple[np.ndarray, np.ndarray]:
        """Project world 3-D points (N, 3) seen from a robot at ``pose`` = (x, y, theta)."""
        P = _as_points(points_world, 3, "points_world")
        xy = world_to_robot(P[:, :2], pose)
        return self.project_robot(np.column_stack([xy, P[:, 2]]))

    def pixel_rays(self, uv) -> np.ndarray:
        """Unit ray directions (N, 3) in the robot frame through pixels (N, 2)."""
        p = _as_points(uv, 2, "uv")
        if self.distorted:
            d_c = np.column_stack([self.undistort(p), np.ones(len(p))])
        else:
            d_c = np.column_stack([(p[:, 0] - self.cx) / self.fx, (p[:, 1] - self.cy) / self.fy,
                                   np.ones(len(p))])
        d_r = d_c @ self.R_robot_cam.T
        return d_r / np.linalg.norm(d_r, axis=1, keepdims=True)

    def undistort(self, uv) -> np.ndarray:
        """Normalised image coordinates (x/z, y/z) (N, 2) of the rays through the distorted pixels ``uv``."""
        import cv2

        p = _as_points(uv, 2, "uv").reshape(-1, 1, 2)
        D = self.distortion_coefficients
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        if self.distortion_model == "equidistant":
            out = cv2.fisheye.undistortPoints(p, self.K, D, criteria=crit)
        else:
            out = cv2.undistortPoints(p, self.K, D, criteria=crit)
        return out.reshape(-1, 2).astype(float)

    def pixel_bearing(self, uv) -> np.ndarray:
        """Bearing atan2(y_r, x_r) (N,) of the points seen at pixels ``uv``, radians, left positive.

        The optical centre lies above the robot origin, so the bearing of a pixel is that of the
        horizontal part of its ray, whatever the depth of the point.
        """
        d = self.pixel_rays(uv)
        return np.arctan2(d[:, 1], d[:, 0])

    def ground_point(self, uv) -> np.ndarray:
        """Robot-frame (x, y) (N, 2) where the rays through ``uv`` meet the ground z = 0.

        NaN for rays at or above the horizon.
        """
        d = self.pixel_rays(uv)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(d[:, 2] < -1e-9, -self.height_m / d[:, 2], np.nan)   # h + s d_z = 0
        return np.column_stack([s * d[:, 0], s * d[:, 1]])
