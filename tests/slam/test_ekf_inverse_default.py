"""The inverse-depth EKF with known association on bearing-only streams
(:func:`slam.ekf.resolve_inverse_depth`)."""

from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, InverseDepthParams, SlamParams, ate_rmse, dead_reckoning, make_backend
from slam.ekf import EkfSlam
from slam.ekf import InverseDepthEkfSlam, resolve_inverse_depth


def _params(mode="known", use_range=False, **kw):
    ap = AssociationParams(mode=mode, max_range_m=20.0)
    p = SlamParams.ranged(ap) if use_range else SlamParams.bearing_only(ap)
    return replace(p, ekf=replace(p.ekf, **kw))


def test_inverse_depth_with_known_association_on_bearing_only_streams():
    assert resolve_inverse_depth(_params("known")) == InverseDepthParams()
    assert resolve_inverse_depth(_params("auto")) is None                 # own association: Euclidean
    assert resolve_inverse_depth(_params("known", use_range=True)) is None
    assert resolve_inverse_depth(_params("known", update_noise="association")) is None


def test_make_backend_follows_the_resolution():
    assert type(make_backend("ekf", _params("known"))) is InverseDepthEkfSlam
    assert type(make_backend("ekf", _params("known", update_noise="association"))) is EkfSlam
    assert type(make_backend("ekf", _params("auto"))) is EkfSlam
    assert type(make_backend("ekf", _params("known", use_range=True))) is EkfSlam


def test_bad_values_raise_naming_the_field():
    with pytest.raises(TypeError, match="EkfParams.inverse_depth"):
        _params(inverse_depth=True)
    with pytest.raises(TypeError, match="EkfParams.inverse_depth"):
        _params(inverse_depth="inverse")
    with pytest.raises(TypeError, match="params"):
        resolve_inverse_depth(AssociationParams())


def test_the_default_beats_the_euclidean_ekf_on_the_nees_world(nees_world, told_the_truth):
    """Known association, the NEES world of tests/slam over seeds 0-3 (measured: default mean ATE 0.165 m,
    every seed below dead reckoning; the Euclidean EKF 0.448 m, seed 1 above dead reckoning)."""
    ates = {True: [], False: []}
    odos = []
    for seed in range(4):
        w = nees_world(seed)
        odos.append(ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses))
        for inv in ates:
            p = told_the_truth(w)
            b = make_backend("ekf", p) if inv else EkfSlam(p)
            b.update(w.observations(0, True))
            for k, u in enumerate(w.odometry):
                b.predict(u)
                b.update(w.observations(k + 1, True))
            ates[inv].append(ate_rmse(b.estimate().poses, w.poses))
    print("default", np.round(ates[True], 3), "euclidean", np.round(ates[False], 3), "odometry", np.round(odos, 3))
    assert all(a < o for a, o in zip(ates[True], odos)), (ates[True], odos)
    assert np.mean(ates[True]) < 0.6 * np.mean(ates[False]), (np.mean(ates[True]), np.mean(ates[False]))
