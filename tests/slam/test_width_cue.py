"""A trunk's angular width on bearing-only streams: the 2-D world's widths, the log-width row of the gates,
and two trees on nearly one ray that the width keeps apart."""

import math
from collections import Counter

import numpy as np
import pytest

from slam import AssociationParams, Observation, World2DParams, simulate_world
from slam.association import Associator, GateParams, Ray, gate_pair
from slam.association._width import log_diameter, log_diameter_samples, width_row


def _ray_world(seed, trees=((5.0, 0.35), (10.0, 0.75)), n=21, length_m=4.0, **kw):
    """A straight drive along +x towards trees on nearly one ray (5 and 10 m, same radius 0.2 m)."""
    poses = np.column_stack([np.linspace(0.0, length_m, n), np.zeros(n), np.zeros(n)])
    p = World2DParams(fov_deg=60.0, max_range_m=25.0, p_miss=0.1, spurious_fraction=0.0, trunk_radius_m=(0.2, 0.2),
                      **kw)
    return simulate_world(seed, p, trees=np.asarray(trees, float), poses=poses)


def _mixed(w, width_sigma_log):
    """Stream ``w`` through an associator at the true poses (landmarks kept where they were promoted); return
    the sightings its landmarks hold of another tree than the one most of their sightings are of, and all."""
    a = Associator(AssociationParams(mode="auto", max_range_m=25.0, gates=GateParams(width_sigma_log=width_sigma_log)))
    landmarks, trees_of, true_id = {}, {}, {}
    serial = 0
    for k, pose in enumerate(w.poses):
        ids = [o.landmark_id for o in w.frames[k]]
        serials = list(range(serial, serial + len(ids)))
        serial += len(ids)
        true_id.update(zip(serials, ids))
        res = a.associate(k, pose, np.diag([1e-4, 1e-4, 1e-6]), landmarks, w.observations(k, known=False), serials)
        for i, lid in res.matches:
            trees_of.setdefault(lid, []).append(ids[i])
        for nl in res.new_landmarks:
            landmarks[nl.landmark_id] = (nl.xy, nl.cov, None)
            trees_of.setdefault(nl.landmark_id, []).extend(true_id[r.serial] for r in nl.rays)
    wrong = sum(len(v) - Counter(v).most_common(1)[0][1] for v in trees_of.values())
    return wrong, sum(len(v) for v in trees_of.values())


def test_world_widths_are_off_by_default_and_leave_the_bearings_unchanged():
    plain = simulate_world(4, World2DParams(n_steps=60))
    wide = simulate_world(4, World2DParams(n_steps=60, trunk_radius_m=(0.15, 0.35)))
    assert plain.radii is None and all(o.angular_width is None for f in plain.frames for o in f)
    got = [(o.bearing, o.landmark_id) for f in wide.frames for o in f]
    want = [(o.bearing, o.landmark_id) for f in plain.frames for o in f]
    assert got == want, "a world with widths must have the bearings, misses and false alarms of the one without"
    assert np.all((wide.radii >= 0.15) & (wide.radii <= 0.35)), f"radii {wide.radii}"
    assert all(o.angular_width is not None for f in wide.frames for o in f)


def test_world_width_errors_have_the_stated_spread_and_persistence():
    p = World2DParams(trunk_radius_m=(0.15, 0.35), width_sigma_log=0.2, width_rho=0.6, p_miss=0.0)
    w = simulate_world(1, p)
    e, pairs, last = [], [], {}
    for k, frame in enumerate(w.frames):
        for o in frame:
            if o.landmark_id is None:
                continue
            d = float(np.hypot(*(w.trees[o.landmark_id] - w.poses[k][:2])))
            ek = math.log(o.angular_width / (2.0 * math.asin(w.radii[o.landmark_id] / d)))
            e.append(ek)
            if last.get(o.landmark_id, (None,))[0] == k - 1:
                pairs.append((last[o.landmark_id][1], ek))
            last[o.landmark_id] = (k, ek)
    s, rho = float(np.std(e)), float(np.corrcoef(np.array(pairs).T)[0, 1])
    assert abs(s - 0.2) < 0.02, f"log-width spread {s:.3f}, expected 0.2 +- 0.02"
    assert abs(rho - 0.6) < 0.05, f"lag-1 correlation {rho:.3f}, expected 0.6 +- 0.05"


@pytest.mark.parametrize("kw, match", [
    (dict(trunk_radius_m=(0.3, 0.1)), "World2DParams.trunk_radius_m"),
    (dict(width_rho=1.0), "World2DParams.width_rho"),
    (dict(width_sigma_log=-0.1), "World2DParams.width_sigma_log"),
    (dict(false_alarm_width_px=(0.0, 4.0)), "World2DParams.false_alarm_width_px"),
])
def test_world_width_parameters_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        World2DParams(**kw)


