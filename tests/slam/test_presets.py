"""The presets of SlamParams: what each kind of stream sets (the EKF's linearisation, the factor graph's end-of-run
stages, the closed loop's range biases, Victoria Park's settings), and the right-invariant EKF with own
association on small worlds."""

import dataclasses

import numpy as np
import pytest

from slam import (AssociationParams, EkfParams, SlamParams, World2DParams, ate_rmse, dead_reckoning, make_backend,
                  simulate_world)
from slam._params import VICTORIA_EKF_AUTO
from slam.datasets import run_world


def small_world(seed):
    """tests/slam/test_backends.py's small world (24 x 24 m, 14 trees, a 40 m loop in 160 steps) with the
    noise of its convergence test in auto mode (3 % odometry, 2 deg/m, 10 % misses, 10 % spurious)."""
    return simulate_world(seed, World2DParams(
        n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0, p_miss=0.1,
        spurious_fraction=0.1, min_separation_m=3.0, odometry_translation_fraction=0.03,
        odometry_rotation_deg_per_m=2.0))


def _stages(p):
    return p.end_of_run.batch_landmark_rounds, p.end_of_run.merge_min_pairs


@pytest.mark.parametrize("mode", ["known", "auto"])
def test_bearing_only_and_ranged_presets(mode):
    ap = AssociationParams(mode=mode)
    bo, rb = SlamParams.bearing_only(ap), SlamParams.ranged(ap)
    assert bo == SlamParams(association=ap), "the defaults are the bearing-only preset's"
    assert (bo.stream.use_range, bo.ekf.linearisation, _stages(bo)) == (False, "invariant", (2, 3)), bo
    assert (rb.stream.use_range, rb.ekf.linearisation, _stages(rb)) == (True, "standard", (0, 0)), rb
    assert dataclasses.replace(rb, stream=bo.stream, ekf=bo.ekf, end_of_run=bo.end_of_run) == bo, \
        "the ranged preset changes only the stream, the EKF's linearisation and the end-of-run stages"
    assert make_backend("ekf", bo).linearisation == "invariant"
    assert make_backend("ekf", rb).linearisation == "standard"
    assert SlamParams.bearing_only(initial_pose=(1.0, 2.0, 0.5)).stream.initial_pose == (1.0, 2.0, 0.5)


@pytest.mark.parametrize("bearing_only", [False, True])
def test_closed_loop_preset(bearing_only):
    p = SlamParams.closed_loop(bearing_only=bearing_only)
    base = SlamParams.bearing_only() if bearing_only else SlamParams.ranged()
    assert p.graph.range_bias_sigma_m == 0.5 and p.ekf.linearisation == "invariant", p
    assert p.association.gates.width_ratio == 1.5 and p.association.gates.width_sigma_log is None, \
        p.association.gates
    assert dataclasses.replace(p, graph=base.graph, ekf=base.ekf, association=base.association) == base
    gates = dataclasses.replace(p.association.gates, width_ratio=None,
                                width_sigma_log=base.association.gates.width_sigma_log)
    assert dataclasses.replace(p.association, gates=gates) == base.association


def test_victoria_park_preset():
    """Own association gates in the residual noise and runs 2 outlier rounds at 1 sigma of the file's noise;
    bearing-only own association keeps the batch landmark creation and the loop closure by pairs off; the EKF
    with own association and ranges updates in the association noise after 3 ranged views; known
    association buffers iSAM2 updates; bearing-only factors with QR."""
    known, auto = SlamParams.victoria_park("known"), SlamParams.victoria_park("auto")
    assert known.association.gates.sigma_bearing_rad is None and known.graph.isam_every_steps == 10
    assert (auto.association.gates.sigma_bearing_rad, auto.association.gates.sigma_range_m) == (0.05, 0.25)
    assert (auto.end_of_run.outlier_rounds, auto.prune.outlier_sigma) == (2, 1.0), auto
    assert (known.graph.huber_k, known.graph.relinearize_skip, known.graph.relinearize_threshold) == (3.0, 10, 0.1)
    assert _stages(auto) == (0, 0) and _stages(SlamParams.victoria_park("auto", bearing_only=True)) == (0, 0)
    assert _stages(SlamParams.victoria_park("known", bearing_only=True)) == (2, 3)
    bo = SlamParams.victoria_park("known", bearing_only=True)
    got = (bo.graph.factorization, bo.ekf.linearisation, bo.association.gates.sigma_bearing_rad)
    assert got == ("QR", "invariant", 0.05), got
    ekf = SlamParams.victoria_park("auto", backend="ekf")
    assert ekf.ekf.update_noise == "association" == VICTORIA_EKF_AUTO["update_noise"]
    assert ekf.association.candidates.min_views_range == 3 == VICTORIA_EKF_AUTO["min_views_range"]
    assert dataclasses.replace(ekf, ekf=EkfParams(linearisation="standard"),
                               association=dataclasses.replace(ekf.association, candidates=dataclasses.replace(
                                   ekf.association.candidates, min_views_range=2))) == auto
    assert SlamParams.victoria_park("auto", backend="gtsam") == auto
    assert SlamParams.victoria_park("known", backend="ekf") == known
    assert SlamParams.victoria_park("auto", True, backend="ekf") == SlamParams.victoria_park("auto", True)
    assert SlamParams.victoria_park("known", final_batch=False).end_of_run.final_batch is False
    assert SlamParams.victoria_park("auto", loop_closure=True).association.loop_closure is not None
    with pytest.raises(ValueError, match="backend: expected None, 'gtsam' or 'ekf'"):
        SlamParams.victoria_park("auto", backend="fastslam")
    with pytest.raises(ValueError, match="loop_closure: only with association='auto'"):
        SlamParams.victoria_park("known", loop_closure=True)
    with pytest.raises(ValueError, match="association: expected 'known' or 'auto'"):
        SlamParams.victoria_park("oracle")


def test_bad_groups_raise_naming_the_field():
    with pytest.raises(TypeError, match="SlamParams.graph: expected GraphParams"):
        SlamParams(graph={"huber_k": 2.0})
    with pytest.raises(TypeError, match="SlamParams.end_of_run: expected EndOfRunParams"):
        SlamParams(end_of_run=None)


def test_own_association_default_on_the_small_worlds_of_test_backends():
    """The right-invariant EKF (the bearing-only preset's) with own association on test_backends' small world,
    seeds 1-4.

    Measured (standard -> invariant): ATE / odometry ATE 0.549 / 0.567 / 0.872 / 1.048 ->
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
