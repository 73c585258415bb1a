"""The one reader and writer of detection JSON (``trunkslam-detections/1``, docs/formats.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["DETECTIONS_FORMAT", "write_detections", "read_detections", "detections_to_dict"]

DETECTIONS_FORMAT = "trunkslam-detections/1"


def detections_to_dict(trunks, image: str, method: str) -> dict:
    """The JSON object of one image's detections."""
    from landmarks._detector import METHODS, Trunk

    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    out = []
    for k, t in enumerate(trunks):
        if not isinstance(t, Trunk):
            raise TypeError(f"trunks[{k}]: expected a Trunk, got {type(t).__name__}")
        out.append(t.to_dict())
    return {"format": DETECTIONS_FORMAT, "image": str(image), "method": method, "trunks": out}


def write_detections(path, trunks, image: str, method: str) -> Path:
    """Write one image's detections to ``path`` (atomically: temporary file, then rename).

    Parameters
    ----------
    path : str or Path
        Output ``.json`` file.
    trunks : list of Trunk
    image : str
        The image path as the user gave it (recorded in the ``image`` field).
    method : str
        ``"edgeflow"``, ``"gabor"`` or ``"asmar"``.

    Returns
    -------
    Path
    """
    path = Path(path)
    doc = detections_to_dict(trunks, image, method)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    os.replace(tmp, path)
    return path


def read_detections(path) -> tuple[dict, list]:
    """Read a detection JSON file.

    Returns
    -------
    meta : dict
        ``format``, ``image``, ``method``.
    trunks : list of Trunk

    Raises
    ------
    ValueError
        If the file is not valid JSON, has another ``format`` or a malformed trunk (the message
        names the file and the field).
    """
    from landmarks._detector import Trunk

    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != DETECTIONS_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: expected format {DETECTIONS_FORMAT!r}, got {got!r}")
    for key in ("image", "method", "trunks"):
        if key not in doc:
            raise ValueError(f"{path}: missing field {key!r} (see docs/formats.md 'Detections')")
    if not isinstance(doc["trunks"], list):
        raise ValueError(f"{path}: 'trunks' must be a list")
    trunks = []
    for k, d in enumerate(doc["trunks"]):
        try:
            trunks.append(Trunk.from_dict(d))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: trunks[{k}]: {exc}") from None
    meta = {"format": doc["format"], "image": doc["image"], "method": doc["method"]}
    return meta, trunks
