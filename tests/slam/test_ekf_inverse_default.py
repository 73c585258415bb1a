"""The inverse-depth EKF as the default with known association on bearing-only streams (session 11):
``SlamParams.ekf_inverse_depth=None`` resolved by :func:`slam._ekf_inverse.resolve_inverse_depth`."""

import numpy as np
import pytest

from slam import AssociationParams, SlamParams, ate_rmse, dead_reckoning, make_backend
from slam._ekf import EkfSlam
from slam._ekf_inverse import InverseDepthEkfSlam, InverseDepthParams, resolve_inverse_depth


def _params(mode="known", **kw):
    return SlamParams(association=AssociationParams(mode=mode, max_range_m=20.0), **kw)


def test_none_resolves_to_inverse_depth_with_known_association_on_bearing_only_streams():
    assert resolve_inverse_depth(_params("known")) == InverseDepthParams()
    assert resolve_inverse_depth(_params("auto")) is None                 # own association: Euclidean
    assert resolve_inverse_depth(_params("known", use_range=True)) is None
    assert resolve_inverse_depth(_params("known", ekf_inverse_depth=False)) is None
    inv = InverseDepthParams(sigma_inverse_depth=0.03)
    assert resolve_inverse_depth(_params("auto", ekf_inverse_depth=inv)) is inv          # a stated value is kept


@pytest.mark.parametrize("kw", [dict(ekf_linearisation="fej"), dict(ekf_linearisation="oc"),
                                dict(ekf_update_noise="association"), dict(ekf_smoother_lag_steps=50),
                                dict(ekf_drift_model=True)])
def test_settings_the_inverse_depth_filter_does_not_support_keep_the_euclidean_ekf(kw):
    p = _params("known", **kw)
    assert resolve_inverse_depth(p) is None, kw
    assert type(make_backend("ekf", p)) is EkfSlam, kw


def test_make_backend_follows_the_resolution():
    assert type(make_backend("ekf", _params("known"))) is InverseDepthEkfSlam
    assert type(make_backend("ekf", _params("known", ekf_inverse_depth=False))) is EkfSlam
    assert type(make_backend("ekf", _params("auto"))) is EkfSlam
    assert type(make_backend("ekf", _params("known", use_range=True))) is EkfSlam


def test_bad_values_raise_naming_the_field():
    with pytest.raises(TypeError, match="ekf_inverse_depth"):
        _params(ekf_inverse_depth=True)
    with pytest.raises(TypeError, match="ekf_inverse_depth"):
        _params(ekf_inverse_depth="inverse")
    with pytest.raises(TypeError, match="params"):
        resolve_inverse_depth(AssociationParams())
    with pytest.raises(ValueError, match="ekf_inverse_depth.*bearing-only"):
        make_backend("ekf", _params(use_range=True, ekf_inverse_depth=InverseDepthParams()))


def test_the_default_beats_the_euclidean_ekf_on_the_nees_world(nees_world, told_the_truth):
    """Known association, the NEES world of tests/slam over seeds 0-3 (measured: default mean ATE 0.165 m,
    every seed below dead reckoning; ``ekf_inverse_depth=False`` 0.448 m, seed 1 above dead reckoning)."""
    ates = {None: [], False: []}
    odos = []
    for seed in range(4):
        w = nees_world(seed)
        odos.append(ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses))
        for inv in ates:
            b = make_backend("ekf", told_the_truth(w, ekf_inverse_depth=inv))
            b.update(w.observations(0, True))
            for k, u in enumerate(w.odometry):
                b.predict(u)
                b.update(w.observations(k + 1, True))
            ates[inv].append(ate_rmse(b.estimate().poses, w.poses))
    print("default", np.round(ates[None], 3), "euclidean", np.round(ates[False], 3), "odometry", np.round(odos, 3))
    assert all(a < o for a, o in zip(ates[None], odos)), (ates[None], odos)
    assert np.mean(ates[None]) < 0.6 * np.mean(ates[False]), (np.mean(ates[None]), np.mean(ates[False]))
