"""The hidden-foot test on drawn images: a bar standing on the ground, a bar whose foot a bush hides."""

from __future__ import annotations

import json

import numpy as np
import pytest

from landmarks import Trunk, detect_trunks, read_detections, write_detections
from landmarks._detector import DetectorParams
from landmarks._foot import FootParams, foot_hidden

FOG, LITTER, BARK, BUSH = (0.80, 0.80, 0.82), (0.50, 0.35, 0.20), (0.30, 0.28, 0.25), (0.15, 0.32, 0.10)
ON = FootParams(rgb=0.25)


def _world(bush: bool, seed: int = 0):
    """A 100 x 120 image: fog above row 60, litter below; a bar in columns 40..55 with its foot at row 80, or
    a bush over rows 70..110 (columns 20..80) that hides its lowest rows. Returns the image and the bar's
    sides as the detector would give them (ending at the last row of bark that is seen)."""
    rng = np.random.default_rng(seed)
    img = np.empty((120, 100, 3))
    img[:60], img[60:] = FOG, LITTER
    img[:81, 40:56] = BARK
    if bush:
        img[70:111, 20:81] = BUSH
    img = np.clip(img + rng.normal(0, 0.02, img.shape), 0, 1)
    v1 = 69 if bush else 80
    rows = np.arange(0, v1 + 1, dtype=float)
    return img, np.column_stack([np.full(rows.size, 40.0), rows]), np.column_stack([np.full(rows.size, 55.0), rows])


def test_a_foot_on_the_ground_is_seen_and_one_behind_a_bush_is_hidden():
    img, left, right = _world(bush=False)
    assert not foot_hidden(left, right, img, ON), "a bar standing on the litter was flagged as hiding its foot"
    img, left, right = _world(bush=True)
    assert foot_hidden(left, right, img, ON), "a bar whose lowest rows a bush hides was not flagged"
    assert not foot_hidden(left, right, img, FootParams()), "the test is off by default (rgb 0) and flagged"
    # the bar cut by the image's bottom row: nothing below to look at, not flagged
    assert not foot_hidden(left, right, img[:70], ON), "a base on the image's last row was flagged"


def test_foot_params_and_inputs_are_checked():
    img, left, right = _world(bush=False)
    for kw, name in ((dict(rgb=-0.1), "rgb"), (dict(below_rows=float("nan")), "below_rows"),
                     (dict(min_rows=0), "min_rows"), (dict(max_side_px=2.5), "max_side_px")):
        with pytest.raises(ValueError, match=f"FootParams.{name}"):
            FootParams(**kw)
    with pytest.raises(ValueError, match="image: expected an RGB array"):
        foot_hidden(left, right, img[..., 0], ON)
    with pytest.raises(ValueError, match="left, right: expected side contours"):
        foot_hidden(left[:, 0], right, img, ON)
    with pytest.raises(TypeError, match="params: expected FootParams"):
        foot_hidden(left, right, img, 0.25)


def _scene(bush: bool) -> np.ndarray:
    """640 x 480: fog above row 200, litter below, two textured bars standing on the litter; with ``bush`` a
    bush over the lower 70 rows of the left one."""
    rng = np.random.default_rng(3)
    img = np.empty((480, 640, 3), np.float32)
    img[:200], img[200:] = FOG, LITTER
    img += rng.normal(0, 0.02, img.shape).astype(np.float32)
    for u0, v0, v1 in ((140, 40, 420), (420, 60, 400)):
        rows = np.arange(v1 - v0)[:, None, None]
        img[v0:v1, u0 : u0 + 36] = np.array([0.25, 0.18, 0.12]) + rng.normal(0, 0.04, (v1 - v0, 36, 1)) \
            + 0.05 * np.sin(rows / 3.0)
    if bush:
        img[350:440, 100:220] = np.array(BUSH) + rng.normal(0, 0.02, (90, 120, 3))
    return np.clip(img, 0, 1)


def test_the_detector_flags_the_trunk_behind_the_bush_only_when_asked():
    img = _scene(bush=True)
    plain = detect_trunks(img)
    flagged = detect_trunks(img, params=DetectorParams(foot=ON))
    assert [t.base for t in plain] == [t.base for t in flagged], "the flag must not move any base"
    assert not any(t.foot_hidden for t in plain), "the default detector flagged a foot"
    got = {round(t.base[0] / 100): t.foot_hidden for t in flagged}
    left = [t for t in flagged if t.base[0] < 300]
    right = [t for t in flagged if t.base[0] >= 300]
    assert left and right, f"expected both bars found, got bases {[t.base for t in flagged]}"
    assert all(t.foot_hidden for t in left), f"the bar behind the bush was not flagged: {got}"
    assert not any(t.foot_hidden for t in right), f"the bar standing on the litter was flagged: {got}"
    clear = detect_trunks(_scene(bush=False), params=DetectorParams(foot=ON))
    assert clear and not any(t.foot_hidden for t in clear), [t.base for t in clear]


def test_the_flag_is_written_only_when_set_and_read_back(tmp_path):
    t = Trunk((10.5, 200.0), (11.0, 20.0), [[1, 20], [2, 200]], [[20, 20], [21, 200]], 19.0, 88.5)
    h = Trunk((50.5, 180.0), (51.0, 20.0), [[41, 20], [42, 180]], [[60, 20], [61, 180]], 19.0, 70.0, True)
    p = write_detections(tmp_path / "a.json", [t, h], image="x.png", method="edgeflow")
    doc = json.loads(p.read_text())
    assert "foot_hidden" not in doc["trunks"][0] and doc["trunks"][1]["foot_hidden"] is True, doc["trunks"]
    _, back = read_detections(p)
    assert [b.foot_hidden for b in back] == [False, True], [b.foot_hidden for b in back]
    doc["trunks"][1]["foot_hidden"] = "yes"
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="foot_hidden"):
        read_detections(p)
