"""The EKF with its own association whose landmarks promoted with widths start in inverse depth
(:class:`slam.ekf.InverseDepthOwnEkfSlam`)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import (AssociationParams, DiameterParams, InverseDepthParams, Observation, SlamParams, World2DParams,
                  make_backend, simulate_world)
from slam.ekf import EkfSlam, InverseDepthEKF, InverseDepthOwnEkfSlam, resolve_inverse_depth


def _params(mode="auto", use_range=False, inverse=None, **kw):
    ap = AssociationParams(mode=mode, max_range_m=30.0)
    p = SlamParams.ranged(ap) if use_range else SlamParams.bearing_only(ap)
    if inverse is not None:
        kw["inverse_depth"] = inverse
    return replace(p, ekf=replace(p.ekf, **kw))


def _replay(b, w):
    b.update(w.observations(0, False))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(w.observations(k + 1, False))


def _drive(seed, widths=True, inverse=None):
    """Own association, a straight drive past three trees of 0.3-0.7 m (with widths or without)."""
    trees = np.array([[12.0, 4.0], [18.0, -5.0], [26.0, 3.0]])
    poses = np.column_stack([np.linspace(0.0, 24.0, 120), np.zeros(120), np.zeros(120)])
    wp = World2DParams(fov_deg=120.0, max_range_m=30.0, p_miss=0.0, spurious_fraction=0.0,
                       trunk_radius_m=(0.15, 0.35) if widths else None)
    w = simulate_world(seed, wp, trees=trees, poses=poses)
    p = _params(inverse=inverse)
    p = replace(p, stream=replace(p.stream, initial_pose=tuple(w.poses[0])))
    return w, make_backend("ekf", p)


def test_own_association_with_the_diameter_state_resolves_to_inverse_depth():
    assert resolve_inverse_depth(_params()) == InverseDepthParams()
    assert resolve_inverse_depth(_params(inverse=InverseDepthParams(own_association=False))) is None
    assert resolve_inverse_depth(_params(diameter=None)) is None
    assert resolve_inverse_depth(_params(use_range=True)) is None
    assert resolve_inverse_depth(_params(update_noise="association")) is None
    assert type(make_backend("ekf", _params())) is InverseDepthOwnEkfSlam
    assert type(make_backend("ekf", _params(diameter=None))) is EkfSlam


def test_a_point_relative_to_the_pose_enters_in_inverse_depth_with_its_covariance():
    """add_inverse_relative: the landmark's point is the given one and J P_yy J^T its covariance (the pose
    known exactly)."""
    kf = InverseDepthEKF([1.0, 2.0, 0.3], np.diag([1e-12, 1e-12, 1e-14]), "invariant")
    s = np.array([9.0, 8.0, math.log(0.4)])
    C = np.array([[4.0, 1.5, 0.2], [1.5, 2.0, 0.1], [0.2, 0.1, 0.13]])
    c = kf.add_inverse_relative(5, s, C)
    assert kf.inverse == {5: c} and kf.diameter == {5: c + 4}
    p, J, cols = kf.inverse_point(5)
    assert np.allclose(p, s[:2]), f"point {p}, expected {s[:2]}"
    got = J @ kf.P[np.ix_(cols, cols)] @ J.T
    assert np.allclose(got, C[:2, :2], rtol=1e-6, atol=1e-9), f"covariance {got}, expected {C[:2, :2]}"
    assert kf.P[c + 4, c + 4] == pytest.approx(C[2, 2]), "ln D keeps its variance"


def test_landmarks_promoted_with_widths_start_in_inverse_depth_converge_and_are_converted():
    w, b = _drive(2)
    first = {}
    b.update(w.observations(0, False))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(w.observations(k + 1, False))
        for lid in b.kf.inverse:
            first.setdefault(lid, k + 1)
    assert len(first) >= 3, f"landmarks seen in inverse depth: {sorted(first)}"
    assert b.conversions >= 2, f"conversions to (x, y): {b.conversions}"    # the tree ahead at the end may stay
    b.finalize()
    assert b.kf.inverse == {}, f"left in inverse depth after finalize: {sorted(b.kf.inverse)}"
    lms = b.estimate().landmarks
    for j, tree in enumerate(w.trees):
        d = min(float(np.hypot(*(xy - tree))) for xy, _ in lms.values())
        assert d < 1.0, f"tree {j} at {tree}: nearest landmark {d:.2f} m away; landmarks {lms}"


def test_streams_without_widths_are_left_as_they_were():
    out = []
    for inverse in (InverseDepthParams(), InverseDepthParams(own_association=False)):
        w, b = _drive(1, widths=False, inverse=inverse)
        _replay(b, w)
        assert not getattr(b.kf, "inverse", {}), "no landmark may start in inverse depth"
        out.append(b.estimate().poses)
    assert type(_drive(1, widths=False)[1]) is InverseDepthOwnEkfSlam
    assert np.array_equal(out[0], out[1]), "without widths the inverse-depth choice must change nothing"


def test_bad_settings_raise_naming_the_field():
    with pytest.raises(TypeError, match="own_association"):
        InverseDepthParams(own_association=1)
    with pytest.raises(ValueError, match="association.mode"):
        InverseDepthOwnEkfSlam(_params(mode="known"))
    with pytest.raises(ValueError, match="use_range"):
        InverseDepthOwnEkfSlam(_params(use_range=True))
    with pytest.raises(ValueError, match="update_noise"):
        InverseDepthOwnEkfSlam(_params(update_noise="association"))
    with pytest.raises(ValueError, match="diameter"):
        InverseDepthOwnEkfSlam(_params(diameter=None))
    with pytest.raises(TypeError, match="inverse"):
        InverseDepthOwnEkfSlam(_params(), inverse={"convert_linearity": 0.1})
