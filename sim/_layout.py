"""Forest layout from a spec: trunks, crowns, branches, distractors, bushes and rocks (all seeded)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Tree", "Blob", "Layout", "make_layout", "TREE_CSV_FIELDS"]

TREE_CSV_FIELDS = ("tree_id", "x", "y", "radius", "height", "lean_deg", "lean_azimuth_deg", "kind")


@dataclass(frozen=True)
class Tree:
    """One row of ``trees.csv``: a tree (kind ``tree``) or a distractor.

    x, y: the trunk axis at the ground (m); radius at the ground (m); height: z of the top of the trunk
    axis (m); lean from the vertical and its azimuth from world x, counter-clockwise (deg). For
    ``building_front`` rows, x, y is the middle of the facade, radius half its width and
    lean_azimuth_deg the direction the facade faces.
    """

    tree_id: int
    x: float
    y: float
    radius: float
    height: float
    lean_deg: float = 0.0
    lean_azimuth_deg: float = 0.0
    kind: str = "tree"
    species: str = ""
    taper: float = 1.0

    def axis_point(self, z) -> np.ndarray:
        """World points (N, 3) of the trunk axis at heights ``z``."""
        z = np.atleast_1d(np.asarray(z, dtype=float))
        t = math.tan(math.radians(self.lean_deg))
        a = math.radians(self.lean_azimuth_deg)
        return np.column_stack([self.x + z * t * math.cos(a), self.y + z * t * math.sin(a), z])

    def radius_at(self, z) -> np.ndarray:
        """Horizontal cross-section radius at heights ``z`` (linear taper)."""
        z = np.asarray(z, dtype=float)
        return self.radius * (1.0 - (1.0 - self.taper) * z / self.height)

    def csv_row(self) -> dict:
        """The ``trees.csv`` fields."""
        return {"tree_id": self.tree_id, "x": self.x, "y": self.y, "radius": self.radius,
                "height": self.height, "lean_deg": self.lean_deg,
                "lean_azimuth_deg": self.lean_azimuth_deg, "kind": self.kind}


@dataclass(frozen=True)
class Blob:
    """An ellipsoid (crown part, bush, rock) or a capsule (branch) for the MJCF."""

    kind: str                 # "crown", "bush", "rock", "branch", "blade" (ground cover at a trunk foot)
    pos: tuple
    size: tuple               # ellipsoid half-axes, (radius, half-length) for a branch, box half-sizes for a blade
    owner: int = -1           # tree_id for crowns, branches and blades
    quat: tuple = (1.0, 0.0, 0.0, 0.0)
    material: int = 0


@dataclass
class Layout:
    """Everything placed in the world."""

    trees: list = field(default_factory=list)          # Tree, kind == "tree"
    distractors: list = field(default_factory=list)    # Tree, kind != "tree"
    blobs: list = field(default_factory=list)          # Blob
    tints: dict = field(default_factory=dict)          # tree_id -> RGB tint of its bark
    variants: dict = field(default_factory=dict)       # tree_id -> bark texture variant

    @property
    def rows(self) -> list:
        """All ``trees.csv`` rows: trees first, then distractors."""
        return list(self.trees) + list(self.distractors)


def _quat_z_to(d) -> tuple:
    """Quaternion (w, x, y, z) rotating +z onto unit vector d."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, d))
    if c > 1 - 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    ax = np.cross(z, d)
    ax /= np.linalg.norm(ax)
    h = math.acos(max(-1.0, min(1.0, c))) / 2
    return (math.cos(h), *(ax * math.sin(h)))


def _place(rng, n, sample, ok, what: str, hint: str, max_misses=3000):
    """Dart throwing: draw candidates from ``sample()`` until ``n`` pass ``ok(p, accepted)``;
    give up after ``max_misses`` rejections in a row (the area is full)."""
    acc = []
    misses = 0
    while len(acc) < n:
        if misses > max_misses:
            raise ValueError(f"{what}: could place only {len(acc)} of {n}; {hint}")
        p = sample()
        if ok(p, acc):
            acc.append(p)
            misses = 0
        else:
            misses += 1
    return acc


