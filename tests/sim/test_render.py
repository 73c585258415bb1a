"""Rendered frames against the camera model and the ground truth (MuJoCo off-screen, MUJOCO_GL=egl)."""

import math

import numpy as np
import pytest

from sim import PinholeCamera, build_world, silhouette_mask, trajectory, world_to_robot
from sim._mjcf import camera_xml


@pytest.fixture(scope="module")
def park640():
    w = build_world("park", size=(640, 480))
    yield w
    w.close()


def test_intrinsics_against_a_render():
    """Small spheres at known points: their rendered centroids are the pinhole projections."""
    from sim._gl import import_mujoco, make_renderer

    mujoco = import_mujoco()        # picks the GL backend first when MUJOCO_GL is unset

    W, H, fovy, h, pitch = 640, 480, 60.0, 1.3, 12.0
    cam = PinholeCamera.from_fovy(W, H, fovy, h, math.radians(pitch))
    pose = (2.0, -1.0, 0.7)
    pts_r = np.array([[6.0, 0.0, 1.3], [5.0, 1.5, 0.2], [8.0, -2.5, 2.0], [4.0, -1.0, 0.6], [7.0, 2.2, 1.0]])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    pts_w = np.column_stack([pose[0] + c * pts_r[:, 0] - s * pts_r[:, 1], pose[1] + s * pts_r[:, 0] + c * pts_r[:, 1],
                             pts_r[:, 2]])
    geoms = "".join(f'<geom name="s{i}" type="sphere" size="0.08" pos="{p[0]} {p[1]} {p[2]}"/>' for i, p in enumerate(pts_w))
    xml = f"""<mujoco><visual><global offwidth="{W}" offheight="{H}"/><quality offsamples="0"/></visual>
      <worldbody>{geoms}<body name="robot" mocap="true">{camera_xml(h, pitch, fovy)}</body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.mocap_pos[0] = (pose[0], pose[1], 0)
    d.mocap_quat[0] = (math.cos(pose[2] / 2), 0, 0, math.sin(pose[2] / 2))
    mujoco.mj_forward(m, d)
    r = make_renderer(m, H, W)
    r.update_scene(d, camera="cam")
    r.enable_segmentation_rendering()
    seg = r.render()
    r.close()
    uv, Z = cam.project_world(pts_w, pose)
    for i in range(len(pts_w)):
        vv, uu = np.nonzero((seg[..., 0] == i) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)))
        assert len(uu) > 3, f"sphere {i} not rendered"
        got = np.array([uu.mean(), vv.mean()])
        err = np.abs(got - uv[i]).max()
        assert err < 0.3, f"sphere {i}: rendered centroid {got}, projected {uv[i]}, error {err:.3f} px"


def _row_run(row_mask, col):
    """Contiguous run of True around col in a 1-D mask, or None."""
    if not (0 <= col < len(row_mask)) or not row_mask[col]:
        return None
    a = col
    while a > 0 and row_mask[a - 1]:
        a -= 1
    b = col
    while b < len(row_mask) - 1 and row_mask[b + 1]:
        b += 1
    return a, b


def test_base_points_and_bearings_agree_with_the_render(park640):
    w = park640
    cam = w.camera
    _, poses = trajectory(w.spec.traversal)
    n_rows = n_bear = 0
    for k in range(0, 300, 25):
        pose = poses[k]
        _, mask, lab = w.render(pose, k)
        H, W = mask.shape
        for tr in lab["trunks"]:
            tree = w.layout.trees[tr["tree_id"]]
            lbl = tr["tree_id"] + 1
            # model: bearing of the base pixel through the camera model is the true bearing
            if tr["base_uv"] is not None:
                b = cam.pixel_bearing([tr["base_uv"]])[0]
                assert abs(math.degrees(b - tr["bearing"])) < 0.1, (k, tr)
            if not tr["base_visible"]:
                continue
            ub, vb = tr["base_uv"]
            col = int(round(ub))
            if not 0 <= col < W:
                continue
            rows = np.nonzero(mask[:, col] == lbl)[0]
            assert len(rows), f"frame {k} tree {tr['tree_id']}: no mask pixel in the base column"
            vlow = rows.max()
            # the trunk's nearest ground point (front of the base circle, seen from the camera)
            base = np.array([tree.x, tree.y])
            toward = (np.asarray(pose[:2]) - base) / np.linalg.norm(np.asarray(pose[:2]) - base)
            near = base + tree.radius * toward
            vn = cam.project_world([[near[0], near[1], 0.0]], pose)[0][0, 1]
            assert vb - 2 <= vlow <= vn + 2, (f"frame {k} tree {tr['tree_id']}: lowest mask pixel {vlow} not in "
                                              f"[base row {vb:.1f} - 2, near-point row {vn:.1f} + 2]")
            n_rows += 1
            # render: the silhouette's side edges just above the base row are symmetric about the
            # true bearing (where nothing occludes them: the rendered run is as wide as the silhouette)
            r = int(round(vb)) - 1
            run = _row_run(mask[r] == lbl, col) if 0 <= r < H else None
            sil = silhouette_mask(tree, cam, pose)
            if run is None or sil is None or run[0] == 0 or run[1] == W - 1:
                continue
            sm, (u0, v0) = sil
            scols = np.nonzero(sm[r - v0])[0] if 0 <= r - v0 < sm.shape[0] else []
            if len(scols) == 0 or (run[1] - run[0] + 1) < len(scols) - 1:
                continue
            bl, br = cam.pixel_bearing([[run[0] - 0.5, r], [run[1] + 0.5, r]])
            err = math.degrees((bl + br) / 2 - tr["bearing"])
            assert abs(err) < 0.1, (f"frame {k} tree {tr['tree_id']}: bearing from the rendered edges is "
                                    f"{err:.3f} deg off (expected < 0.1)")
            n_bear += 1
    assert n_rows >= 15 and n_bear >= 10, (n_rows, n_bear)


def test_labels_are_consistent_with_mask_and_silhouette(park640):
    w = park640
    _, poses = trajectory(w.spec.traversal)
    best = 0.0
    n = 0
    for k in (0, 60, 140, 220):
        _, mask, lab = w.render(poses[k], k)
        ids = set(np.unique(mask).tolist()) - {0}
        assert {t["tree_id"] + 1 for t in lab["trunks"]} == ids
        for tr in lab["trunks"]:
            m = mask == tr["tree_id"] + 1
            vs, us = np.nonzero(m)
            assert tr["visible_px"] == m.sum()
            assert tr["bbox"] == [us.min(), vs.min(), us.max(), vs.max()]
            rows = m.sum(axis=1)
            assert tr["width_px"] == pytest.approx(rows[rows > 0].mean(), abs=1e-3)
            sal = (tr["width_px"] >= 6 and tr["bbox"][3] - tr["bbox"][1] + 1 >= 40
                   and tr["visible_fraction"] >= 0.5 and tr["base_visible"])
            assert tr["salient"] == sal
            assert 0 < tr["visible_fraction"] <= 1
            xr = world_to_robot([[w.layout.trees[tr["tree_id"]].x, w.layout.trees[tr["tree_id"]].y]], poses[k])[0]
            assert tr["range"] == pytest.approx(math.hypot(*xr))
            # the rendered mask lies inside the computed unoccluded silhouette (1 px slack)
            sm, (u0, v0) = silhouette_mask(w.layout.trees[tr["tree_id"]], w.camera, poses[k])
            pad = np.zeros_like(m)
            pad[v0:v0 + sm.shape[0], u0:u0 + sm.shape[1]] = sm
            import cv2
            pad = cv2.dilate(pad.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            inside = (m & pad).sum() / m.sum()
            assert inside > 0.99, f"frame {k} tree {tr['tree_id']}: only {inside:.3f} of the mask in the silhouette"
            best = max(best, tr["visible_fraction"])
            n += 1
    assert n >= 8 and best > 0.93, (n, best)


def test_lowcontrast_trunks_match_background_intensity_not_chroma():
    w = build_world("lowcontrast", size=(320, 240))
    try:
        _, poses = trajectory(w.spec.traversal)
        Yt, Yb, Ct, Cb = [], [], [], []
        for k in (20, 120, 220):
            rgb, mask, _ = w.render(poses[k], k)
            img = rgb.astype(float)
            Y = img @ np.array([0.299, 0.587, 0.114])
            chroma = img[..., 0] - img[..., 1]           # red-green opponent channel
            trunk = mask > 0
            back = ~trunk
            Yt.append(Y[trunk].mean()); Yb.append(Y[back].mean())
            Ct.append(chroma[trunk].mean()); Cb.append(chroma[back].mean())
        yt, yb, ct, cb = map(np.mean, (Yt, Yb, Ct, Cb))
        assert abs(yt - yb) / yb < 0.15, f"trunk luminance {yt:.1f} vs background {yb:.1f}"
        assert ct - cb > 25, f"trunk red-green {ct:.1f} vs background {cb:.1f}: chroma should differ"
    finally:
        w.close()


def test_urban_distractors_are_not_trunks():
    w = build_world("urban", size=(160, 120))
    try:
        kinds = {t.kind for t in w.trees}
        assert {"tree", "lamp_post", "sign_pole", "bin", "building_front"} <= kinds
        tree_ids = {t.tree_id for t in w.trees if t.kind == "tree"}
        _, poses = trajectory(w.spec.traversal)
        for k in (0, 50, 100):
            _, mask, lab = w.render(poses[k], k)
            assert set((np.unique(mask[mask > 0]) - 1).tolist()) <= tree_ids
            assert {t["tree_id"] for t in lab["trunks"]} <= tree_ids
        # distractor geoms are in the model but map to 0 in the trunk mask
        names = [w.model.geom(i).name for i in range(w.model.ngeom)]
        assert sum(n.startswith(("lamp_", "sign_", "bin_", "facade_")) for n in names) >= 20
        assert all(w._lut[i] == 0 for i, n in enumerate(names) if not n.startswith("trunk_"))
    finally:
        w.close()


@pytest.mark.parametrize("name", ["park", "forest", "lowcontrast", "urban", "undergrowth"])
def test_every_builtin_builds_and_renders_with_another_seed(name):
    w = build_world(name, seed=7, size=(96, 72))
    try:
        _, poses = trajectory(w.spec.traversal)
        rgb, mask, lab = w.render(poses[len(poses) // 3], 1)
        assert rgb.shape == (72, 96, 3) and mask.dtype == np.uint16 and lab["frame"] == 1
        assert rgb.std() > 5, "flat image"
        assert len([t for t in w.trees if t.kind == "tree"]) == w.spec.trees.count
    finally:
        w.close()
