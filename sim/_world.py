"""A built scene that renders frame by frame in memory: RGB, trunk mask and per-trunk labels."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from sim._camera import PinholeCamera, world_to_robot
from sim._gl import import_mujoco, make_renderer
from sim._layout import Layout, make_layout
from sim._mjcf import TRUNK_SEGMENTS, build_mjcf
from sim._sensor import apply_sensor, sensor_is_identity, sensor_rng
from sim._traverse import OdometryNoise, Path2D, make_path

__all__ = ["World", "build_world", "trunk_labels", "silhouette_mask", "SALIENT_MIN_WIDTH_PX",
           "SALIENT_MIN_HEIGHT_PX", "SALIENT_MIN_VISIBLE_FRACTION", "BASE_VISIBLE_PX"]

# docs/formats.md's salient rule and base_visible rule.
SALIENT_MIN_WIDTH_PX = 6.0
SALIENT_MIN_HEIGHT_PX = 40
SALIENT_MIN_VISIBLE_FRACTION = 0.5
BASE_VISIBLE_PX = 3.0
_NEAR_M = 0.05          # near clipping plane of the render and of the silhouettes (m)


def _streams(seed: int):
    """Independent generators for layout, textures and odometry from one seed."""
    ss = np.random.SeedSequence(int(seed))
    return [np.random.default_rng(s) for s in ss.spawn(3)]


def _content_stream(seed: int) -> np.random.Generator:
    """The generator of the optional scene content (near-path trees, low branches, ground cover): the
    fourth child of ``SeedSequence(seed)``, so the three streams above stay as they were."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(3,)))


def silhouette_mask(tree, camera: PinholeCamera, pose, segments: int = TRUNK_SEGMENTS) -> tuple[np.ndarray, tuple] | None:
    """The unoccluded silhouette of a trunk in the image, as a boolean mask of its bounding box.

    Returns
    -------
    (mask, (u0, v0)) or None
        The mask of the bounding box whose top-left pixel is (u0, v0); None when nothing of the trunk
        is in front of the camera or inside the image.

    Notes
    -----
    1. The trunk mesh is the convex hull of its ground ring and top ring (linear taper, straight
       leaning axis; ``segments`` vertices at the mesh's angles, so this is the rendered polygon, not
       an idealised circle), so its projection is the convex hull of the projected ring vertices,
       after clipping against the near plane Z = 0.05 m.
    2. Clipping: points of the rings and of the segments joining them (ring edges, generators) with
       Z >= near are kept, and the crossing points of those segments with the plane are added; the
       convex hull of the clipped solid is the hull of those points.
    3. The hull is rasterised with ``cv2.fillConvexPoly`` (4 bits sub-pixel) and clipped to the image.
    """
    a = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    rings = []
    for z in (0.0, tree.height):
        c = tree.axis_point(z)[0]
        r = float(tree.radius_at(z))
        rings.append(np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full(segments, z)]))
    P = np.vstack(rings)
    xy = world_to_robot(P[:, :2], pose)
    Pr = np.column_stack([xy, P[:, 2]])
    Pc = (Pr - camera.t_robot_cam) @ camera.R_robot_cam
    Z = Pc[:, 2]
    if np.all(Z < _NEAR_M):
        return None
    pts = [Pc[Z >= _NEAR_M]]
    if np.any(Z < _NEAR_M):
        idx = np.arange(segments)
        edges = [(idx, (idx + 1) % segments), (idx + segments, (idx + 1) % segments + segments),
                 (idx, idx + segments)]
        for i, j in edges:
            zi, zj = Z[i], Z[j]
            cross = (zi - _NEAR_M) * (zj - _NEAR_M) < 0
            if np.any(cross):
                t = (_NEAR_M - zi[cross]) / (zj[cross] - zi[cross])
                pts.append(Pc[i[cross]] + t[:, None] * (Pc[j[cross]] - Pc[i[cross]]))
    Q = np.vstack(pts)
    u = camera.fx * Q[:, 0] / Q[:, 2] + camera.cx
    v = camera.fy * Q[:, 1] / Q[:, 2] + camera.cy
    W, H = camera.width, camera.height
    lim = 4.0 * max(W, H)
    u, v = np.clip(u, -lim, W + lim), np.clip(v, -lim, H + lim)   # keep the fixed-point maths in range
    hull = cv2.convexHull(np.column_stack([u, v]).astype(np.float32))[:, 0, :]
    u0, v0 = int(max(0, math.floor(hull[:, 0].min()))), int(max(0, math.floor(hull[:, 1].min())))
    u1, v1 = int(min(W - 1, math.ceil(hull[:, 0].max()))), int(min(H - 1, math.ceil(hull[:, 1].max())))
    if u1 < u0 or v1 < v0:
        return None
    canvas = np.zeros((v1 - v0 + 1, u1 - u0 + 1), np.uint8)
    shift = 4
    poly = np.rint((hull - np.array([u0, v0])) * (1 << shift)).astype(np.int32)
    cv2.fillConvexPoly(canvas, poly, 1, lineType=cv2.LINE_8, shift=shift)
    return canvas.astype(bool), (u0, v0)


