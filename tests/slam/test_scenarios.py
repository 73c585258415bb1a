"""Small 2-D worlds for what the back ends must get right with their own association.

Each scenario runs both back ends through the pipeline's own association (``mode="auto"``) and asserts the
number of landmarks (one per tree that can be mapped, nothing else), each landmark's distance to its tree,
that no landmark holds the sightings of two trees, and the trajectory error (ATE anchored at the first pose).

The worlds are :func:`slam.simulate_world` runs on hand-placed trees and paths (its misses, false alarms and
odometry noise, fixed seeds). Ranged scenarios turn each sighting into a pixel of the simulator's camera
(640 x 480, 50 degrees vertical field of view, so 64 degrees horizontal, 1.0 m above the ground, pitched down
5 degrees), add the closed loop's 2 px of noise and make the observation as the closed loop does
(:func:`slam.observations_from_pixels`: the flat-ground range of the base pixel, sigma 10 % of the range),
with the closed loop's back-end settings (:meth:`slam.SlamParams.closed_loop`).
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from sim import PinholeCamera
from slam import (AssociationParams, ObservationParams, SlamParams, World2DParams, ate_rmse, dead_reckoning,
                  make_backend, map_metrics, observations_from_pixels, simulate_world)
from slam._metrics import anchor_to_first
from slam.datasets import World2D

CAMERA = PinholeCamera.from_fovy(640, 480, 50.0, height_m=1.0, pitch_rad=math.radians(5.0))
HFOV_DEG = math.degrees(2 * math.atan(CAMERA.cx / CAMERA.fx))        # 63.7 degrees
PIXELS = ObservationParams(pixel_sigma_px=2.0, use_range=True)       # the closed loop's observations


def _straight(start, end, step_m=0.2):
    """Poses along the straight line ``start`` -> ``end`` (x, y), heading along it, ``step_m`` apart."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    n = int(round(np.hypot(*(end - start)) / step_m))
    xy = start + np.linspace(0.0, 1.0, n + 1)[:, None] * (end - start)
    return np.column_stack([xy, np.full(n + 1, math.atan2(*(end - start)[::-1]))])


def _world(seed, trees, poses, **kw):
    """:func:`slam.simulate_world` on these trees and poses, the camera's field of view, 25 m range."""
    base = dict(fov_deg=HFOV_DEG, max_range_m=25.0, p_miss=0.1, spurious_fraction=0.0)
    base.update(kw)
    return simulate_world(seed, World2DParams(**base), trees=np.asarray(trees, float), poses=poses)


def _ranged(w, seed, lifted=None, radii=None):
    """World ``w`` seen through :data:`CAMERA`: each sighting's base pixel with 2 px noise becomes a bearing
    and a flat-ground range (:func:`slam.observations_from_pixels`); a false alarm is a pixel drawn uniformly
    below the horizon, no farther than the world's range.

    ``lifted``: {tree index: (fraction, dv px)}, that fraction of the tree's sightings (drawn) has its base
    ``dv`` pixels up the trunk (v - dv).
    ``radii``: each tree's trunk radius, metres: a sighting then carries the trunk's width at its base, the
    image of its diameter across the line of sight (the same up the trunk: a cylinder) times a factor
    exp(N(0, 0.2)), drawn apart from the pixel noise; a false alarm's width is drawn uniformly in 4-40 px.
    """
    rng = np.random.default_rng(seed)
    wrng = np.random.default_rng(seed + 1000)
    lifted = lifted or {}
    frames = []
    for pose, frame in zip(w.poses, w.frames):
        uv, ids, widths = [], [], []
        c, s = math.cos(pose[2]), math.sin(pose[2])
        for o in frame:
            if o.landmark_id is None:
                v_far = CAMERA.project_robot(np.array([[w.params.max_range_m, 0.0, 0.0]]))[0][0, 1]
                uv.append([rng.uniform(0, CAMERA.width - 1), rng.uniform(v_far, CAMERA.height - 1)])
                ids.append(None)
                widths.append(wrng.uniform(4.0, 40.0))
                continue
            d = w.trees[o.landmark_id] - pose[:2]
            p_r = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], 0.0])
            p, _ = CAMERA.project_robot(p_r[None, :])
            q = p[0] + rng.normal(0.0, PIXELS.pixel_sigma_px, 2)
            frac, dv = lifted.get(o.landmark_id, (0.0, 0.0))
            if rng.random() < frac:
                q[1] -= dv
            uv.append(q)
            ids.append(o.landmark_id)
            if radii is not None:
                side = radii[o.landmark_id] * np.array([-p_r[1], p_r[0], 0.0]) / np.hypot(p_r[0], p_r[1])
                e, _ = CAMERA.project_robot(np.array([p_r - side, p_r + side]))
                widths.append(abs(e[0, 0] - e[1, 0]) * math.exp(wrng.normal(0.0, 0.2)))
        frames.append(observations_from_pixels(np.array(uv).reshape(-1, 2), CAMERA, PIXELS, landmark_ids=ids,
                                               widths_px=widths if radii is not None else None))
    return World2D(w.trees, w.poses, w.odometry, w.true_odometry, frames, w.params)


