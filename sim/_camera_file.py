"""The camera file (docs/formats.md, "Camera file"): the one reader and the one writer.

The file is the calibration YAML of ROS's ``camera_calibration`` (the ``sensor_msgs/CameraInfo`` fields
``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``, ``distortion_model``,
``distortion_coefficients``, ``rectification_matrix``, ``projection_matrix``) with one extra top-level
key, ``mount``: the height of the optical centre above the ground and the downward pitch. The mount is a
key of the same file so that one file describes the whole camera, while a tool that reads the ROS file
(it ignores keys it does not know) still takes it as it is.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sim._camera import DISTORTION_MODELS, PinholeCamera

__all__ = ["read_camera_yaml", "read_camera_mount", "write_camera_yaml"]


def _fail(p, field, problem, fix):
    raise ValueError(f"{p}: {field}: {problem}; {fix}")


def _number(p, field, v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        _fail(p, field, f"expected a number, got {v!r}", "write a plain number")
    if not math.isfinite(x):
        _fail(p, field, f"expected a finite number, got {v!r}", "write a finite number")
    return x


def _matrix(p, doc, key, rows, cols, required=True):
    """The ``{rows, cols, data}`` matrix ``key`` of the file as a (rows, cols) array (None if absent)."""
    m = doc.get(key)
    if m is None:
        if required:
            _fail(p, key, "missing", f"add {key}: {{rows: {rows}, cols: {cols}, data: [...]}} "
                                     f"({rows * cols} numbers, row by row)")
        return None
    if not isinstance(m, dict) or "data" not in m:
        _fail(p, key, f"expected a mapping with rows, cols and data, got {m!r}",
              f"write {key}: {{rows: {rows}, cols: {cols}, data: [...]}}")
    r, c, data = m.get("rows"), m.get("cols"), m["data"]
    if r != rows or c != cols or not isinstance(data, list) or len(data) != rows * cols:
        n = len(data) if isinstance(data, list) else data
        _fail(p, key, f"expected a {rows}x{cols} matrix ({rows * cols} numbers), got rows={r}, cols={c} "
                      f"and {n} numbers", f"give rows: {rows}, cols: {cols} and {rows * cols} numbers, row by row")
    return np.array([_number(p, f"{key}.data[{i}]", v) for i, v in enumerate(data)]).reshape(rows, cols)


def _load(p: Path):
    import yaml

    try:
        doc = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"camera file {p}: missing; give the path of the calibration YAML (--camera)") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML ({exc}); write the file of docs/formats.md") from None
    if not isinstance(doc, dict):
        _fail(p, "(top level)", f"expected a mapping of fields, got {type(doc).__name__}",
              "write the file of docs/formats.md")
    return doc


def read_camera_mount(path) -> tuple[float, float] | None:
    """The mount of a camera file that holds only a mount (no ``camera_matrix``), else None.

    Parameters
    ----------
    path : path
        A camera file (docs/formats.md, "Camera file"); one without the calibration's fields takes its
        intrinsics from elsewhere (a bag's ``sensor_msgs/CameraInfo``).

    Returns
    -------
    (height_m, pitch_rad) or None
        None when the file has a ``camera_matrix``: read it with :func:`read_camera_yaml`.
    """
    p = Path(path)
    doc = _load(p)
    if "camera_matrix" in doc:
        return None
    extra = sorted(set(doc) - {"mount", "camera_name"})
    if extra:
        _fail(p, "camera_matrix", f"missing while the file has the calibration's fields {extra}",
              "give the whole calibration, or only mount: to take the intrinsics from the bag's CameraInfo")
    return _mount(p, doc)


def _mount(p, doc) -> tuple[float, float]:
    """The ``mount`` of a camera file's document: (height above the ground in metres, pitch in radians)."""
    mount = doc.get("mount")
    if not isinstance(mount, dict):
        _fail(p, "mount", f"missing or not a mapping (got {mount!r})",
              "add mount: {height_m: <metres above the ground>, pitch_deg: <degrees, positive down>}")
    unknown = sorted(set(mount) - {"height_m", "pitch_deg", "pitch_rad"})
    if unknown:
        _fail(p, "mount", f"unknown keys {unknown}", "give height_m and one of pitch_deg, pitch_rad")
    if "height_m" not in mount:
        _fail(p, "mount.height_m", "missing", "add the height of the optical centre above the ground, metres")
    h = _number(p, "mount.height_m", mount["height_m"])
    if not h > 0:
        _fail(p, "mount.height_m", f"expected a positive height in metres, got {h!r}",
              "measure the optical centre's height above the ground")
    if ("pitch_deg" in mount) == ("pitch_rad" in mount):
        _fail(p, "mount", "expected exactly one of pitch_deg and pitch_rad",
              "give the camera's downward pitch once (degrees or radians, positive looks down)")
    pitch = (_number(p, "mount.pitch_rad", mount["pitch_rad"]) if "pitch_rad" in mount
             else math.radians(_number(p, "mount.pitch_deg", mount["pitch_deg"])))
    if not -math.pi / 2 < pitch < math.pi / 2:
        _fail(p, "mount pitch", f"expected a pitch within (-90, 90) degrees, got {math.degrees(pitch)!r} degrees",
              "give the downward pitch of the optical axis (0: level)")
    return h, pitch


def read_camera_yaml(path) -> PinholeCamera:
    """Read a camera file: the intrinsics, the distortion and the mount of the robot's camera.

    Parameters
    ----------
    path : path
        A YAML file in the format of docs/formats.md ("Camera file").

    Returns
    -------
    PinholeCamera

    Raises
    ------
    ValueError
        A missing or unreadable file, a missing field, a matrix of the wrong size, a non-positive focal
        length, a skewed camera matrix, an unknown distortion model or the wrong number of its
        coefficients, a mount out of range. The message names the file, the field and the fix.

    Notes
    -----
    ``rectification_matrix`` and ``projection_matrix`` are checked when present and not used: the
    detector works on the raw images, whose base points are undistorted with ``camera_matrix`` and
    ``distortion_coefficients``. Already rectified images are described by their projection matrix's
    left 3x3 block as ``camera_matrix`` and zero distortion.
    """
    p = Path(path)
    doc = _load(p)
    size = []
    for key in ("image_width", "image_height"):
        if key not in doc:
            _fail(p, key, "missing", f"add {key}: <pixels> (the size of the calibrated images)")
        v = doc[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 8:
            _fail(p, key, f"expected an integer number of pixels >= 8, got {v!r}", "write the image size")
        size.append(int(v))
    K = _matrix(p, doc, "camera_matrix", 3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for name, f in (("fx", fx), ("fy", fy)):
        if not f > 0:
            _fail(p, f"camera_matrix {name}", f"expected a positive focal length in pixels, got {f!r}",
                  "give [fx, 0, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0")
    if K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        _fail(p, "camera_matrix", f"expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew), got "
                                  f"{K.reshape(-1).tolist()}", "calibrate without skew")
    model = doc.get("distortion_model", "plumb_bob")
    if model not in DISTORTION_MODELS:
        _fail(p, "distortion_model", f"expected one of {list(DISTORTION_MODELS)}, got {model!r}",
              "calibrate with one of these models")
    coeffs = doc.get("distortion_coefficients")
    if coeffs is None:
        _fail(p, "distortion_coefficients", "missing",
              f"add distortion_coefficients: {{rows: 1, cols: {DISTORTION_MODELS[model]}, data: [...]}} "
              f"(zeros for an ideal camera)")
    n = DISTORTION_MODELS[model]
    D = _matrix(p, doc, "distortion_coefficients", 1, n).reshape(-1)
    _matrix(p, doc, "rectification_matrix", 3, 3, required=False)
    _matrix(p, doc, "projection_matrix", 3, 4, required=False)
    h, pitch = _mount(p, doc)
    return PinholeCamera(size[0], size[1], float(fx), float(fy), float(cx), float(cy), h, pitch,
                         distortion_model=model, distortion=tuple(float(d) for d in D))


def write_camera_yaml(path, camera: PinholeCamera, camera_name: str = "camera") -> Path:
    """Write ``camera`` as a camera file that :func:`read_camera_yaml` reads back to an equal camera.

    Parameters
    ----------
    path : path
        The file to write.
    camera : PinholeCamera
    camera_name : str
        The file's ``camera_name``.

    Returns
    -------
    Path

    Notes
    -----
    Numbers are written with ``repr`` (the pitch as ``mount.pitch_rad``), so they read back exactly.
    The rectification is the identity and the projection matrix is [K | 0], as for a monocular camera.
    """
    import yaml

    if not isinstance(camera, PinholeCamera):
        raise TypeError(f"camera: expected sim.PinholeCamera, got {type(camera).__name__}")
    K = [float(v) for v in camera.K.reshape(-1)]
    D = [float(v) for v in camera.distortion_coefficients]
    P = [K[0], 0.0, K[2], 0.0, 0.0, K[4], K[5], 0.0, 0.0, 0.0, 1.0, 0.0]
    doc = {"image_width": int(camera.width), "image_height": int(camera.height), "camera_name": str(camera_name),
           "camera_matrix": {"rows": 3, "cols": 3, "data": K},
           "distortion_model": camera.distortion_model,
           "distortion_coefficients": {"rows": 1, "cols": len(D), "data": D},
           "rectification_matrix": {"rows": 3, "cols": 3, "data": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},
           "projection_matrix": {"rows": 3, "cols": 4, "data": P},
           "mount": {"height_m": float(camera.height_m), "pitch_rad": float(camera.pitch_rad)}}
    p = Path(path)
    p.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return p