def test_widths_are_used_by_default_but_not_by_the_closed_loop():
    from slam import SlamParams
    assert GateParams().width_sigma_log == pytest.approx(0.19)
    for bearing_only in (False, True):
        got = SlamParams.closed_loop(bearing_only=bearing_only).association.gates.width_sigma_log
        assert got is None, f"closed_loop(bearing_only={bearing_only}): width_sigma_log {got}, expected None"


def test_width_sigma_is_checked():
    with pytest.raises(ValueError, match="GateParams.width_sigma_log: expected None or a finite value > 0"):
        GateParams(width_sigma_log=0.0)


def test_width_row_predicts_the_width_of_a_cylinder_and_its_jacobians():
    pose, xy = np.array([1.0, 2.0, 0.3]), np.array([7.0, 10.0])        # 10 m away
    o = Observation(0.0, 0.01, angular_width=0.04)                     # 0.4 m at 10 m
    ld = (math.log(0.4), 0.01)
    y, H_x, H_l, R = width_row(pose, xy, o, ld, 0.2)
    assert abs(y) < 1e-12, f"residual {y}, expected 0 for D / d = alpha"
    assert abs(R - 0.05) < 1e-12, f"variance {R}, expected 0.2^2 + 0.01"
    f = lambda p, l: ld[0] - 0.5 * math.log(float(np.sum((l - p[:2]) ** 2)))
    h = 1e-6
    num_l = [(f(pose, xy + h * e) - f(pose, xy - h * e)) / (2 * h) for e in np.eye(2)]
    num_x = [(f(pose + h * e, xy) - f(pose - h * e, xy)) / (2 * h) for e in np.eye(3)]
    assert np.allclose(H_l, num_l, atol=1e-8), f"H_l {H_l}, numerical {num_l}"
    assert np.allclose(H_x, num_x, atol=1e-8), f"H_x {H_x}, numerical {num_x}"
    assert width_row(pose, xy, Observation(0.0, 0.01), ld, 0.2) is None
    assert width_row(pose, xy, o, None, 0.2) is None


def test_log_diameter_from_sightings():
    rays = [Ray(k, np.array([0.0, 0.0, 0.0]), Observation(0.0, 0.01, angular_width=0.4 / d), k)
            for k, d in enumerate((4.0, 8.0))]
    rays[1] = Ray(1, np.array([-4.0, 0.0, 0.0]), rays[1].observation, 1)
    got = log_diameter_samples(np.array([4.0, 0.0]), rays + [Ray(2, np.zeros(3), Observation(0.0, 0.01), 2)])
    assert np.allclose(got, math.log(0.4)), f"ln D {got}, expected ln 0.4 twice"
    assert log_diameter(got, 0.2) == pytest.approx((math.log(0.4), 0.02))
    assert log_diameter([], 0.2) is None


def test_the_width_row_gates_out_the_nearer_tree_on_the_same_ray():
    pose, P = np.zeros(3), np.diag([1e-4, 1e-4, 1e-6])
    near, far = np.array([5.0, 0.35]), np.array([10.0, 0.72])
    P_l = 0.01 * np.eye(2)
    o = Observation(math.atan2(0.72, 10.0), math.radians(0.5), angular_width=0.4 / 10.0)    # the far tree
    on = AssociationParams(gates=GateParams(width_sigma_log=0.19))
    ld = (math.log(0.4), 0.19 ** 2 / 5)
    off = AssociationParams(gates=GateParams(width_sigma_log=None))
    for params, expect_near in ((off, True), (on, False)):
        _, c_near = gate_pair(params, pose, P, near, P_l, None, o, log_diameter=ld)
        _, c_far = gate_pair(params, pose, P, far, P_l, None, o, log_diameter=ld)
        assert c_far is not None, "the far tree must stay inside its gate"
        assert (c_near is not None) == expect_near, f"near-tree cost {c_near} (width row {params is on})"


def test_ranged_sightings_get_no_width_row():
    pose, P = np.zeros(3), np.diag([1e-4, 1e-4, 1e-6])
    o = Observation(0.0, 0.01, 5.0, 0.5, angular_width=0.4 / 10.0)
    on = AssociationParams(gates=GateParams(width_sigma_log=0.19))
    args = (pose, P, np.array([5.0, 0.0]), 0.01 * np.eye(2), None, o)
    off = AssociationParams(gates=GateParams(width_sigma_log=None))
    assert gate_pair(on, *args, log_diameter=(math.log(0.4), 0.01)) == gate_pair(off, *args)


def test_the_width_keeps_two_trees_on_nearly_one_ray_apart():
    off = [_mixed(_ray_world(s), None) for s in range(10)]
    on = [_mixed(_ray_world(s), 0.19) for s in range(10)]
    f_off = sum(w for w, _ in off) / sum(n for _, n in off)
    f_on = sum(w for w, _ in on) / sum(n for _, n in on)
    assert f_off > 0.10, f"bearings alone: {f_off:.3f} of the mapped sightings of the other tree, expected > 0.10"
    assert f_on < 0.04, f"with widths: {f_on:.3f} of the mapped sightings of the other tree, expected < 0.04"