def make_layout(spec, path, rng: np.random.Generator, rng_content: np.random.Generator | None = None) -> Layout:
    """Place the trees and everything else of a scene.

    Parameters
    ----------
    spec : scenes.SceneSpec
    path : sim._traverse.Path2D
        Trunks keep ``trees.clear_path_m`` from it; undergrowth and distractors keep 0.8 m.
    rng : numpy.random.Generator
    rng_content : numpy.random.Generator, optional
        The stream of the optional content (near-path trees, low branches, ground cover); needed only
        when the spec asks for some. ``rng`` draws exactly what it drew without them until the
        near-path trees' own shapes, so scenes without them keep their layout.

    Notes
    -----
    1. Trunk positions: ``uniform`` (independent, only non-overlapping), ``poisson`` (Poisson-disc by
       dart throwing with ``min_spacing_m``) or ``rows`` (two street rows at y = +-row_offset_m,
       evenly spaced along x with 0.3 m jitter); all keep ``clear_path_m`` from the path.
    2. Per tree: radius, height, taper uniform in their ranges; lean = max_lean_deg * sqrt(U) (so
       quasi-vertical trunks dominate), azimuth uniform; species by weight; a bark tint and variant.
    3. Crowns: 4-6 ellipsoids around the top of the trunk axis; branches: capsules from the trunk
       below the crown, up and out into it.
    4. Distractors, bushes and rocks as configured (see ``DistractorsSpec``, ``UndergrowthSpec``);
       ``near_trunk_fraction`` of the bushes and rocks sit against a trunk on its path side.
    5. Optional content, from ``rng_content``: ``trees.near_path_count`` trees beside the path (a
       point of the path, a side, a gap ``near_path_m`` from the path to the trunk's surface; they
       follow the other trees' ids and shapes), ``canopy.low_branches`` branches and fork arms per
       tree (:func:`_low_branches`) and tufts of blades around ``cover.foot_fraction`` of the trunk
       feet (:func:`_tufts`).
    """
    tr = spec.trees
    ax, ay = spec.area.size_m[0] / 2.0, spec.area.size_m[1] / 2.0
    lay = Layout()

    def path_ok(p, margin):
        return path.distance_to(p[:2])[0] >= margin

    # ---------------------------------------------------------------- trunk positions and radii
    species_names = list(tr.species)
    w = np.array([tr.species[s] for s in species_names], float)
    w /= w.sum()
    n = tr.count
    if tr.placement == "rows":
        xs = np.linspace(-ax + 1.0, ax - 1.0, max(n, 1))
        cands = [(x + rng.uniform(-0.3, 0.3), (1 if i % 2 else -1) * tr.row_offset_m + rng.uniform(-0.2, 0.2))
                 for i, x in enumerate(xs[:n])]
        radii = rng.uniform(*tr.radius_m, n)
        pos = []
        for (x, y), r in zip(cands, radii):
            if path.distance_to([x, y])[0] < tr.clear_path_m:
                raise ValueError(f"{spec.source}: trees.row_offset_m: a row at {tr.row_offset_m} m comes "
                                 f"closer than trees.clear_path_m = {tr.clear_path_m} m to the path; "
                                 f"widen the rows or narrow traversal.size_m")
            pos.append((x, y, r))
    else:
        spacing = tr.min_spacing_m if tr.placement == "poisson" else 0.0

        def sample():
            return (rng.uniform(-ax, ax), rng.uniform(-ay, ay), rng.uniform(*tr.radius_m))

        def ok(p, acc):
            if acc:
                q = np.asarray(acc)
                dd = np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])
                if np.any(dd < np.maximum(spacing, p[2] + q[:, 2] + 0.3)):
                    return False
            return path_ok(p, tr.clear_path_m + p[2])

        pos = _place(rng, n, sample, ok, f"{spec.source}: trees.count",
                     f"lower trees.count or trees.min_spacing_m, or enlarge area.size_m "
                     f"(min_spacing_m = {tr.min_spacing_m}, area {spec.area.size_m[0]} x {spec.area.size_m[1]} m)")

    if tr.near_path_count:
        pos = list(pos) + _near_path(spec, path, pos, _need(rng_content, "trees.near_path_count"))
    cp = spec.canopy
    for i, (x, y, r) in enumerate(pos):
        h = rng.uniform(*tr.height_m)
        lean = tr.max_lean_deg * math.sqrt(rng.uniform())
        az = rng.uniform(0.0, 360.0)
        sp = species_names[int(rng.choice(len(species_names), p=w))]
        t = Tree(i, float(x), float(y), float(r), float(h), float(lean), float(az), "tree", sp,
                 float(rng.uniform(*tr.taper)))
        lay.trees.append(t)
        lay.tints[i] = tuple(np.clip(rng.uniform(0.82, 1.0) + rng.uniform(-0.05, 0.05, 3), 0.6, 1.0))
        lay.variants[i] = int(rng.integers(0, 2))
        if cp.enabled:
            top = t.axis_point(h)[0]
            R = rng.uniform(*cp.radius_m)
            zb = rng.uniform(*cp.start_fraction) * h
            Rz = max(0.7 * R, (h - zb) / 2.0 + 0.6)
            centre = top + np.array([0.0, 0.0, zb + Rz - h])
            for _ in range(int(rng.integers(4, 7))):
                off = rng.normal(0, 1, 3) * np.array([0.35 * R, 0.35 * R, 0.25 * Rz])
                s = rng.uniform(0.55, 0.8)
                lay.blobs.append(Blob("crown", tuple(centre + off), (R * s, R * s, Rz * s), owner=i,
                                      material=int(rng.integers(0, 3))))
            nb = int(round(rng.uniform(*cp.branches)))
            for _ in range(nb):
                z0 = rng.uniform(0.75, 1.0) * zb
                a0 = rng.uniform(0, 2 * math.pi)
                L = rng.uniform(0.5, 0.9) * R
                el = math.radians(rng.uniform(25, 55))
                d = np.array([math.cos(a0) * math.cos(el), math.sin(a0) * math.cos(el), math.sin(el)])
                p0 = t.axis_point(z0)[0]
                rb = max(0.02, 0.35 * float(t.radius_at(z0)))
                mid = p0 + d * L / 2
                lay.blobs.append(Blob("branch", tuple(mid), (rb, L / 2), owner=i, quat=_quat_z_to(d)))

    # ---------------------------------------------------------------- distractors
    ds = spec.distractors
    next_id = len(lay.trees)
    occupied = [(t.x, t.y, t.radius) for t in lay.trees]

    def free_spot(r, street: bool):
        def sample():
            if street:
                side = 1 if rng.uniform() < 0.5 else -1
                return (rng.uniform(-ax + 1, ax - 1), side * (tr.row_offset_m + rng.uniform(-0.6, 0.6)), r)
            return (rng.uniform(-ax, ax), rng.uniform(-ay, ay), r)

        def ok(p, acc):
            if not path_ok(p, 0.8 + p[2]):
                return False
            return all(math.hypot(p[0] - q[0], p[1] - q[1]) >= p[2] + q[2] + 0.8 for q in occupied + acc)

        p = _place(rng, 1, sample, ok, f"{spec.source}: distractors",
                   "too crowded: lower the distractor counts or enlarge area.size_m")[0]
        occupied.append(p)
        return p

    street = ds.placement == "street"
    for kind, count, rr in (("lamp_post", ds.lamp_posts, (0.06, 0.09)), ("sign_pole", ds.sign_poles, (0.03, 0.045)),
                            ("bin", ds.bins, (0.25, 0.35))):
        for _ in range(count):
            r = float(rng.uniform(*rr))
            x, y, _ = free_spot(r, street)
            h = {"lamp_post": rng.uniform(4.5, 6.0), "sign_pole": rng.uniform(2.2, 3.0),
                 "bin": rng.uniform(0.8, 1.1)}[kind]
            lay.distractors.append(Tree(next_id, float(x), float(y), r, float(h), 0.0, float(rng.uniform(0, 360)), kind))
            next_id += 1
    if ds.building_fronts:
        if street:
            sides = [(-1) ** k for k in range(ds.building_fronts)]
            per_side = {1: sum(1 for s in sides if s == 1), -1: sum(1 for s in sides if s == -1)}
            for side, cnt in per_side.items():
                if cnt == 0:
                    continue
                widths = rng.uniform(5.0, 9.0, cnt)
                widths *= (2 * ax) / widths.sum() if widths.sum() > 2 * ax else 1.0
                x = -widths.sum() / 2
                for wdt in widths:
                    h = float(rng.uniform(6.0, 15.0))
                    face_az = -90.0 if side > 0 else 90.0
                    lay.distractors.append(Tree(next_id, float(x + wdt / 2), float(side * ds.building_setback_m),
                                                float(wdt / 2), h, 0.0, face_az, "building_front"))
                    next_id += 1
                    x += wdt
        else:
            for _ in range(ds.building_fronts):
                wdt = float(rng.uniform(5.0, 9.0))
                x, y, _ = free_spot(wdt / 2, False)
                face = math.degrees(math.atan2(-y, -x))
                lay.distractors.append(Tree(next_id, float(x), float(y), wdt / 2, float(rng.uniform(6, 15)),
                                            0.0, face, "building_front"))
                next_id += 1

    # ---------------------------------------------------------------- undergrowth
    ug = spec.undergrowth
    for kind, count, rr in (("bush", ug.bushes, ug.bush_radius_m), ("rock", ug.rocks, ug.rock_radius_m)):
        for _ in range(count):
            r = float(rng.uniform(*rr))
            placed = False
            if lay.trees and rng.uniform() < ug.near_trunk_fraction:
                for _try in range(20):
                    t = lay.trees[int(rng.integers(len(lay.trees)))]
                    # towards the nearest path point, so the blob sits between path and trunk
                    k = int(np.argmin(np.hypot(path.xy[:, 0] - t.x, path.xy[:, 1] - t.y)))
                    a = math.atan2(path.xy[k, 1] - t.y, path.xy[k, 0] - t.x) + rng.uniform(-0.7, 0.7)
                    dist = t.radius + 0.6 * r
                    x, y = t.x + dist * math.cos(a), t.y + dist * math.sin(a)
                    if path_ok((x, y), 0.8 + r):
                        placed = True
                        break
            if not placed:
                for _try in range(200):
                    x, y = rng.uniform(-ax, ax), rng.uniform(-ay, ay)
                    if path_ok((x, y), 0.8 + r) and all(math.hypot(x - t.x, y - t.y) > t.radius + r * 0.5
                                                        for t in lay.trees):
                        placed = True
                        break
            if not placed:
                continue
            if kind == "bush":
                for _ in range(int(rng.integers(2, 4))):
                    o = rng.normal(0, 0.3 * r, 2)
                    s = rng.uniform(0.6, 1.0) * r
                    hz = s * rng.uniform(0.7, 1.1)
                    lay.blobs.append(Blob("bush", (x + o[0], y + o[1], hz * 0.6), (s, s * rng.uniform(0.8, 1.2), hz),
                                          material=int(rng.integers(0, 3))))
            else:
                hz = r * rng.uniform(0.45, 0.8)
                lay.blobs.append(Blob("rock", (x, y, hz * 0.35), (r, r * rng.uniform(0.6, 1.0), hz),
                                      quat=_quat_z_to((rng.normal(0, .15), rng.normal(0, .15), 1.0)),
                                      material=int(rng.integers(0, 2))))
    if cp.low_branches[1] > 0:
        lay.blobs += _low_branches(spec, lay.trees, _need(rng_content, "canopy.low_branches"))
    if spec.cover.foot_fraction > 0:
        lay.blobs += _tufts(spec.cover, lay.trees, _need(rng_content, "cover.foot_fraction"))
    return lay


