"""MJCF generation: the layout, its textures and meshes as one MuJoCo model (XML string + PNG assets).

Geom groups (for hiding classes of objects with ``mjvOption.geomgroup``): 0 ground, 1 trunks,
2 crowns and branches, 3 distractors, 4 bushes and rocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim import _textures as tx

__all__ = ["trunk_mesh", "build_mjcf", "camera_xml", "Mjcf", "GROUP_GROUND", "GROUP_TRUNK", "GROUP_CROWN",
           "GROUP_DISTRACTOR", "GROUP_UNDERGROWTH", "TRUNK_SEGMENTS", "TRUNK_RINGS"]

GROUP_GROUND, GROUP_TRUNK, GROUP_CROWN, GROUP_DISTRACTOR, GROUP_UNDERGROWTH = 0, 1, 2, 3, 4
TRUNK_SEGMENTS = 24     # vertices around a ring
TRUNK_RINGS = 6         # rings from the ground to the top

#: Blade colours of the ground cover (``cover.look``): four per look.
COVER_COLOURS = {"grass": ((0.30, 0.45, 0.14), (0.40, 0.52, 0.18), (0.22, 0.36, 0.10), (0.55, 0.58, 0.30)),
                 "dry": ((0.62, 0.55, 0.36), (0.50, 0.42, 0.28), (0.70, 0.64, 0.45), (0.42, 0.38, 0.22))}
_FOLIAGE = ((0.22, 0.38, 0.12), (0.28, 0.42, 0.14), (0.18, 0.32, 0.12))
_SKY = {"clear": ((0.35, 0.55, 0.85), (0.78, 0.86, 0.95)),
        "overcast": ((0.70, 0.72, 0.75), (0.82, 0.83, 0.85)),
        "dusk": ((0.25, 0.30, 0.50), (0.85, 0.62, 0.45))}


def trunk_mesh(tree, segments: int = TRUNK_SEGMENTS, rings: int = TRUNK_RINGS, tex_size=tx.BARK_SIZE):
    """Vertices, normals, texture coordinates and faces of a tapered, leaning trunk.

    Returns
    -------
    V : (M, 3) float, N : (M, 3) float, T : (M, 2) float, F : (K, 3) int

    Notes
    -----
    1. Horizontal rings at z_j = H j / (rings - 1), centred on the leaning axis, radius
       r(z) = r0 (1 - (1 - taper) z / H); the body is the convex hull of its end rings.
    2. The ring is closed with a duplicated seam vertex so that u can run from 0 to k continuously.
    3. Texture coordinates keep texels square at the ground: the texture wraps k = round(2 pi r0 /
       0.6 m) >= 1 times around the trunk, so one tile is W = 2 pi r0 / k wide and
       W * tex_h / tex_w tall; u = k a / (2 pi), v = z / (W tex_h / tex_w). Above the ground the taper
       narrows the pattern with the trunk, as on a real tree, instead of stretching it.
    4. A top cap closes the mesh (it hides inside the crown).
    """
    H = tree.height
    k = max(1, int(round(2 * math.pi * tree.radius / 0.6)))
    W = 2 * math.pi * tree.radius / k
    tile_h = W * tex_size[1] / tex_size[0]
    a = np.linspace(0.0, 2 * math.pi, segments + 1)
    zs = np.linspace(0.0, H, rings)
    V, N, T = [], [], []
    slope = tree.radius * (1.0 - tree.taper) / H
    for z in zs:
        c = tree.axis_point(z)[0]
        r = float(tree.radius_at(z))
        for i, ai in enumerate(a):
            V.append((c[0] + r * math.cos(ai), c[1] + r * math.sin(ai), z))
            n = np.array([math.cos(ai), math.sin(ai), slope])
            N.append(n / np.linalg.norm(n))
            T.append((k * i / segments, z / tile_h))
    F = []
    m = segments + 1
    for j in range(rings - 1):
        for i in range(segments):
            p, q = j * m + i, j * m + i + 1
            F += [(p, q, q + m), (p, q + m, p + m)]
    top = len(V)
    ct = tree.axis_point(H)[0]
    V.append(tuple(ct))
    N.append((0.0, 0.0, 1.0))
    T.append((0.0, 0.0))
    base = (rings - 1) * m
    for i in range(segments):
        F.append((base + i, base + i + 1, top))
    return np.array(V), np.array(N), np.array(T), np.array(F, dtype=int)


def camera_xml(height_m: float, pitch_deg: float, fovy_deg: float, name: str = "cam") -> str:
    """The ``<camera>`` element on the robot body: optical centre ``height_m`` up, axis along robot +x
    pitched down by ``pitch_deg``, no roll.

    MuJoCo's camera looks along its -z with +y up; ``xyaxes`` gives its x and y axes in the robot
    frame: x_mj = image right = robot -y; y_mj = image up = (sin p, 0, cos p); then
    -z_mj = (cos p, 0, -sin p) is the optical axis.
    """
    p = math.radians(pitch_deg)
    return (f'<camera name="{name}" pos="0 0 {height_m:.9g}" xyaxes="0 -1 0 {math.sin(p):.12f} 0 '
            f'{math.cos(p):.12f}" fovy="{fovy_deg:.12g}"/>')


def _fmt(arr) -> str:
    return " ".join(f"{v:.6g}" for v in np.ravel(arr))


def _rgba(rgb, a=1.0) -> str:
    return _fmt(list(rgb) + [a])


@dataclass
class Mjcf:
    """The model text, its PNG assets and the geom-name bookkeeping."""

    xml: str
    assets: dict
    trunk_geoms: dict          # tree_id -> geom name
    extent: float
    cover_geoms: dict = None   # geom name -> tree_id whose foot the blade stands at


def build_mjcf(spec, layout, rng: np.random.Generator, width: int, height: int) -> Mjcf:
    """The MJCF of a scene (see module docstring for geom groups).

    Parameters
    ----------
    spec : scenes.SceneSpec
    layout : sim._layout.Layout
    rng : numpy.random.Generator
        Texture randomness.
    width, height : int
        Off-screen buffer size.

    Notes
    -----
    1. Bark: two textures per species present; each tree gets its own material (texture variant times
       an RGB tint), so colour varies within and between trees.
    2. Ground: a tiling texture, ``trunk_colour_share`` of it painted in the scene's bark colours.
       With ``match_trunk_luminance`` ground, sky and fog are scaled (keeping their chroma) so that
       their rendered luminance (Rec. 601) matches the trunks' under the scene's lighting.
    3. Sun: a directional light with optional shadows. Ambient light comes from the headlight
       (ambient = ``lighting.ambient``, a faint 0.06 diffuse): MuJoCo's shadows also remove a light's
       own ambient term, which left shadows pitch black.
    4. Ground cover: each blade a thin box of a ``cover.look`` colour (``COVER_COLOURS``), in the
       undergrowth group; ``cover_geoms`` maps its name to the tree at whose foot it stands.
    5. Camera: on a mocap body at the robot pose, ``height_m`` up, pitched down by ``pitch_deg``
       (``xyaxes`` = camera x = robot -y, camera y = (sin p, 0, cos p)); MuJoCo looks along -z.
    """
    assets: dict = {}
    tex_xml, mat_xml, mesh_xml = [], [], []
    species = sorted({t.species for t in layout.trees})
    bark_mean = {}
    for sp in species:
        for v in range(2):
            img = tx.bark_texture(sp, rng)
            bark_mean[(sp, v)] = tx.mean_colour(img)
            name = f"bark_{sp}_{v}"
            assets[f"{name}.png"] = tx.to_png(img)
            tex_xml.append(f'<texture name="{name}" type="2d" file="{name}.png"/>')
    # mean trunk colour as rendered (texture mean times the tree's tint)
    trunk_cols = [bark_mean[(t.species, layout.variants[t.tree_id])] * np.array(layout.tints[t.tree_id])
                  for t in layout.trees]
    L_trunk = float(np.mean([tx.luminance(c) for c in trunk_cols])) if trunk_cols else 0.4

    gs = spec.ground
    g = tx.ground_texture(gs.kind, rng, trunk_cols[:12], gs.trunk_colour_share)
    sky_top, sky_hor = (np.array(c) for c in _SKY[spec.sky.kind])
    if gs.match_trunk_luminance:
        # Match what is rendered, not only the texture: a vertical trunk receives ambient plus on
        # average cos(el) / pi of the sun over its visible half, level ground ambient plus sin(el) of
        # it (+ the faint headlight); the sky is unlit, so it takes the trunk's rendered luminance.
        li = spec.lighting
        el = math.radians(li.sun_elevation_deg)
        e_trunk = li.ambient + 0.06 * 0.7 + li.sun_intensity * math.cos(el) / math.pi
        e_ground = li.ambient + 0.06 * 0.3 + li.sun_intensity * math.sin(el)
        target_g = L_trunk * e_trunk / e_ground
        g = np.clip(g * (target_g / max(tx.luminance(tx.mean_colour(g)), 1e-6)), 0, 1)
        L_sky = min(L_trunk * e_trunk, 0.95)
        sky_top = np.clip(sky_top * L_sky / tx.luminance(sky_top), 0, 1)
        sky_hor = np.clip(sky_hor * L_sky / tx.luminance(sky_hor), 0, 1)
    assets["ground.png"] = tx.to_png(g)
    tex_xml.append('<texture name="ground" type="2d" file="ground.png"/>')
    tile = {"grass": 3.0, "litter": 3.0, "moss": 3.0, "pavement": 4.0}[gs.kind]
    mat_xml.append(f'<material name="ground" texture="ground" texrepeat="{1 / tile:.6g} {1 / tile:.6g}" '
                   f'texuniform="true" specular="0" shininess="0" reflectance="0"/>')
    tex_xml.append(f'<texture name="sky" type="skybox" builtin="gradient" rgb1="{_fmt(sky_top)}" '
                   f'rgb2="{_fmt(sky_hor)}" width="256" height="1536"/>')

    for k, base in enumerate(_FOLIAGE):
        assets[f"foliage{k}.png"] = tx.to_png(tx.foliage_texture(rng, base))
        tex_xml.append(f'<texture name="foliage{k}" type="cube" file="foliage{k}.png"/>')
        mat_xml.append(f'<material name="foliage{k}" texture="foliage{k}" specular="0" shininess="0"/>')
    assets["rock.png"] = tx.to_png(tx.rock_texture(rng))
    tex_xml.append('<texture name="rock" type="cube" file="rock.png"/>')
    mat_xml.append('<material name="rock0" texture="rock" specular="0.05" shininess="0.1"/>')
    # some rocks take the trunks' mean colour (mossy, bark-stained stones: undergrowth shares it too)
    tint = np.clip(np.mean(trunk_cols, axis=0) / 0.47, 0, 1) if trunk_cols else np.ones(3)
    mat_xml.append(f'<material name="rock1" texture="rock" rgba="{_rgba(tint)}" specular="0.05" shininess="0.1"/>')
    n_facade = 3
    for k in range(n_facade):
        assets[f"facade{k}.png"] = tx.to_png(tx.facade_texture(rng))
        tex_xml.append(f'<texture name="facade{k}" type="2d" file="facade{k}.png"/>')
        mat_xml.append(f'<material name="facade{k}" texture="facade{k}" texrepeat="{1 / 3:.6g} {1 / 3:.6g}" '
                       f'texuniform="true" specular="0.05"/>')
    mat_xml.append('<material name="metal" rgba="0.22 0.24 0.23 1" specular="0.3" shininess="0.4"/>')
    mat_xml.append('<material name="steel" rgba="0.55 0.56 0.57 1" specular="0.4" shininess="0.5"/>')
    mat_xml.append('<material name="bin" rgba="0.12 0.30 0.16 1" specular="0.2"/>')
    mat_xml.append('<material name="wall" rgba="0.5 0.48 0.45 1" specular="0"/>')
    for k, c in enumerate(((0.75, 0.1, 0.1), (0.1, 0.25, 0.7), (0.9, 0.9, 0.9))):
        mat_xml.append(f'<material name="sign{k}" rgba="{_rgba(c)}" specular="0.3"/>')

    body = []
    trunk_geoms, cover_geoms = {}, {}
    cover_rgb = COVER_COLOURS[spec.cover.look]
    for t in layout.trees:
        V, Nn, T, F = trunk_mesh(t)
        mname = f"trunk{t.tree_id}"
        mesh_xml.append(f'<mesh name="{mname}" vertex="{_fmt(V)}" normal="{_fmt(Nn)}" texcoord="{_fmt(T)}" '
                        f'face="{_fmt(F)}"/>')
        mat_xml.append(f'<material name="bark{t.tree_id}" texture="bark_{t.species}_{layout.variants[t.tree_id]}" '
                       f'rgba="{_rgba(layout.tints[t.tree_id])}" specular="0.02" shininess="0.05"/>')
        gname = f"trunk_{t.tree_id}"
        trunk_geoms[t.tree_id] = gname
        body.append(f'<geom name="{gname}" type="mesh" mesh="{mname}" material="bark{t.tree_id}" '
                    f'group="{GROUP_TRUNK}"/>')
    branch_mats = {}
    for t in layout.trees:
        c = bark_mean[(t.species, layout.variants[t.tree_id])] * np.array(layout.tints[t.tree_id]) * 0.9
        branch_mats[t.tree_id] = c
    for i, b in enumerate(layout.blobs):
        if b.kind == "crown":
            body.append(f'<geom name="crown_{i}" type="ellipsoid" size="{_fmt(b.size)}" pos="{_fmt(b.pos)}" '
                        f'material="foliage{b.material}" group="{GROUP_CROWN}"/>')
        elif b.kind == "branch":
            body.append(f'<geom name="branch_{i}" type="capsule" size="{_fmt(b.size)}" pos="{_fmt(b.pos)}" '
                        f'quat="{_fmt(b.quat)}" rgba="{_rgba(branch_mats[b.owner])}" group="{GROUP_CROWN}"/>')
        elif b.kind == "bush":
            body.append(f'<geom name="bush_{i}" type="ellipsoid" size="{_fmt(b.size)}" pos="{_fmt(b.pos)}" '
                        f'material="foliage{b.material}" group="{GROUP_UNDERGROWTH}"/>')
        elif b.kind == "blade":
            cover_geoms[f"blade_{i}"] = b.owner
            body.append(f'<geom name="blade_{i}" type="box" size="{_fmt(b.size)}" pos="{_fmt(b.pos)}" '
                        f'quat="{_fmt(b.quat)}" rgba="{_rgba(cover_rgb[b.material % 4])}" '
                        f'group="{GROUP_UNDERGROWTH}"/>')
        elif b.kind == "rock":
            body.append(f'<geom name="rock_{i}" type="ellipsoid" size="{_fmt(b.size)}" pos="{_fmt(b.pos)}" '
                        f'quat="{_fmt(b.quat)}" material="rock{b.material % 2}" group="{GROUP_UNDERGROWTH}"/>')
    G = GROUP_DISTRACTOR
    for d in layout.distractors:
        n = d.tree_id
        az = math.radians(d.lean_azimuth_deg)
        if d.kind == "lamp_post":
            arm = 0.9
            ca, sa = math.cos(az), math.sin(az)
            body.append(f'<geom name="lamp_{n}" type="cylinder" size="{d.radius:.4g} {d.height / 2:.4g}" '
                        f'pos="{d.x:.4f} {d.y:.4f} {d.height / 2:.4f}" material="metal" group="{G}"/>')
            body.append(f'<geom name="lampbase_{n}" type="cylinder" size="{d.radius * 1.8:.4g} 0.25" '
                        f'pos="{d.x:.4f} {d.y:.4f} 0.25" material="metal" group="{G}"/>')
            body.append(f'<geom name="lamparm_{n}" type="capsule" fromto="{d.x:.4f} {d.y:.4f} {d.height - 0.1:.4f} '
                        f'{d.x + arm * ca:.4f} {d.y + arm * sa:.4f} {d.height:.4f}" size="0.035" material="metal" group="{G}"/>')
            body.append(f'<geom name="lamphead_{n}" type="box" size="0.25 0.12 0.06" pos="{d.x + arm * ca:.4f} '
                        f'{d.y + arm * sa:.4f} {d.height - 0.02:.4f}" euler="0 0 {az:.4f}" material="steel" group="{G}"/>')
        elif d.kind == "sign_pole":
            body.append(f'<geom name="sign_{n}" type="cylinder" size="{d.radius:.4g} {d.height / 2:.4g}" '
                        f'pos="{d.x:.4f} {d.y:.4f} {d.height / 2:.4f}" material="steel" group="{G}"/>')
            body.append(f'<geom name="signplate_{n}" type="box" size="0.3 0.015 0.3" pos="{d.x:.4f} {d.y:.4f} '
                        f'{d.height - 0.3:.4f}" euler="0 0 {az:.4f}" material="sign{n % 3}" group="{G}"/>')
        elif d.kind == "bin":
            body.append(f'<geom name="bin_{n}" type="cylinder" size="{d.radius:.4g} {d.height / 2:.4g}" '
                        f'pos="{d.x:.4f} {d.y:.4f} {d.height / 2:.4f}" material="bin" group="{G}"/>')
            body.append(f'<geom name="binlid_{n}" type="cylinder" size="{d.radius * 1.08:.4g} 0.03" '
                        f'pos="{d.x:.4f} {d.y:.4f} {d.height:.4f}" material="metal" group="{G}"/>')
        elif d.kind == "building_front":
            nx, ny = math.cos(az), math.sin(az)           # facing direction
            xa = (-ny, nx, 0.0)                           # along the facade
            body.append(f'<geom name="facade_{n}" type="plane" size="{d.radius:.4g} {d.height / 2:.4g} 1.5" '
                        f'pos="{d.x:.4f} {d.y:.4f} {d.height / 2:.4f}" xyaxes="{_fmt(xa)} 0 0 1" '
                        f'material="facade{n % n_facade}" group="{G}"/>')
            depth = 6.0
            body.append(f'<geom name="building_{n}" type="box" size="{d.radius:.4g} {depth / 2:.4g} {d.height / 2:.4g}" '
                        f'pos="{d.x - nx * (depth / 2 + 0.02):.4f} {d.y - ny * (depth / 2 + 0.02):.4f} {d.height / 2:.4f}" '
                        f'euler="0 0 {az - math.pi / 2:.4f}" material="wall" group="{G}"/>')

    ax, ay = spec.area.size_m
    extent = max(ax, ay) / 2.0 + 10.0
    ground_half = max(ax, ay) / 2.0 + 200.0
    li = spec.lighting
    el, az = math.radians(li.sun_elevation_deg), math.radians(li.sun_azimuth_deg)
    to_sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    cam = spec.camera
    sky = spec.sky
    fog_rgb = sky_hor
    fogstart = (sky.fog_start_m if sky.fog else 1e4) / extent
    fogend = (sky.fog_end_m if sky.fog else 2e4) / extent
    xml = f"""<mujoco model="{spec.name}">
  <compiler angle="radian"/>
  <option><flag contact="disable" gravity="disable"/></option>
  <statistic extent="{extent:.6g}" center="0 0 0"/>
  <visual>
    <global offwidth="{width}" offheight="{height}" fovy="{cam.fovy_deg:.6g}"/>
    <quality shadowsize="2048" offsamples="{int(cam.antialias_samples)}" numslices="16" numstacks="12" numquads="1"/>
    <headlight active="1" ambient="{_fmt([li.ambient] * 3)}" diffuse="{_fmt([0.06] * 3)}" specular="0 0 0"/>
    <map znear="{0.05 / extent:.6g}" zfar="{400.0 / extent:.6g}" fogstart="{fogstart:.6g}" fogend="{fogend:.6g}"
         haze="0.3" shadowclip="1.0"/>
    <rgba fog="{_rgba(fog_rgb)}" haze="{_rgba(fog_rgb)}"/>
  </visual>
  <asset>
    {chr(10).join('    ' + s for s in tex_xml).strip()}
    {chr(10).join('    ' + s for s in mat_xml).strip()}
    {chr(10).join('    ' + s for s in mesh_xml).strip()}
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="{'true' if li.shadows else 'false'}"
           pos="{_fmt(to_sun * extent)}" dir="{_fmt(-to_sun)}" diffuse="{_fmt([li.sun_intensity] * 3)}"
           ambient="0 0 0" specular="0.1 0.1 0.1"/>
    <geom name="ground" type="plane" size="{ground_half:.6g} {ground_half:.6g} 4" material="ground"
          group="{GROUP_GROUND}"/>
    {chr(10).join('    ' + s for s in body).strip()}
    <body name="robot" mocap="true">
      {camera_xml(cam.height_m, cam.pitch_deg, cam.fovy_deg)}
    </body>
  </worldbody>
</mujoco>
"""
    return Mjcf(xml, assets, trunk_geoms, extent, cover_geoms)
