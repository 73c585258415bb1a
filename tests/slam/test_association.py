"""Association pass (issue 5): factorisation choice, gate noise, ambiguity rejection, on small 2-D worlds."""

import math

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend, simulate_world, World2DParams
from slam._association import predict_observation
from slam._backend import compose
from slam._world2d import run_world


def small_world(seed=0, **kw):
    base = dict(n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0,
                p_miss=0.0, spurious_fraction=0.0, min_separation_m=3.0)
    base.update(kw)
    return simulate_world(seed, World2DParams(**base))


def test_qr_and_cholesky_factorisations_give_the_same_estimate():
    w = small_world(2)
    est = {}
    for f in ("CHOLESKY", "QR"):
        p = SlamParams(association=AssociationParams(mode="known", max_range_m=15.0),
                       initial_pose=tuple(w.poses[0]), factorization=f)
        est[f] = run_world(w, "gtsam", "known", params=p).estimate()
    dp = np.max(np.abs(est["QR"].poses - est["CHOLESKY"].poses))
    assert dp < 1e-6, f"QR and Cholesky poses differ by {dp}, expected < 1e-6"
    assert est["QR"].landmarks.keys() == est["CHOLESKY"].landmarks.keys()


def test_unknown_factorisation_is_rejected():
    with pytest.raises(ValueError, match="factorization: expected 'CHOLESKY' or 'QR'"):
        SlamParams(factorization="LU")
