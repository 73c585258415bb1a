"""Ranged sightings whose range is an outlier while their bearing is right (a trunk's base found up the trunk):
``GateParams.range_outlier``."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam.association import Associator, GateParams, predict_observation
from slam._types import compose

SB = math.radians(0.3)          # bearing sigma, rad
F_H = 400.0 * 1.0               # focal length (px) x camera height (m): a base v px below the horizon is at F_H / v


def _up_the_trunk(r, px=30.0):
    """Flat-ground range of a base found ``px`` pixels above the true foot of a tree at range ``r`` (None when
    it is at or above the horizon)."""
    v = F_H / r - px
    return F_H / v if v > 1.0 else None


def _drive(mode, seed=0, n_steps=120, false_alarms=0.0):
    """gtsam with ``SlamParams.closed_loop()`` driving along x past four trees; tree 0's base is found 30 px
    up its trunk in a third of its sightings (5 frames running in every 15) (its flat-ground range metres too long); ``false_alarms`` per frame
    (Poisson) at random bearings and ranges. Returns the back end and the trees."""
    rng = np.random.default_rng(seed)
    trees = np.array([[12.0, 2.0], [18.0, -3.0], [25.0, 3.5], [31.0, -2.5]])
    u = np.array([0.2, 0.0, 0.0])
    p = SlamParams.closed_loop()
    a = p.association
    p = replace(p, association=replace(a, max_range_m=15.0, gates=replace(a.gates, range_outlier=mode)))
    be = make_backend("gtsam", p)
    pose = np.zeros(3)
    seen = 0
    for k in range(n_steps + 1):
        if k:
            pose = compose(pose, u)
            be.predict(u + rng.normal(0, [0.004, 0.004, 0.002]), np.diag([0.004, 0.004, 0.002]) ** 2)
        obs = []
        for j, t in enumerate(trees):
            z, _, _ = predict_observation(pose, t, with_range=True)
            b, r = float(z[0]), float(z[1])
            if abs(b) > math.radians(45) or not 1.0 < r < 15.0:
                continue
            if j == 0:
                seen += 1
                if (seen // 5) % 3 == 2:           # 5 frames in every 15: a third, in runs
                    r = _up_the_trunk(r)
            if r is None:
                continue
            r_obs = r + rng.normal(0, 0.02 * r)
            obs.append(Observation(b + rng.normal(0, SB), SB, r_obs, 0.1 * r_obs))
        for _ in range(rng.poisson(false_alarms)):
            r = rng.uniform(2.0, 15.0)
            obs.append(Observation(rng.uniform(-0.7, 0.7), SB, r, 0.1 * r))
        be.update(obs)
    be.finalize()
    return be, trees


def _landmarks_near(be, xy, radius=2.0):
    est = be.estimate()
    return [lid for lid, (lxy, _) in est.landmarks.items() if np.hypot(*(np.asarray(lxy) - xy)) < radius]


def test_a_tree_whose_base_is_up_the_trunk_in_a_third_of_its_sightings_stays_one_landmark():
    """With ``range_outlier="bearing"`` the displaced sightings join tree 0 bearing-only: one landmark within
    0.3 m of it and none that is not a tree; with "new" they start candidate tracks of their own, and the
    map holds more landmarks than trees."""
    got = {}
    for mode in ("new", "bearing"):
        be, trees = _drive(mode)
        est = be.estimate()
        near = [float(np.min(np.hypot(*(trees - np.asarray(lxy)).T))) for lxy, _ in est.landmarks.values()]
        got[mode] = (len(est.landmarks), sum(d > 1.0 for d in near))
        if mode == "bearing":
            own = _landmarks_near(be, trees[0])
            err = float(np.hypot(*(np.asarray(est.landmarks[own[0]][0]) - trees[0]))) if own else float("nan")
            assert len(own) == 1 and err < 0.3, f"landmarks near tree 0: {own}, error {err:.3f} m; expected one < 0.3 m"
            assert got[mode] == (4, 0), f"bearing: (landmarks, spurious) {got[mode]}, expected (4, 0)"
    print(got)
    assert got["new"][0] > 4, f"new: (landmarks, spurious) {got['new']}, expected more landmarks than the 4 trees"


def test_false_alarms_stay_out_of_the_map_with_bearing_only_pairing():
    """0.5 false alarms per frame at random bearings and ranges: none becomes a landmark, each tree is one."""
    be, trees = _drive("bearing", seed=1, false_alarms=0.5)
    est = be.estimate()
    near = [float(np.min(np.hypot(*(trees - np.asarray(lxy)).T))) for lxy, _ in est.landmarks.values()]
    assert len(near) == 4 and max(near) < 0.5, f"landmark distances to the nearest tree {np.round(near, 2)}, " \
                                               f"expected 4 landmarks within 0.5 m"


def test_bearing_only_pairing_drops_the_range_only_where_the_ranged_gate_failed():
    """A mapped tree at 10 m: a sighting on its bearing at 16 m is paired bearing-only ("bearing"), set aside
    ("aside") or left for a candidate track ("new"); one at the right range keeps its range."""
    mapped = {0: (np.array([10.0, 0.0]), np.eye(2) * 0.01, np.zeros((3, 2)))}
    far, right = Observation(0.0, SB, 16.0, 1.0), Observation(0.0, SB, 10.1, 1.0)
    for mode, matches, pending in (("new", [], [0]), ("aside", [], []), ("bearing", [(0, 0)], [])):
        a = Associator(AssociationParams(gates=GateParams(range_outlier=mode)))
        res = a.associate(0, np.zeros(3), np.eye(3) * 1e-6, mapped, [far])
        assert (res.matches, res.pending) == (matches, pending), (mode, res.matches, res.pending)
        if mode == "bearing":
            assert not res.observation(0, [far]).has_range and res.bearing_only == {0}, res.bearing_only
        res = a.associate(1, np.zeros(3), np.eye(3) * 1e-6, mapped, [right])
        assert res.matches == [(0, 0)] and res.observation(0, [right]).has_range, (mode, res.matches)


def test_unknown_range_outlier_mode_is_refused():
    with pytest.raises(ValueError, match="GateParams.range_outlier: expected one of"):
        GateParams(range_outlier="drop")