def trunk_labels(mask: np.ndarray, trees, camera: PinholeCamera, pose, frame: int = 0,
                 cover: np.ndarray | None = None) -> dict:
    """Ground truth of one frame from its trunk mask (docs/formats.md ``labels/*.json``).

    Parameters
    ----------
    mask : (H, W) uint16
        0 = no trunk, tree_id + 1 = that tree's trunk (as rendered, occlusions included).
    trees : sequence of Tree
        All trees, indexable by tree_id.
    camera : PinholeCamera
    pose : (x, y, theta)
    frame : int
    cover : (H, W) uint16, optional
        tree_id + 1 on pixels of the ground cover at that tree's foot (``cover.foot_fraction``), else 0.

    Notes
    -----
    For every tree_id present in the mask:
    1. ``visible_px`` = its mask area; ``bbox`` = [u0, v0, u1, v1] of it (inclusive pixel indices);
       ``width_px`` = mean over its rows of the mask pixels in that row.
    2. ``base_uv`` = projection of the axis at z = 0 (null if behind the camera).
    3. ``top_uv`` = projection of the highest point of the axis, among 256 samples from 0 to
       ``height``, that is inside the image and lands on its own mask dilated by 2 px (the highest
       visible axis point); if none does, the highest sample inside the image; if the axis is off
       the image (trunk cut by the border), the highest sample within the image rows, else the
       highest in front of the camera; null only if the whole axis is behind the camera.
    4. ``visible_fraction`` = visible_px / area of the unoccluded silhouette within the image
       (:func:`silhouette_mask`), at most 1.
    5. ``base_visible``: base_uv inside the image and some mask pixel within 3 px of it; a pixel of the
       tree's own ground cover counts as its mask there (a foot hidden in its tuft is where the
       trunk meets the ground, and is scored as visible).
    6. ``salient``: width_px >= 6, bbox height >= 40 px, visible_fraction >= 0.5, base_visible.
    7. ``bearing`` = atan2(y_r, x_r) and ``range`` = hypot(x_r, y_r) of the axis at the ground.
    """
    H, W = mask.shape
    out = []
    slices = ndimage.find_objects(mask)
    by_id = {t.tree_id: t for t in trees}
    for lab, sl in enumerate(slices, start=1):
        if sl is None:
            continue
        tid = lab - 1
        t = by_id.get(tid)
        if t is None:
            continue
        sub = mask[sl] == lab
        n = int(sub.sum())
        if n == 0:
            continue
        vs, us = sl[0].start, sl[1].start
        rows = sub.any(axis=1)
        width = float(sub.sum(axis=1)[rows].mean())
        ys, xs = np.nonzero(sub)
        bbox = [int(us + xs.min()), int(vs + ys.min()), int(us + xs.max()), int(vs + ys.max())]
        base_w = t.axis_point(0.0)
        uv_b, Zb = camera.project_world(base_w, pose)
        base_uv = None if not np.all(np.isfinite(uv_b[0])) else [float(uv_b[0, 0]), float(uv_b[0, 1])]
        # top: highest visible axis sample
        zs = np.linspace(0.0, t.height, 256)
        uv_a, Za = camera.project_world(t.axis_point(zs), pose)
        ui, vi = np.rint(uv_a[:, 0]), np.rint(uv_a[:, 1])
        inside = np.isfinite(ui) & (ui >= 0) & (ui <= W - 1) & (vi >= 0) & (vi <= H - 1)
        top_uv = None
        if inside.any():
            pad = 2
            u_lo, v_lo = max(0, bbox[0] - pad), max(0, bbox[1] - pad)
            win = mask[v_lo:min(H, bbox[3] + pad + 1), u_lo:min(W, bbox[2] + pad + 1)] == lab
            dil = cv2.dilate(win.astype(np.uint8), np.ones((2 * pad + 1, 2 * pad + 1), np.uint8)).astype(bool)
            k_in = np.nonzero(inside)[0]
            uu, vv = ui[k_in].astype(int) - u_lo, vi[k_in].astype(int) - v_lo
            ok = (uu >= 0) & (vv >= 0) & (uu < dil.shape[1]) & (vv < dil.shape[0])
            hit = np.zeros(len(k_in), bool)
            hit[ok] = dil[vv[ok], uu[ok]]
            k = k_in[hit][-1] if hit.any() else k_in[-1]
            top_uv = [float(uv_a[k, 0]), float(uv_a[k, 1])]
        else:       # the axis is off the image (a trunk cut by the image border): highest sample
            rows_in = np.nonzero(np.isfinite(vi) & (vi >= 0) & (vi <= H - 1))[0]
            fin = rows_in if len(rows_in) else np.nonzero(np.isfinite(vi))[0]
            if len(fin):
                top_uv = [float(uv_a[fin[-1], 0]), float(uv_a[fin[-1], 1])]
        sil = silhouette_mask(t, camera, pose)
        sil_area = int(sil[0].sum()) if sil is not None else 0
        vis_frac = min(1.0, n / sil_area) if sil_area > 0 else 1.0
        base_vis = False
        if base_uv is not None and 0 <= base_uv[0] <= W - 1 and 0 <= base_uv[1] <= H - 1:
            d2 = (us + xs - base_uv[0]) ** 2 + (vs + ys - base_uv[1]) ** 2
            base_vis = bool(d2.min() <= BASE_VISIBLE_PX ** 2)
            if not base_vis and cover is not None:
                r = int(math.ceil(BASE_VISIBLE_PX))
                bu, bv = int(round(base_uv[0])), int(round(base_uv[1]))
                vv, uu = np.mgrid[max(0, bv - r):min(H, bv + r + 1), max(0, bu - r):min(W, bu + r + 1)]
                near = (uu - base_uv[0]) ** 2 + (vv - base_uv[1]) ** 2 <= BASE_VISIBLE_PX ** 2
                base_vis = bool(np.any(cover[vv[near], uu[near]] == lab))
        xr = world_to_robot(base_w[:, :2], pose)[0]
        salient = (width >= SALIENT_MIN_WIDTH_PX and (bbox[3] - bbox[1] + 1) >= SALIENT_MIN_HEIGHT_PX
                   and vis_frac >= SALIENT_MIN_VISIBLE_FRACTION and base_vis)
        out.append({"tree_id": int(tid), "base_uv": base_uv, "top_uv": top_uv, "bbox": bbox,
                    "width_px": round(width, 4), "visible_px": n, "visible_fraction": round(vis_frac, 6),
                    "base_visible": base_vis, "salient": bool(salient),
                    "bearing": float(math.atan2(xr[1], xr[0])), "range": float(math.hypot(xr[0], xr[1]))})
    return {"frame": int(frame), "trunks": out}


