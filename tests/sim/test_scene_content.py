"""Optional scene content (trees beside the path, low branches, ground cover at the feet), the orchard
scene, and the built-in scenes unchanged by them."""

import hashlib
import math

import numpy as np
import pytest

from scenes import load_scene, spec_from_dict
from sim import build_world, make_path, trajectory
from sim._layout import make_layout
from sim._mjcf import build_mjcf
from sim._sensor import apply_sensor, sensor_rng
from sim._world import _content_stream, _streams

#: sha256 (first 16 hex digits) of the MJCF text of each built-in scene at 64 x 48, the models whose
#: renders docs/figures.md measured; optional content that is off must leave them as they are.
BUILTIN_MODEL_TEXT = {"forest": "14e99a3fe17fd9bb", "lowcontrast": "b60648bee7ef0e91", "park": "322724f2bc3ff035",
                      "undergrowth": "d3dbf30674c225b8", "urban": "d9191e8b9fecdac8"}


def _model(spec):
    rl, rt, _ = _streams(spec.seed)
    tv = spec.traversal
    path = make_path(tv.path, tv.size_m, tv.clockwise)
    lay = make_layout(spec, path, rl, _content_stream(spec.seed))
    return path, lay, build_mjcf(spec, lay, rt, 64, 48)


@pytest.mark.parametrize("name", sorted(BUILTIN_MODEL_TEXT))
def test_builtin_scenes_keep_their_models(name):
    _, _, mj = _model(load_scene(name).with_overrides(size=(64, 48)))
    got = hashlib.sha256(mj.xml.encode()).hexdigest()[:16]
    assert got == BUILTIN_MODEL_TEXT[name], (name, got, BUILTIN_MODEL_TEXT[name])


def test_effects_stated_off_render_the_same_pixels_as_left_out():
    d = load_scene("park").to_dict()
    d["sensor"] = {"exposure_gain": 1.0, "jpeg_quality": 0, "read_noise_dn": 0.0, "defocus_px": 0.0}
    d["cover"] = {"foot_fraction": 0.0}
    d["trees"]["near_path_count"] = 0
    d["canopy"]["low_branches"] = [0.0, 0.0]
    pose = (0.0, -9.0, 0.2)
    out = []
    for spec in (load_scene("park"), spec_from_dict(d, source="off.toml")):
        with build_world(spec, size=(96, 72)) as w:
            out.append(w.render(pose, 3))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2]
    d["sensor"] = {"read_noise_dn": 3.0, "jpeg_quality": 80, "white_balance": [1.1, 1.0, 0.9]}
    on = spec_from_dict(d, source="on.toml")
    with build_world(on, size=(96, 72)) as w:
        noisy = w.render(pose, 3)
    assert np.array_equal(noisy[1], out[0][1]), "the sensor stage changes the image, not the mask"
    # the stage follows the render: the same as applying it to the frame rendered without it
    again = apply_sensor(out[0][0], on.sensor, sensor_rng(on.seed, 3))
    assert np.array_equal(noisy[0], again)
    diff = noisy[0].astype(float) - out[0][0]
    assert np.abs(diff).mean() > 2.0, np.abs(diff).mean()


def _one_tree(**extra):
    d = {"seed": 5, "area": {"size_m": [20.0, 20.0]},
         "trees": {"count": 1, "radius_m": [0.2, 0.2], "max_lean_deg": 0.0, "clear_path_m": 3.0},
         "canopy": {"enabled": False}, "lighting": {"shadows": False}}
    for sec, kv in extra.items():
        d.setdefault(sec, {}).update(kv)
    return spec_from_dict(d, source="one.toml")


def test_ground_cover_hides_the_foot_but_the_foot_stays_the_ground_truth():
    labs, masks = [], []
    for cover in ({}, {"foot_fraction": 1.0, "height_m": [0.15, 0.15], "blades": 200, "spread_m": 0.05}):
        with build_world(_one_tree(cover=cover), size=(160, 120)) as w:
            t = w.layout.trees[0]
            pose = (t.x - 3.0, t.y, 0.0)
            _, mask, lab = w.render(pose, 0)
        masks.append(mask)
        labs.append(next(k for k in lab["trunks"] if k["tree_id"] == 0))
    b = int(np.nonzero(masks[0].any(axis=1))[0].max())
    # 15 cm at 3 m with fy = 60 / tan(25 deg) = 128.7 px: most of the lowest 5 rows are hidden
    foot = [int((m[b - 4:b + 1] > 0).sum()) for m in masks]
    assert foot[1] < 0.5 * foot[0], foot
    assert int((masks[1][: b - 10] > 0).sum()) == int((masks[0][: b - 10] > 0).sum()), "only the foot is hidden"
    assert labs[0]["base_uv"] == labs[1]["base_uv"]
    assert labs[1]["base_visible"] and labs[1]["salient"], labs[1]


def test_near_path_trees_stand_beside_the_path_and_low_branches_below_the_crown():
    spec = _one_tree(trees={"count": 4, "near_path_count": 5, "near_path_m": [0.3, 0.6], "min_spacing_m": 1.0},
                     canopy={"enabled": True, "low_branches": [2.0, 2.0], "low_branch_height_m": [0.5, 1.0]})
    path, lay, _ = _model(spec)
    assert len(lay.trees) == 9 and [t.tree_id for t in lay.trees] == list(range(9))
    near = lay.trees[4:]
    gap = path.distance_to(np.array([(t.x, t.y) for t in near])) - np.array([t.radius for t in near])
    assert np.all(gap >= 0.3 - 1e-6) and np.all(gap <= 0.6 + 0.05), gap
    low = [b for b in lay.blobs if b.kind == "branch" and b.pos[2] < 0.5 + 1.6]
    assert len(low) >= 2 * 9, len(low)
    with pytest.raises(ValueError, match=r"rng_content: expected a numpy Generator when trees\.near_path_count"):
        make_layout(spec, path, np.random.default_rng(0))


def test_orchard_loads_lays_out_and_renders():
    spec = load_scene("orchard")
    assert spec.trees.placement == "rows" and spec.cover.foot_fraction > 0 and spec.sensor.jpeg_quality > 0
    with build_world(spec, size=(96, 72)) as w:
        assert len(w.layout.trees) == spec.trees.count + spec.trees.near_path_count
        assert any(b.kind == "blade" for b in w.layout.blobs)
        _, poses = trajectory(w.spec.traversal, w.path)
        rgb, mask, lab = w.render(poses[40], 2)
    assert rgb.shape == (72, 96, 3) and rgb.std() > 5 and lab["frame"] == 2 and mask.any()
    # at 640 x 480 the nearest trunks are 50-150 px wide: 2 r fx / gap with fx = 240 / tan(25 deg)
    fx = 240 / math.tan(math.radians(25))
    widest = 2 * spec.trees.radius_m[1] * fx / (spec.trees.near_path_m[0] + spec.trees.radius_m[1] + 1.0)
    assert 50 <= widest <= 150, widest
