"""The factor graph's whole-track search at the end of a run (slam.graph._track_search)."""

from dataclasses import replace

import numpy as np
import gtsam
from gtsam.symbol_shorthand import L, X

from slam import AssociationParams, SlamParams, World2DParams, simulate_world
from slam.datasets import run_world
from slam.graph._track_search import TrackSearchParams, track_search


def _two_trees_on_one_ray(seed=4):
    """A straight 30 m drive east in 150 steps; trees A (22, 2.6) and B (34, 4.1) lie within 0.5 degree of one
    ray from the start and separate as the robot passes, plus six trees to either side; 5 % misses, no false
    alarms."""
    trees = np.array([[22.0, 2.6], [34.0, 4.1], [8.0, -4.0], [14.0, 5.0], [18.0, -6.0], [27.0, -3.5],
                      [31.0, -7.0], [12.0, -2.5]])
    poses = np.column_stack([np.linspace(0.0, 30.0, 151), np.zeros(151), np.zeros(151)])
    p = World2DParams(n_trees=len(trees), fov_deg=90.0, max_range_m=40.0, p_miss=0.05, spurious_fraction=0.0)
    return simulate_world(seed, p, trees=trees, poses=poses)


def _true_ids(w):
    """Serial (the back end's running index of the detections) -> the tree it came from."""
    return [o.landmark_id for frame in w.frames for o in frame]


def _swap_tails(b, i, j, t):
    """Exchange the sightings of landmarks i and j from step t on, as a per-frame association does when two
    trees lie near one ray, and re-solve the batch graph from the current optimum."""
    si = [e for e in b._sightings[i] if e[0] < t] + [e for e in b._sightings[j] if e[0] >= t]
    sj = [e for e in b._sightings[j] if e[0] < t] + [e for e in b._sightings[i] if e[0] >= t]
    g = gtsam.NonlinearFactorGraph()
    old = b._batch_graph
    for n in range(old.size()):
        f = old.at(n)
        if f is not None and not (len(f.keys()) == 2 and f.keys()[1] in (L(i), L(j))):
            g.add(f)
    for lid, s in ((i, si), (j, sj)):
        for k, o, serial in s:
            g.add(b._obs_factor(k, lid, o))
            b.assignments[serial] = lid
    b._sightings[i], b._sightings[j] = si, sj
    b._batch_graph = g
    b._batch = gtsam.LevenbergMarquardtOptimizer(g, b._batch, gtsam.LevenbergMarquardtParams()).optimize()


def _crossed(b, ids):
    """Sightings of tree A on the landmark holding most of tree B's, and of B on A's."""
    def holder(tree):
        return max(b._sightings, key=lambda m: sum(ids[s] == tree for _, _, s in b._sightings[m]))
    a, c = holder(0), holder(1)
    return (sum(ids[s] == 1 for _, _, s in b._sightings[a]) + sum(ids[s] == 0 for _, _, s in b._sightings[c])), (a, c)


def test_track_search_undoes_a_swap_of_two_trees_on_one_ray():
    """The two trees' tracks swapped from step 60 on (their bearings 3 degrees apart there): the search puts
    the swapped sightings back on their own tree (no more crossed sightings than the pipeline's own, which
    mixes the first 25 steps, where the bearings are within 0.5 degree), and both landmarks end as close to
    the truth as the pipeline's own (within 0.1 m)."""
    w = _two_trees_on_one_ray()
    p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=w.params.max_range_m),
                                initial_pose=tuple(w.poses[0]))
    p = replace(p, end_of_run=replace(p.end_of_run, batch_landmark_rounds=0, merge_min_pairs=0))
    b = run_world(w, "gtsam", "auto", params=p)
    ids = _true_ids(w)
    own, (a, c) = _crossed(b, ids)
    assert a != c and own <= 20, f"trees A and B on landmarks {a}, {c} with {own} crossed sightings"
    err0 = {t: float(np.hypot(*(np.asarray(b._batch.atPoint2(L(m))) - w.trees[t]))) for t, m in ((0, a), (1, c))}
    _swap_tails(b, a, c, 60)
    swapped, _ = _crossed(b, ids)
    assert swapped >= own + 40, f"the swap crossed {swapped} sightings, the pipeline {own}"
    kept = track_search(b, gtsam.LevenbergMarquardtParams(), TrackSearchParams(trim_sigma=3.0))
    after, (a, c) = _crossed(b, ids)
    assert kept > 0 and after <= own, f"crossed sightings {own} -> swapped {swapped} -> {after}, expected <= {own}"
    for tree, lid in ((0, a), (1, c)):
        err = float(np.hypot(*(np.asarray(b._batch.atPoint2(L(lid))) - w.trees[tree])))
        assert err <= err0[tree] + 0.1, \
            f"tree {tree}: landmark {lid} {err:.2f} m from the truth, expected <= {err0[tree] + 0.1:.2f} m (the pipeline's own + 0.1)"
    assert b._batch.exists(X(b.step))
