"""gtsam, end of run (session 11): outlier rejection of the online pairings by graduated non-convexity
(SlamParams.batch_gnc, slam._batch_gnc) and the map made again in batch from every detection
(SlamParams.batch_remap)."""

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from slam import AssociationParams, SlamParams, ate_rmse, dead_reckoning
from slam._batch_gnc import GncParams, gnc_weights
from slam._world2d import run_world

SB = math.radians(0.5)


def _params(w, **kw):
    return SlamParams(association=AssociationParams(mode="auto", max_range_m=w.params.max_range_m),
                      initial_pose=tuple(w.poses[0]), **kw)


def test_gnc_weights_reject_a_gross_wrong_bearing_and_keep_the_rest():
    """Three poses 2 m apart on a line see a tree at (5, 4) with exact bearings; a fourth bearing from the
    middle pose is 20 sigma off (a wrong pairing). GNC-TLS gives it weight 0 and the three true ones weight 1,
    and the tree ends where the true bearings put it (within 1 mm)."""
    tree = np.array([5.0, 4.0])
    poses = [gtsam.Pose2(2.0 * i, 0.0, 0.0) for i in range(3)]
    g = gtsam.NonlinearFactorGraph()
    inl = []
    for i, p in enumerate(poses):
        inl.append(g.size())
        g.add(gtsam.PriorFactorPose2(X(i), p, gtsam.noiseModel.Isotropic.Sigma(3, 1e-4)))
    noise = gtsam.noiseModel.Isotropic.Sigma(1, SB)
    for i, p in enumerate(poses):
        g.add(gtsam.BearingFactor2D(X(i), L(0), p.bearing(gtsam.Point2(*tree)), noise))
    wrong = g.size()
    g.add(gtsam.BearingFactor2D(X(1), L(0), gtsam.Rot2(poses[1].bearing(gtsam.Point2(*tree)).theta() + 20 * SB),
                                noise))
    v = gtsam.Values()
    for i, p in enumerate(poses):
        v.insert(X(i), p)
    v.insert(L(0), gtsam.Point2(5.5, 3.5))
    values, w = gnc_weights(g, v, inl, GncParams(loss="tls"))
    print("weights", np.round(w, 3))
    assert w[wrong] < 0.5, f"the wrong bearing kept weight {w[wrong]:.3f}, expected < 0.5"
    assert np.all(np.asarray(w)[[3, 4, 5]] > 0.5), f"true bearings' weights {np.asarray(w)[[3, 4, 5]]}, expected > 0.5"
    err = float(np.linalg.norm(np.asarray(values.atPoint2(L(0))) - tree))
    assert err < 1e-3, f"tree {np.asarray(values.atPoint2(L(0)))} is {err:.4f} m off, expected < 1e-3 m"


@pytest.mark.parametrize("kw", [dict(loss="cauchy"), dict(inlier_probability=1.0), dict(weight_threshold=0.0),
                                dict(max_iterations=0), dict(stage="middle")])
def test_bad_gnc_params_raise(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=f"GncParams.{name}"):
        GncParams(**kw)


def test_bad_batch_gnc_type_raises():
    with pytest.raises(TypeError, match="SlamParams.batch_gnc"):
        SlamParams(batch_gnc="tls")


@pytest.mark.parametrize("stage", ["start", "end"])
def test_gnc_keeps_the_books_on_the_false_alarm_world(false_alarm_world, graph_books, stage):
    """With 30 % false alarms (and the default end-of-run stages): GNC removes some pairings, the books stay
    consistent, and the run stays below dead reckoning."""
    w = false_alarm_world(3)
    b = run_world(w, "gtsam", "auto", params=_params(w, batch_gnc=GncParams(stage=stage)))
    print("GNC removed", b.gnc_rejected)
    assert b.gnc_rejected > 0, "GNC removed no pairing: the test does not exercise the rejection"
    graph_books(b)
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    assert ate < odo, f"ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"


def test_remap_replaces_the_online_map_and_keeps_the_books(false_alarm_world, graph_books):
    """The map made again from every detection at the batch optimum: kept (its score J below the online
    map's), every landmark after it a new id, the books consistent, the run below dead reckoning."""
    w = false_alarm_world(3)
    b = run_world(w, "gtsam", "auto", params=_params(w, batch_remap=True))
    J, J_new, n_old, n_new = b.remap_scores
    print("remap J", J, "->", J_new, "landmarks", n_old, "->", n_new)
    assert J_new < J, f"remap score {J_new:.1f}, expected below the online map's {J:.1f} (else the test is idle)"
    first = b._first_batch_id
    assert all(lid >= first for lid in b._landmarks), f"online ids {sorted(l for l in b._landmarks if l < first)} left"
    graph_books(b)
    ate = ate_rmse(b.estimate().poses, w.poses)
    odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
    assert ate < odo, f"ATE {ate:.3f} m, expected below dead reckoning {odo:.3f} m"