def _params(w, ranged):
    """The closed loop's back-end settings (ranged) or the bearing-only preset, own association."""
    ap = AssociationParams(mode="auto", max_range_m=w.params.max_range_m)
    if ranged:
        p = SlamParams.closed_loop()
        return replace(p, association=replace(p.association, mode="auto", max_range_m=w.params.max_range_m),
                       stream=replace(p.stream, initial_pose=tuple(w.poses[0])))
    return SlamParams.bearing_only(ap, initial_pose=tuple(w.poses[0]))


def _ambiguous(w, k, o, sigmas=3.0):
    """True when another tree lies within ``sigmas`` bearing sigmas of sighting ``o``'s tree from true pose k
    (and, for a ranged sighting, within ``sigmas`` range sigmas too): no association can tell them apart."""
    d = w.trees - w.poses[k, :2]
    b = np.arctan2(d[:, 1], d[:, 0]) - w.poses[k, 2]
    db = np.abs(np.arctan2(np.sin(b - b[o.landmark_id]), np.cos(b - b[o.landmark_id])))
    near = db <= sigmas * o.sigma_bearing
    if o.has_range:
        r = np.hypot(d[:, 0], d[:, 1])
        near &= np.abs(r - r[o.landmark_id]) <= sigmas * o.sigma_range
    near[o.landmark_id] = False
    return bool(np.any(near))


def _run(name, w, ranged):
    """Stream world ``w`` (ids hidden, false alarms kept) through back end ``name``; returns the back end and
    the true tree of each observation serial (None: a false alarm, or a sighting :func:`_ambiguous` with
    another tree's)."""
    b = make_backend(name, _params(w, ranged))
    tree_of = []
    for k in range(len(w.poses)):
        if k:
            b.predict(w.odometry[k - 1])
        tree_of += [None if o.landmark_id is None or _ambiguous(w, k, o) else o.landmark_id for o in w.frames[k]]
        b.update(w.observations(k, known=False))
    b.finalize()
    return b, tree_of