def _need(rng, key):
    if rng is None:
        raise ValueError(f"rng_content: expected a numpy Generator when {key} is not 0, got None")
    return rng


def _near_path(spec, path, pos, rng) -> list:
    """(x, y, radius) of the near-path trees: beside a random point of the path, on a random side,
    the trunk's surface a gap in ``trees.near_path_m`` from the path, apart from every other trunk."""
    tr = spec.trees
    d_path = np.gradient(path.xy, axis=0)

    def sample():
        k = int(rng.integers(len(path.xy)))
        t = d_path[k] / max(np.linalg.norm(d_path[k]), 1e-12)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        r = rng.uniform(*tr.radius_m)
        off = r + rng.uniform(*tr.near_path_m)
        return (path.xy[k, 0] - side * t[1] * off, path.xy[k, 1] + side * t[0] * off, r)

    def ok(p, acc):
        q = np.asarray(list(pos) + acc).reshape(-1, 3)
        if len(q) and np.any(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1]) < np.maximum(tr.min_spacing_m,
                                                                                p[2] + q[:, 2] + 0.3)):
            return False
        return path.distance_to(p[:2])[0] >= p[2] + tr.near_path_m[0] - 1e-9

    return _place(rng, tr.near_path_count, sample, ok, f"{spec.source}: trees.near_path_count",
                  "lower trees.near_path_count or trees.min_spacing_m, or lengthen the path")


