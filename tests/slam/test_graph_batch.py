"""gtsam: batch landmark creation from the unpaired detections and the loop closure by joint compatibility of
landmark pairs (EndOfRunParams.batch_landmark_rounds, merge_min_pairs)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import (AssociationParams, BatchLandmarkParams, EndOfRunParams, Observation, SlamParams, ate_rmse,
                  dead_reckoning)
from slam.graph._tracks import batch_tracks
from slam.association import landmark_pairs_jcbb
from slam.datasets import run_world

SB = math.radians(0.5)




def _line_poses(n=60):
    """A robot driving along +x at 0.3 m a step, heading 0."""
    return np.stack([0.3 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)


def _sightings(poses, trees, rng, p_miss=0.1, n_false=1):
    steps, obs, truth = [], [], []
    for k, (x, y, th) in enumerate(poses):
        for j, t in enumerate(trees):
            b = math.atan2(t[1] - y, t[0] - x) - th
            r = math.hypot(t[0] - x, t[1] - y)
            if abs(b) < math.radians(30) and r < 20 and rng.random() > p_miss:
                steps.append(k)
                obs.append(Observation(b + rng.normal(0, SB), SB))
                truth.append(j)
        for _ in range(n_false):
            steps.append(k)
            obs.append(Observation(rng.uniform(-math.radians(30), math.radians(30)), SB))
            truth.append(None)
    return steps, obs, truth


def test_batch_tracks_finds_each_tree_once_and_keeps_false_alarms_out():
    """Two trees ahead-left and ahead-right of a straight drive, 10 % misses, one false alarm a frame at a
    uniform bearing: two tracks, each of one tree's sightings (at most one per frame; a false alarm inside the
    gate of a frame where the tree was missed may join, at most 2), within 0.3 m of the tree; the false
    alarms alone give no track."""
    rng = np.random.default_rng(4)
    poses = _line_poses()
    trees = np.array([[22.0, 5.0], [24.0, -4.0]])
    steps, obs, truth = _sightings(poses, trees, rng)
    tracks = batch_tracks(poses, steps, obs, BatchLandmarkParams())
    assert len(tracks) == 2, [(t.xy, len(t.members)) for t in tracks]
    for t in tracks:
        ids = {truth[i] for i in t.members} - {None}
        n_fa = sum(truth[i] is None for i in t.members)
        assert len(ids) == 1 and n_fa <= 2, f"impure track: trees {sorted(ids)}, {n_fa} false alarms"
        j = ids.pop()
        err = float(np.hypot(*(t.xy - trees[j])))
        assert err < 0.3, f"tree {j}: {err:.3f} m from the truth (expected < 0.3)"
        assert len({steps[i] for i in t.members}) == len(t.members), "two sightings of one frame"
        assert len(t.members) >= 0.8 * truth.count(j), (len(t.members), truth.count(j))
    fa = [i for i, t in enumerate(truth) if t is None]
    none = batch_tracks(poses, [steps[i] for i in fa], [obs[i] for i in fa], BatchLandmarkParams())
    assert none == [], [(t.xy, len(t.members)) for t in none]


def test_batch_tracks_detection_fraction_refuses_sparse_alignments():
    """Five bearings at one point spread over 50 frames in which the point stays in view: a track without
    the detection-fraction test, none with it (5 of the ~40 frames with the point in view < 0.5)."""
    poses = _line_poses(60)
    tree = np.array([18.0, 3.0])
    steps = [0, 12, 24, 36, 48]
    obs = [Observation(math.atan2(tree[1] - poses[k, 1], tree[0] - poses[k, 0]), SB) for k in steps]
    got = batch_tracks(poses, steps, obs, BatchLandmarkParams(min_detection_fraction=0.0))
    assert len(got) == 1, got
    assert batch_tracks(poses, steps, obs, BatchLandmarkParams(min_detection_fraction=0.5)) == []


@pytest.mark.parametrize("kw", [dict(min_views=2), dict(min_parallax_deg=-1.0), dict(max_sigma_m=0.0),
                                dict(chi2_probability=1.0), dict(fov_deg=0.0), dict(min_detection_fraction=1.5),
                                dict(min_range_m=30.0)])
def test_bad_batch_landmark_params_raise(kw):
    with pytest.raises(ValueError, match=f"BatchLandmarkParams.*{next(iter(kw))}"):   # min_range_m: via max_range_m
        BatchLandmarkParams(**kw)


def test_batch_tracks_bad_input_raises():
    with pytest.raises(ValueError, match="poses"):
        batch_tracks(np.zeros((3, 2)), [0], [Observation(0.0, SB)])
    with pytest.raises(ValueError, match="steps"):
        batch_tracks(np.zeros((3, 3)), [5], [Observation(0.0, SB)])
    with pytest.raises(ValueError, match="observations"):
        batch_tracks(np.zeros((3, 3)), [0, 1], [Observation(0.0, SB)])


def _revisit_map(shift, sigma_shift=2.0, sigma_own=0.1):
    """Four old trees and the same four seen again (new ids 10..13) through a drift ``shift``: the new ones'
    covariance carries a shared shift of sigma ``sigma_shift`` (perfectly correlated between them), each
    landmark also has ``sigma_own`` of its own. A fifth old tree (4) sits 2.5 m from tree 0, so that the new
    tree 10 is individually compatible with both."""
    old = {0: np.array([0.0, 0.0]), 1: np.array([6.0, 1.0]), 2: np.array([3.0, 7.0]), 3: np.array([-4.0, 5.0]),
           4: np.array([2.5, 0.0])}
    new = {10 + j: old[j] + shift for j in range(4)}
    xy = {**old, **new}
    steps = {**{j: list(range(0, 41, 5)) for j in old}, **{j: list(range(300, 341, 5)) for j in new}}

    def block(a, b):
        c = np.zeros((2, 2))
        if a == b:
            c += sigma_own ** 2 * np.eye(2)
        if a >= 10 and b >= 10:
            c += sigma_shift ** 2 * np.eye(2)
        return c
    return xy, steps, block


def test_landmark_jcbb_closes_the_loop_on_the_right_pairs():
    """Four revisited trees shifted by a 2.2 m drift (inside the 2 m sigma of the shared shift): the joint
    test pairs each with its own old tree, although new tree 10 is individually compatible with old tree 4
    too."""
    xy, steps, block = _revisit_map(np.array([1.5, -1.6]))
    d = xy[10] - xy[4]
    S = block(4, 4) + block(10, 10)
    assert float(d @ np.linalg.solve(S, d)) < 9.21, "the test needs an individually compatible wrong pair"
    got = landmark_pairs_jcbb(xy, steps, block, gap_steps=50, min_pairs=3)
    assert sorted(got) == [(0, 10), (1, 11), (2, 12), (3, 13)], got


def test_landmark_jcbb_refuses_too_few_pairs_and_short_gaps():
    """With min_pairs above the number of revisited trees nothing is paired; with a gap longer than the time
    between the visits there are no candidates."""
    xy, steps, block = _revisit_map(np.array([0.5, 0.3]))
    assert landmark_pairs_jcbb(xy, steps, block, gap_steps=50, min_pairs=5) == []
    assert landmark_pairs_jcbb(xy, steps, block, gap_steps=400, min_pairs=1) == []


def test_landmark_jcbb_leaves_an_ambiguous_pair_out():
    """A new tree midway between two old ones (each pair alone and jointly compatible): the pairs every
    largest hypothesis agrees on are kept, the ambiguous one is not."""
    xy, steps, block = _revisit_map(np.array([0.0, 0.0]), sigma_shift=0.05, sigma_own=0.5)
    xy = dict(xy)
    xy[10] = np.array([1.25, 0.0])                 # midway between old 0 and old 4
    got = landmark_pairs_jcbb(xy, steps, block, gap_steps=50, min_pairs=3)
    assert sorted(got) == [(1, 11), (2, 12), (3, 13)], got


def test_landmark_jcbb_by_visits_pairs_duplicates_made_between_two_visits():
    """The old trees were closed online over two visits (steps 0-40 and 600-640) and the new ones seen in
    between (300-340): every sighting of new more than 50 steps from every sighting of old, so each pairs
    with its own old tree. A new landmark seen within 50 steps of an old one's sighting is no candidate of
    it."""
    xy, steps, block = _revisit_map(np.array([1.5, -1.6]))
    visit = lambda a, b: list(range(a, b + 1, 5))
    steps = {j: visit(0, 40) + visit(600, 640) for j in range(5)}
    steps.update({j: visit(300, 340) for j in range(10, 14)})
    got = landmark_pairs_jcbb(xy, steps, block, gap_steps=50, min_pairs=3)
    assert sorted(got) == [(0, 10), (1, 11), (2, 12), (3, 13)], got
    near = dict(steps)
    near.update({j: visit(0, 40) + [330] + visit(600, 640) for j in range(5)})   # old seen at step 330 too
    assert landmark_pairs_jcbb(xy, near, block, gap_steps=50, min_pairs=3) == []
    with pytest.raises(ValueError, match="steps"):
        landmark_pairs_jcbb(xy, {**steps, 0: []}, block, gap_steps=50)


@pytest.mark.parametrize("kw", [dict(probability=1.0), dict(min_pairs=0), dict(gap_steps=-1)])
def test_landmark_jcbb_bad_params_raise(kw):
    xy, steps, block = _revisit_map(np.zeros(2))
    args = dict(gap_steps=50, probability=0.99, min_pairs=3)
    args.update(kw)
    with pytest.raises(ValueError, match=next(iter(kw))):
        landmark_pairs_jcbb(xy, steps, block, **args)


def _params(w, **kw):
    p = SlamParams.bearing_only(AssociationParams(mode="auto", max_range_m=w.params.max_range_m),
                                initial_pose=tuple(w.poses[0]))
    kw = {"reassociate_rounds": 0, "reassociate_window_steps": None, "batch_landmark_rounds": 0,
          "merge_min_pairs": 0, "batch_landmarks": BatchLandmarkParams(fov_deg=w.params.fov_deg), **kw}
    return replace(p, end_of_run=replace(p.end_of_run, **kw))


def test_batch_creation_keeps_the_books_and_ends_below_dead_reckoning(false_alarm_world, graph_books):
    """With 30 % false alarms: batch creation (after the global re-association, and with the loop closure by
    landmark pairs, the online closures opened first) leaves every listed sighting with exactly one bearing factor in the batch graph and no
    other, no serial on two landmarks, the created landmarks' variables in the optimum, and the run below dead
    reckoning."""
    w = false_alarm_world(3)
    b = run_world(w, "gtsam", "auto", params=_params(w, reassociate_rounds=2, reassociate_window_steps=10,
                                                        batch_landmark_rounds=2, merge_min_pairs=2,
                                                        merge_gap_steps=30))
    print("created", getattr(b, "batch_created", 0), "scores", getattr(b, "batch_scores", None),
          "merges", getattr(b, "batch_merge_log", None), "split", getattr(b, "batch_split_log", None))
    assert getattr(b, "batch_created", 0) > 0, "no landmark created: the test does not exercise the creation"
    graph_books(b)
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    assert ate < odo, f"ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"


@pytest.mark.parametrize("kw", [dict(batch_landmark_rounds=-1), dict(merge_min_pairs=-1),
                                dict(merge_gap_steps=-1), dict(merge_probability=0.0)])
def test_bad_end_of_run_params_raise(kw):
    with pytest.raises(ValueError, match=f"EndOfRunParams.{next(iter(kw))}: expected"):
        EndOfRunParams(**kw)