def _check(name, b, tree_of, w, must, tol_m, max_ate_m, may=()):
    """Assert: one landmark within ``tol_m`` of each tree of ``must`` (indices into ``w.trees``, after the
    first-pose anchoring), at most one near each tree of ``may``, no other landmark; no landmark holds
    unambiguous sightings of two trees; ATE <= ``max_ate_m`` and below dead reckoning's.
    Returns (ATE, dead reckoning's ATE)."""
    est = b.estimate()
    ids = list(est.landmarks)
    xy = np.array([est.landmarks[i][0] for i in ids]).reshape(-1, 2)
    allowed = list(must) + list(may)
    mm = map_metrics(xy, w.trees[allowed], anchor_to_first(est.poses, w.poses), radius_m=tol_m)
    got = {allowed[t] for t in mm["match"].values()}
    ate = ate_rmse(est.poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    trees = {}
    for serial, lid in b.assignments.items():
        if lid in est.landmarks and tree_of[serial] is not None:
            trees.setdefault(lid, set()).add(tree_of[serial])
    print(f"{name}: {len(ids)} landmarks, trees mapped within {tol_m} m {sorted(got)}, required {sorted(must)}, "
          f"allowed {sorted(may)}; ATE {ate:.3f} m (odometry {odo:.3f} m); trees per landmark {trees}")
    assert len(ids) == len(mm["match"]), \
        f"{name}: {len(ids) - len(mm['match'])} landmarks farther than {tol_m} m from any tree, expected 0: {xy}"
    assert set(must) <= got, f"{name}: trees {sorted(set(must) - got)} without a landmark within {tol_m} m"
    mixed = {lid: t for lid, t in trees.items() if len(t) > 1}
    assert not mixed, f"{name}: landmarks holding sightings of several trees {mixed}, expected none"
    assert ate <= max_ate_m, f"{name}: ATE {ate:.3f} m, expected <= {max_ate_m} m"
    assert ate < odo, f"{name}: ATE {ate:.3f} m, expected below dead reckoning's {odo:.3f} m"
    return ate, odo


def _seen(w, min_frames=1):
    """Indices of the trees sighted in at least ``min_frames`` frames of world ``w``."""
    n = np.zeros(len(w.trees), int)
    for f in w.frames:
        for o in f:
            if o.landmark_id is not None:
                n[o.landmark_id] += 1
    return [int(j) for j in np.flatnonzero(n >= min_frames)]


SIDE = [[8.0, -4.0], [19.0, -5.0], [12.0, 5.0], [28.0, -2.0]]     # trees beside a straight drive along +x
NAMES = ["ekf", "gtsam"]


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_two_trees_whose_bearings_cross(name, seed):
    """Ranged. Two trees at (15, 2) and (25, 6): from the start of a straight 14 m drive along +x the far one
    is seen left of the near one (13.5 against 7.6 degrees); at x = 10 m they lie on one ray, and from there on
    the near one is left (at x = 12 m: 33.7 against 24.8 degrees). Two landmarks, each within 0.5 m of its
    tree and with its own tree's sightings only (those within 3 sigmas of the other's bearing and range are
    not counted), the side trees mapped too, ATE <= 0.15 m."""
    trees = np.array([[15.0, 2.0], [25.0, 6.0]] + SIDE)
    w = _ranged(_world(seed, trees, _straight((0.0, 0.0), (14.0, 0.0))), seed)
    b, tree_of = _run(name, w, ranged=True)
    _check(name, b, tree_of, w, must=_seen(w, 10), may=_seen(w), tol_m=0.5, max_ate_m=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_driving_head_on_at_a_tree_with_another_behind_it(name, seed):
    """Ranged (driving straight at a tree gives its bearing no parallax: only its range places it). The robot
    drives 15 m along +x at a tree at (20, 0); another at (26, 0.6) lies 1.3 degrees off the same ray at the
    start, 3.4 degrees at the end, 6 m behind (its range sigma at the start: about 3 m). Both mapped, each
    within 0.5 m, neither with the other's sightings; ATE <= 0.15 m."""
    trees = np.array([[20.0, 0.0], [26.0, 0.6], [8.0, -4.0], [12.0, 4.0], [17.0, -4.5]])
    w = _ranged(_world(seed, trees, _straight((0.0, 0.0), (15.0, 0.0))), seed)
    b, tree_of = _run(name, w, ranged=True)
    _check(name, b, tree_of, w, must=[0, 1, 2, 3, 4], tol_m=0.5, max_ate_m=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_a_tree_seen_in_three_frames_only(name, seed):
    """Ranged. A tree at (22, 3) is detected in frames 20-22 only (no misses elsewhere): three sightings cannot
    be told from a false alarm that repeated (``PruneParams.min_observations`` is 4), so it must not be in the
    map, and its sightings must not have been given to a neighbour's landmark; the other four trees are mapped
    within 0.5 m, ATE <= 0.15 m."""
    trees = np.array([[15.0, 2.0], [8.0, -4.0], [19.0, -5.0], [12.0, 5.0], [22.0, 3.0]])
    w = _world(seed, trees, _straight((0.0, 0.0), (14.0, 0.0)), p_miss=0.0)
    w.frames = [[o for o in f if o.landmark_id != 4 or 20 <= k < 23] for k, f in enumerate(w.frames)]
    assert _seen(w) == [0, 1, 2, 3, 4] and _seen(w, 4) == [0, 1, 2, 3], _seen(w, 4)
    w = _ranged(w, seed)
    b, tree_of = _run(name, w, ranged=True)
    _check(name, b, tree_of, w, must=[0, 1, 2, 3], tol_m=0.5, max_ate_m=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_twenty_percent_false_alarms_never_become_landmarks(name, seed):
    """Ranged. The drive past six trees with false alarms ~ Poisson(0.2 x true detections) per frame, each a
    pixel drawn uniformly below the horizon (a detection on the ground, with its flat-ground range): no landmark
    farther than 0.5 m from a tree, every tree seen in 10 frames or more mapped, ATE <= 0.15 m."""
    trees = np.array([[15.0, 2.0], [25.0, 6.0]] + SIDE)
    w = _world(seed, trees, _straight((0.0, 0.0), (16.0, 0.0)), spurious_fraction=0.2)
    n_false = sum(o.landmark_id is None for f in w.frames for o in f)
    n_true = sum(o.landmark_id is not None for f in w.frames for o in f)
    assert 0.15 < n_false / n_true < 0.25, (n_false, n_true)
    w = _ranged(w, seed)
    b, tree_of = _run(name, w, ranged=True)
    _check(name, b, tree_of, w, must=_seen(w, 10), may=_seen(w), tol_m=0.5, max_ate_m=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", NAMES)
def test_a_tree_whose_bases_sit_30_px_up_the_trunk_in_a_third_of_its_sightings(name, seed):
    """Ranged, with each sighting's width at its base (trunk radii 0.15-0.35 m, widths off by a factor
    exp(N(0, 0.2))). A tree at (18, 1.5), radius 0.3 m, has its base found 30 px up the trunk in a third of
    its sightings over a 15 m drive along +x: their flat-ground ranges read metres too long (at 10 m 15.6 m,
    at 16 m 39 m or above the horizon) while their width stays the trunk's, which the closed loop's preset
    (its width gate, ``GateParams.width_ratio``) pairs with the tree. One landmark within 0.5 m of it
    and none other within 3 m, every landmark within 1 m of a tree (so none behind it; the side trees seen
    10 times or more mapped), ATE <= 0.15 m."""
    trees = np.array([[18.0, 1.5]] + SIDE)
    radii = [0.3, 0.15, 0.25, 0.35, 0.2]
    w = _ranged(_world(seed, trees, _straight((0.0, 0.0), (15.0, 0.0))), seed, lifted={0: (1 / 3, 30.0)},
                radii=radii)
    n_lifted = sum(o.landmark_id == 0 and (not o.has_range or o.range > 1.3 * np.hypot(*(trees[0] - w.poses[k, :2])))
                   for k, f in enumerate(w.frames) for o in f)      # too long, or beyond 30 m: bearing only
    n_seen = sum(o.landmark_id == 0 for f in w.frames for o in f)
    assert 0.2 < n_lifted / n_seen < 0.4, f"lifted sightings {n_lifted} of {n_seen}, expected a third"
    b, tree_of = _run(name, w, ranged=True)
    _check(name, b, tree_of, w, must=[0] + _seen(w, 10)[1:], may=_seen(w), tol_m=1.0, max_ate_m=0.15)
    est = b.estimate()
    xy = np.array([l[0] for l in est.landmarks.values()]).reshape(-1, 2)
    d = np.hypot(*(xy - trees[0]).T)          # the map frame starts at the first true pose
    print(f"{name}: distances to the lifted tree {np.round(np.sort(d), 2)}")
    assert np.sum(d < 3.0) == 1 and d.min() <= 0.5, \
        f"{name}: landmarks within 3 m of the lifted tree at {np.round(d[d < 3.0], 2)} m, expected one within 0.5 m"