def _low_branches(spec, trees, rng) -> list:
    """Branches below the crown: from a height in ``canopy.low_branch_height_m`` (below the trunk's
    top), out and up at 15-75 degrees, 0.4-1.6 m long, 0.3-0.7 of the trunk's radius there; the steep
    thick ones read as the arms of a fork."""
    cp = spec.canopy
    out = []
    for t in trees:
        for _ in range(int(round(rng.uniform(*cp.low_branches)))):
            z0 = min(rng.uniform(*cp.low_branch_height_m), 0.9 * t.height)
            a0 = rng.uniform(0, 2 * math.pi)
            el = math.radians(rng.uniform(15, 75))
            L = rng.uniform(0.4, 1.6)
            d = np.array([math.cos(a0) * math.cos(el), math.sin(a0) * math.cos(el), math.sin(el)])
            rb = max(0.015, rng.uniform(0.3, 0.7) * float(t.radius_at(z0)))
            mid = t.axis_point(z0)[0] + d * L / 2
            out.append(Blob("branch", tuple(mid), (rb, L / 2), owner=t.tree_id, quat=_quat_z_to(d)))
    return out


def _tufts(cover, trees, rng) -> list:
    """Blades (thin boxes) around the feet of ``cover.foot_fraction`` of the trees: ``cover.blades``
    per tuft, all around the trunk, standing up to ``cover.spread_m`` out from its surface, each of a
    height in ``cover.height_m``, 0.8-2 cm wide, tilted up to 30 degrees; ``material`` picks a colour of
    the ``cover.look`` palette (``sim._mjcf``)."""
    out = []
    for t in trees:
        if rng.uniform() >= cover.foot_fraction:
            continue
        h_tuft = rng.uniform(*cover.height_m)
        for _ in range(cover.blades):
            a = rng.uniform(0, 2 * math.pi)
            rr = t.radius + rng.uniform(-0.01, 1.0) * cover.spread_m
            h = h_tuft * rng.uniform(0.6, 1.0)
            tilt, tilt_az = math.radians(30.0) * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            d = np.array([math.sin(tilt) * math.cos(tilt_az), math.sin(tilt) * math.sin(tilt_az), math.cos(tilt)])
            foot = np.array([t.x + rr * math.cos(a), t.y + rr * math.sin(a), 0.0])
            half = (rng.uniform(0.004, 0.01), 0.0015, h / 2)
            yaw = rng.uniform(0, math.pi) / 2           # the blade's face turned about its own axis
            w0, x0, y0, z0 = _quat_z_to(d)
            cy, sy = math.cos(yaw), math.sin(yaw)
            q = (w0 * cy - z0 * sy, x0 * cy + y0 * sy, y0 * cy - x0 * sy, z0 * cy + w0 * sy)
            out.append(Blob("blade", tuple(foot + d * h / 2), half, owner=t.tree_id, quat=q,
                            material=int(rng.integers(0, 4))))
    return out