@dataclass
class World:
    """A scene built into a MuJoCo model, with its renderer; render poses one by one.

    Attributes
    ----------
    spec : scenes.SceneSpec
    seed : int
    camera : PinholeCamera
    layout : Layout
        ``layout.trees`` (kind "tree") and ``layout.distractors``.
    path : Path2D
    odometry_rng : numpy.random.Generator
        The seeded stream for odometry noise.
    model : mujoco.MjModel
    """

    spec: object
    seed: int
    camera: PinholeCamera
    layout: Layout
    path: Path2D
    odometry_rng: np.random.Generator
    model: object
    _data: object = None
    _renderer: object = None
    _lut: np.ndarray = None
    _option: object = None
    _cover_lut: np.ndarray = None

    @property
    def trees(self) -> list:
        """All ``trees.csv`` rows (trees, then distractors)."""
        return self.layout.rows

    @property
    def odometry_noise(self) -> OdometryNoise:
        """The noise model of the spec."""
        return OdometryNoise.from_spec(self.spec.odometry)

    def _place(self, pose):
        mujoco = import_mujoco()

        x, y, th = (float(v) for v in pose)
        self._data.mocap_pos[0] = (x, y, 0.0)
        self._data.mocap_quat[0] = (math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
        mujoco.mj_kinematics(self.model, self._data)
        mujoco.mj_camlight(self.model, self._data)

    def render(self, pose, frame: int = 0, *, labels: bool = True):
        """Render the camera at robot pose (x, y, theta).

        Returns
        -------
        rgb : (H, W, 3) uint8
        mask : (H, W) uint16
            tree_id + 1 on trunk pixels (trunk geometry only), else 0.
        labels : dict or None
            ``labels/*.json`` content (see :func:`trunk_labels`); None if ``labels=False``.
        """
        pose = np.asarray(pose, dtype=float).reshape(-1)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose: expected finite (x, y, theta), got {pose.tolist()}")
        self._place(pose)
        r = self._renderer
        r.update_scene(self._data, camera="cam", scene_option=self._option)
        rgb = r.render().copy()
        sigma = float(self.spec.camera.blur_sigma_px)
        if sigma > 0:   # optical blur instead of (CPU-costly) multisampling; the mask stays geometric
            rgb = cv2.GaussianBlur(rgb, (0, 0), sigma)
        if not sensor_is_identity(self.spec.sensor):
            rgb = apply_sensor(rgb, self.spec.sensor, sensor_rng(self.seed, int(frame)))
        r.enable_segmentation_rendering()
        try:
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        mujoco = import_mujoco()

        objid, objtype = seg[..., 0], seg[..., 1]
        is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
        ids = np.clip(objid, 0, len(self._lut) - 1)
        mask = np.where(is_geom, self._lut[ids], 0).astype(np.uint16)
        cover = np.where(is_geom, self._cover_lut[ids], 0).astype(np.uint16) if self._cover_lut is not None else None
        lab = trunk_labels(mask, self.layout.trees, self.camera, pose, frame, cover) if labels else None
        return rgb, mask, lab

    def close(self):
        """Free the renderer (and its GL context)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def build_world(spec, seed: int | None = None, size=None) -> World:
    """Build the MuJoCo world of a scene spec.

    Parameters
    ----------
    spec : scenes.SceneSpec or str
        A spec, a built-in scene name or a TOML path.
    seed : int, optional
        Overrides ``spec.seed``; layout, textures and odometry noise all follow from it.
    size : (int, int), optional
        (width, height) in pixels, overrides the spec's camera size.

    Returns
    -------
    World

    Notes
    -----
    1. Three independent random streams from ``SeedSequence(seed).spawn(3)``: layout, textures,
       odometry; a fourth (``spawn_key=(3,)``) for the optional content; the sensor noise of frame i
       from ``spawn_key=(4, i)`` (``sim._sensor.sensor_rng``).
    2. Path -> layout (trunks keep clear of the path) -> textures and MJCF -> ``MjModel`` ->
       ``mujoco.Renderer`` (backend from :func:`sim._gl.select_backend`).
    3. A lookup table maps geom ids to tree_id + 1 for trunk geoms, 0 otherwise.
    """
    from scenes import SceneSpec, load_scene

    if not isinstance(spec, SceneSpec):
        spec = load_scene(spec)
    if size is not None or seed is not None:
        spec = spec.with_overrides(size=size, seed=seed)
    seed = int(spec.seed)
    rng_layout, rng_tex, rng_odo = _streams(seed)
    tv = spec.traversal
    path = make_path(tv.path, tv.size_m, tv.clockwise)
    layout = make_layout(spec, path, rng_layout, _content_stream(seed))
    cam = spec.camera
    camera = PinholeCamera.from_fovy(cam.width, cam.height, cam.fovy_deg, cam.height_m,
                                     math.radians(cam.pitch_deg))
    mj = build_mjcf(spec, layout, rng_tex, cam.width, cam.height)
    mujoco = import_mujoco()
    model = mujoco.MjModel.from_xml_string(mj.xml, mj.assets)
    data = mujoco.MjData(model)
    lut = np.zeros(model.ngeom, np.uint16)
    for tid, name in mj.trunk_geoms.items():
        lut[model.geom(name).id] = tid + 1
    cover_lut = None
    if mj.cover_geoms:
        cover_lut = np.zeros(model.ngeom, np.uint16)
        for name, tid in mj.cover_geoms.items():
            cover_lut[model.geom(name).id] = tid + 1
    renderer = make_renderer(model, cam.height, cam.width)
    sc = renderer.scene
    sc.flags[mujoco.mjtRndFlag.mjRND_FOG] = bool(spec.sky.fog)
    sc.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(spec.lighting.shadows)
    sc.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = True
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1          # MuJoCo shows only groups 0-2 by default; ours use 0-4
    return World(spec, seed, camera, layout, path, rng_odo, model, data, renderer, lut, option, cover_lut)
