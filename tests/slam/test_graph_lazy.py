"""Lazy re-association in the gtsam back end (AssociationParams.lazy_window_steps, session 5)."""

import math

import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from slam import AssociationParams, Observation, SlamParams, simulate_world, World2DParams
from slam._association import Associator, predict_observation
from slam._world2d import run_world

SB = math.radians(0.5)


def _mapped(xy, P=np.eye(2) * 0.01):
    return (np.asarray(xy, dtype=float), P, np.zeros((3, 2)))


def _bearing(pose, xy, offset_rad=0.0):
    return Observation(float(predict_observation(pose, np.asarray(xy, dtype=float))[0][0]) + offset_rad, SB)


def test_gnn_gives_each_observation_the_nearest_landmark_inside_its_gate_one_to_one():
    """Two trees 10 degrees apart: a bearing on each gets its own; a second bearing 0.3 sigma from tree 0
    competes with the first (0.1 sigma off) and loses; a bearing 20 degrees off is inside no gate."""
    a = Associator(AssociationParams(mode="auto"))
    pose = np.zeros(3)
    lms = {4: _mapped([10.0, 0.0]), 7: _mapped([10.0, 10.0 * math.tan(math.radians(10.0))])}
    obs = [_bearing(pose, [10.0, 0.0], 0.1 * SB), _bearing(pose, lms[7][0]), _bearing(pose, [10.0, 0.0], 0.3 * SB),
           _bearing(pose, [10.0, 0.0], math.radians(20.0))]
    got = a.gnn(pose, np.eye(3) * 1e-8, lms, obs)
    assert got == [4, 7, None, None], f"gnn: got {got}, expected [4, 7, None, None]"
    assert a.gnn(pose, np.eye(3) * 1e-8, {}, obs) == [None] * 4


def test_remove_ray_takes_a_sighting_out_of_its_candidate_track():
    a = Associator(AssociationParams(mode="auto"))
    tree = np.array([8.0, 2.5])
    a.associate(0, np.zeros(3), np.zeros((3, 3)), {}, [_bearing(np.zeros(3), tree)], serials=[11])
    p1 = np.array([0.3, 0.0, 0.0])
    a.associate(1, p1, np.zeros((3, 3)), {}, [_bearing(p1, tree)], serials=[12])
    assert a.n_candidates == 1
    assert a.remove_ray(12) and not a.remove_ray(12), "the second removal of serial 12 should find nothing"
    c = next(iter(a._candidates.values()))
    assert [r.serial for r in c.rays] == [11] and c.xy is None, (c.rays, c.xy)
    assert a.remove_ray(11) and a.n_candidates == 0


def test_lazy_window_must_be_a_non_negative_integer():
    with pytest.raises(ValueError, match="lazy_window_steps: expected an integer >= 0"):
        AssociationParams(lazy_window_steps=-1)
    with pytest.raises(ValueError, match="lazy_window_steps: expected an integer >= 0"):
        AssociationParams(lazy_window_steps=2.5)


def test_lazy_reassociation_swaps_factors_in_isam2_and_keeps_the_books():
    """Small world with 30 % false alarms and misses: the lazy pass moves some sightings; every sighting the
    back end lists has its factor in iSAM2 on (X(k), L(j)), every removed factor is gone from iSAM2, and the
    run still ends below dead reckoning (0.61 against 0.93 m; without the lazy pass 0.51 m)."""
    w = simulate_world(3, World2DParams(n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0,
                                        max_range_m=15.0, min_separation_m=3.0, p_miss=0.1, spurious_fraction=0.3,
                                        odometry_translation_fraction=0.03, odometry_rotation_deg_per_m=2.0))
    p = SlamParams(association=AssociationParams(mode="auto", max_range_m=15.0, lazy_window_steps=5),
                   initial_pose=tuple(w.poses[0]))
    b = run_world(w, "gtsam", "auto", params=p, finalize=False)
    assert b.reassigned > 0, "expected the lazy pass to move at least one sighting on this world"
    graph = b.graph()
    listed = set()
    for lid, sightings in b._sightings.items():
        for k, _, serial in sightings:
            listed.add(serial)
            assert b.assignments[serial] == lid
            for idx in b._factor_idx[serial]:
                f = graph.at(idx)
                assert f is not None and tuple(f.keys())[:2] == (X(k), L(lid)), \
                    f"serial {serial}: factor {idx} is {f}, expected one on X({k}), L({lid})"
    removed = set(b._factor_idx) - listed
    assert not removed, f"factor indices kept for sightings no landmark lists: {sorted(removed)[:5]}"
    n_null = sum(graph.at(i) is None for i in range(graph.size()))
    assert n_null >= 1, "expected removed factors (null slots) in iSAM2's graph"
    b.finalize()
    from slam import ate_rmse, dead_reckoning
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    assert ate < odo, f"ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"
