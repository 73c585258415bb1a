"""The EKF's default linearisation (``SlamParams.ekf_linearisation`` None, session 10): the right-invariant EKF
(Barrau and Bonnabel 2015) on bearing-only streams with known and own association, the standard one with
ranges (:func:`slam._ekf.resolve_linearisation`)."""

import numpy as np
import pytest

from slam import (AssociationParams, SlamParams, World2DParams, ate_rmse, dead_reckoning, make_backend,
                  simulate_world)
from slam._ekf import resolve_linearisation
from slam._world2d import run_world


def small_world(seed):
    """tests/slam/test_backends.py's small world (24 x 24 m, 14 trees, a 40 m loop in 160 steps) with the
    noise of its convergence test in auto mode (3 % odometry, 2 deg/m, 10 % misses, 10 % spurious)."""
    return simulate_world(seed, World2DParams(
        n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0, p_miss=0.1,
        spurious_fraction=0.1, min_separation_m=3.0, odometry_translation_fraction=0.03,
        odometry_rotation_deg_per_m=2.0))


@pytest.mark.parametrize("mode", ["known", "auto"])
@pytest.mark.parametrize("use_range,expected", [(False, "invariant"), (True, "standard")])
def test_none_resolves_to_invariant_without_ranges_and_standard_with_them(mode, use_range, expected):
    p = SlamParams(association=AssociationParams(mode=mode), use_range=use_range)
    assert p.ekf_linearisation is None
    got = resolve_linearisation(p)
    assert got == expected, (mode, use_range, got, expected)
    assert make_backend("ekf", p).linearisation == expected, make_backend("ekf", p).linearisation


@pytest.mark.parametrize("lin", ["standard", "invariant"])
@pytest.mark.parametrize("use_range", [False, True])
def test_a_stated_linearisation_is_kept(lin, use_range):
    p = SlamParams(association=AssociationParams(mode="auto"), use_range=use_range, ekf_linearisation=lin)
    assert resolve_linearisation(p) == lin
    assert make_backend("ekf", p).linearisation == lin


def test_resolve_linearisation_checks_its_input():
    with pytest.raises(TypeError, match="params"):
        resolve_linearisation({"ekf_linearisation": None})


def test_own_association_default_on_the_small_worlds_of_test_backends():
    """The new default (invariant) with own association on test_backends' small world, seeds 1-4.

    Measured (session 10; standard -> invariant): ATE / odometry ATE 0.549 / 0.567 / 0.872 / 1.048 ->
    0.626 / 0.418 / 0.812 / 0.903; median landmark error 0.717 / 1.439 / 1.543 / 2.556 -> 0.923 / 1.118 /
    1.038 / 2.409 m (mean 1.564 -> 1.372 m). The standard EKF fails both bounds below (seed 4's ATE is above
    dead reckoning's; the mean median error above 1.5 m); seed 1 alone is worse with the invariant EKF, and
    test_backends.test_back_ends_converge_on_a_small_world keeps asserting the standard EKF's figure there.
    """
    medians = []
    for seed in (1, 2, 3, 4):
        w = small_world(seed)
        b = run_world(w, "ekf", "auto")
        assert b.linearisation == "invariant", b.linearisation
        est = b.estimate()
        ate = ate_rmse(est.poses, w.poses)
        odo = ate_rmse(dead_reckoning(w.odometry, w.poses[0]), w.poses)
        lm_err = [np.min(np.hypot(*(w.trees - xy).T)) for xy, _ in est.landmarks.values()]
        print("seed", seed, "ATE", ate, "odometry ATE", odo, "landmarks", len(lm_err), "median error",
              np.median(lm_err))
        assert ate < 0.95 * odo, (seed, ate, odo)
        assert len(lm_err) >= 10, (seed, len(lm_err))
        medians.append(np.median(lm_err))
    assert np.mean(medians) < 1.5, (np.mean(medians), medians)
