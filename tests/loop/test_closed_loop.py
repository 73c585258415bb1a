import json
from dataclasses import replace

import numpy as np
import pytest

from slam import SlamParams
from slam._io import read_trajectory_tum
from slam._metrics import ate_rmse
from trunkslam._closed_loop import LoopParams, closed_loop, detect_run, odometry_covariance
from trunkslam._oracle import OracleParams

NOISE = {"xy_sigma_per_sqrt_m": 0.02, "theta_sigma_per_sqrt_m": 0.005, "theta_sigma_per_sqrt_rad": 0.02}


def test_odometry_covariance_follows_the_simulator_model():
    u = (0.25, 0.0, 0.1)
    Q = odometry_covariance(u, NOISE, floor_xy=0.0, floor_theta=0.0)
    expected = np.diag([0.02 ** 2 * 0.25, 0.02 ** 2 * 0.25, 0.005 ** 2 * 0.25 + 0.02 ** 2 * 0.1])
    np.testing.assert_allclose(Q, expected, rtol=1e-12)
    Q0 = odometry_covariance((0, 0, 0), NOISE, 1e-3, 1e-4)
    assert np.all(np.diag(Q0) > 0), np.diag(Q0)
    with pytest.raises(ValueError, match="odometry_noise: missing key"):
        odometry_covariance(u, {})


def test_loop_params_refuse_bad_combinations():
    with pytest.raises(ValueError, match="needs detector='oracle'"):
        LoopParams(detector="edgeflow", association="known")
    with pytest.raises(ValueError, match="backends"):
        LoopParams(backends=("kalman",))
    with pytest.raises(ValueError, match="detector"):
        LoopParams(detector="yolo")


def test_oracle_loop_writes_protocol_outputs(small_run, tmp_path):
    params = LoopParams(detector="oracle", association="known")
    res = closed_loop(small_run, params, tmp_path, progress=False)
    for name in ("ekf", "gtsam"):
        d = tmp_path / name
        lines = (d / "trajectory.tum").read_text().strip().splitlines()
        assert len(lines) == small_run.n_frames, (len(lines), small_run.n_frames)
        assert len(lines[0].split()) == 8
        assert (d / "landmarks.csv").read_text().startswith("landmark_id,x,y,cov_xx,cov_xy,cov_yy,n_obs,tree_id")
        m = json.loads((d / "metrics.json").read_text())
        for key in ("ate_rmse_m", "ate_rmse_aligned_m", "map_rmse_m", "spurious_landmarks", "runtime_s"):
            assert key in m, key
        assert m["spurious_landmarks"] == 0, m
        # the report's ATE again from the two TUM files alone, first pose anchored (slam._metrics)
        t_est, est = read_trajectory_tum(d / "trajectory.tum")
        t_true, true = read_trajectory_tum(d / "ground_truth.tum")
        assert np.array_equal(t_est, t_true) and len(true) == small_run.n_frames, (t_est, t_true)
        np.testing.assert_allclose(true, small_run.poses, atol=1e-6)
        for key, aligned in (("ate_rmse_m", False), ("ate_rmse_aligned_m", True)):
            again = ate_rmse(est, true, aligned=aligned)
            assert abs(again - m[key]) < 1e-5, (name, key, again, m[key])
    assert res.detector_score["F"] == 0 and res.detector_score["C"] == res.detector_score["N"] > 0


def test_detection_cache_resumes(small_run, tmp_path, monkeypatch):
    """Frames whose detections are on disk are not detected again (an interrupted run resumes)."""
    import landmarks

    params = LoopParams(detector="gabor", backends=("ekf",))
    first, score1 = detect_run(small_run, params, tmp_path, progress=False)
    assert len(list((tmp_path / "detections").glob("*.json"))) == small_run.n_frames
    (tmp_path / "detections" / "000005.json").unlink()
    calls = []
    real = landmarks.detect_trunks

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(landmarks, "detect_trunks", counting)
    second, score2 = detect_run(small_run, params, tmp_path, progress=False)
    assert len(calls) == 1, f"expected one frame re-detected, got {len(calls)}"
    assert score1["C"] == score2["C"] and score1["F"] == score2["F"], (score1, score2)
    assert len(first) == len(second) == small_run.n_frames, (len(first), len(second), small_run.n_frames)
    for a, b in zip(first, second):
        np.testing.assert_allclose(a.bases, b.bases, atol=1e-9)


def test_detection_cache_is_emptied_when_the_detector_changes(small_run, tmp_path):
    params = LoopParams(detector="gabor", backends=("ekf",))
    detect_run(small_run, params, tmp_path, progress=False)
    stale = tmp_path / "detections" / "000003.json"
    text = stale.read_text()
    stale.write_text(text.replace('"method": "gabor"', '"method": "gabor", "note": "stale"'))
    (tmp_path / "detections" / "detector.sha256").write_text("another detector\n")
    detect_run(small_run, params, tmp_path, progress=False)
    assert "stale" not in stale.read_text(), "a cache from another detector configuration must not be reused"


def test_detection_cache_is_emptied_when_the_detector_code_changes(small_run, tmp_path, monkeypatch):
    import trunkslam._closed_loop as cl

    params = LoopParams(detector="gabor", backends=("ekf",))
    digest = cl._detector_code_digest()
    assert len(digest) == 64 and digest == cl._detector_code_digest(), digest
    detect_run(small_run, params, tmp_path, progress=False)
    stale = tmp_path / "detections" / "000003.json"
    stale.write_text(stale.read_text().replace('"method": "gabor"', '"method": "gabor", "note": "stale"'))
    detect_run(small_run, params, tmp_path, progress=False)
    assert "stale" in stale.read_text(), "the same detector code must reuse its cache"
    monkeypatch.setattr(cl, "_detector_code_digest", lambda: "0" * 64)   # as if a stage had been edited
    detect_run(small_run, params, tmp_path, progress=False)
    assert "stale" not in stale.read_text(), "a cache made by other detector code must not be reused"


def test_loop_detects_with_its_own_detector_params(small_run, tmp_path, monkeypatch):
    """LoopParams.detector_params reaches detect_trunks, and a change of them empties the cache."""
    import landmarks
    from landmarks._detector import DetectorParams

    import trunkslam._closed_loop as cl

    p = LoopParams().detector_params            # the default: the loop's own detector configuration
    assert (p.base.rule, p.base.max_rows, p.base.max_rows_px, p.choice.split.enabled, p.symmetry.extra_models) \
        == ("mean", 3.0, 60, False, ()), p
    assert DetectorParams().base.rule != "mean"  # which differs from the detector's own defaults
    seen = []
    real = landmarks.detect_trunks

    def spy(image, **kw):
        seen.append(kw.get("params"))
        return real(image, **kw)

    monkeypatch.setattr(landmarks, "detect_trunks", spy)
    params = LoopParams(detector="gabor", backends=("ekf",))
    detect_run(small_run, params, tmp_path, progress=False)
    assert seen and all(s == params.detector_params for s in seen), seen[:1]
    n = len(seen)
    detect_run(small_run, params, tmp_path, progress=False)                 # cached: no new detection
    assert len(seen) == n, (len(seen), n)
    other = LoopParams(detector="gabor", backends=("ekf",), detector_params=None)   # the detector's defaults
    detect_run(small_run, other, tmp_path, progress=False)
    assert len(seen) == 2 * n and seen[-1] is None, (len(seen), n)
    with pytest.raises(TypeError, match="LoopParams.detector_params"):
        LoopParams(detector_params={"base": None})


def test_base_width_is_measured_at_the_foot_of_a_tapering_trunk():
    from landmarks import Trunk
    from trunkslam._map_resolve import base_width_px

    rows = np.arange(100.0, 200.0)                              # top to bottom
    half = 5.0 + 0.05 * (rows - 100.0)                          # 5 px at the top, ~10 px at the foot
    left = np.column_stack([300.0 - half, rows])
    right = np.column_stack([300.0 + half, rows])
    t = Trunk(base=(300.0, 199.0), top=(300.0, 100.0), left=left, right=right,
              width=float(np.mean(2 * half)), score=1.0)
    w = base_width_px(t)
    want = 2 * np.median(half[-5:])
    assert abs(w - want) < 1e-9, (w, want)
    assert w > t.width + 4, (w, t.width)
    from types import SimpleNamespace
    crossed = SimpleNamespace(left=right, right=left, width=7.0)     # sides the wrong way round: mean width
    assert base_width_px(crossed) == 7.0


def test_loop_default_uses_ranges_at_the_foot():
    p = LoopParams()
    assert p.observation.use_range and not p.observation.range_to_axis, p.observation


def test_bearing_only_gtsam_gets_its_own_parallax_threshold(small_run, monkeypatch):
    """gtsam bearing-only runs take LoopParams.bearing_only_min_parallax_deg; the EKF and ranged runs keep
    the associator's default."""
    import trunkslam._closed_loop as cl
    from slam import SlamParams
    from slam.association import AssociationParams
    from slam._observations import ObservationParams
    from trunkslam._oracle import OracleParams

    seen = {}
    real = cl.make_backend

    def spy(name, sp, landmark_ids=None):
        seen[(name, sp.stream.use_range)] = sp.association.candidates.min_parallax_deg
        return real(name, sp, landmark_ids=landmark_ids)

    monkeypatch.setattr(cl, "make_backend", spy)
    default = AssociationParams().candidates.min_parallax_deg
    for use_range in (False, True):
        p = LoopParams(detector="oracle", oracle=OracleParams(), bearing_only_min_parallax_deg=2.5,
                       observation=ObservationParams(use_range=use_range),
                       slam=SlamParams.closed_loop(bearing_only=not use_range))
        dets, _ = detect_run(small_run, p, None, progress=False)
        for name in ("gtsam", "ekf"):
            cl.run_backend(name, small_run, dets, p, progress=False)
    want = {("gtsam", False): 2.5, ("ekf", False): default, ("gtsam", True): default, ("ekf", True): default}
    assert seen == want, (seen, want)
    with pytest.raises(ValueError, match="bearing_only_min_parallax_deg"):
        LoopParams(bearing_only_min_parallax_deg=-1.0)


def test_loop_passes_its_slam_params_to_the_back_ends(small_run, monkeypatch):
    """LoopParams.slam reaches make_backend; the loop sets only the run-specific fields."""
    import trunkslam._closed_loop as cl
    from slam import GateParams, SlamParams
    from slam.association import AssociationParams

    seen = {}
    real = cl.make_backend

    def spy(name, sp, landmark_ids=None):
        seen[name] = sp
        return real(name, sp, landmark_ids=landmark_ids)

    monkeypatch.setattr(cl, "make_backend", spy)
    base = SlamParams.closed_loop()
    base = replace(base, graph=replace(base.graph, huber_k=2.5), prune=replace(base.prune, min_observations=6),
                   ekf=replace(base.ekf, max_init_sigma_m=0.7),
                   association=AssociationParams(gates=GateParams(probability=0.95)),
                   stream=replace(base.stream, initial_pose=(9.0, 9.0, 1.0)))
    p = LoopParams(detector="oracle", oracle=OracleParams(), association="known", slam=base)
    dets, _ = detect_run(small_run, p, None, progress=False)
    for name in ("gtsam", "ekf"):
        cl.run_backend(name, small_run, dets, p, progress=False)
    for name, sp in seen.items():
        got = (sp.graph.huber_k, sp.prune.min_observations, sp.ekf.max_init_sigma_m, sp.association.gates.probability,
               sp.association.mode, sp.stream.use_range, tuple(sp.stream.initial_pose))
        want = (2.5, 6, 0.7, 0.95, "known", True, tuple(float(v) for v in small_run.poses[0]))
        assert got == want, (name, got, want)
    with pytest.raises(TypeError, match="LoopParams.slam"):
        LoopParams(slam={"huber_k": 2.0})


def test_run_cli_range_bias_option():
    import argparse

    from trunkslam._loop_cli import _loop_params, register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())

    def params(*extra):
        return _loop_params(ap.parse_args(["run", "--scene", "park", "--out", "x", *extra]))

    assert params().slam.graph.range_bias_sigma_m == LoopParams().slam.graph.range_bias_sigma_m == 0.5
    assert params("--range-bias-sigma", "0").slam.graph.range_bias_sigma_m is None
    assert params("--range-bias-sigma", "0.25").slam.graph.range_bias_sigma_m == 0.25
    with pytest.raises(ValueError, match="--range-bias-sigma: expected a sigma >= 0"):
        params("--range-bias-sigma", "-1")


def test_run_cli_loop_closure_option():
    import argparse

    from slam import LoopClosureParams
    from trunkslam._loop_cli import _loop_params, register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())

    def params(*extra):
        return _loop_params(ap.parse_args(["run", "--scene", "park", "--out", "x", *extra]))

    assert params("--backend", "gtsam").slam.association.loop_closure is None
    got = params("--backend", "gtsam", "--loop-closure").slam
    assert got.association.loop_closure == LoopClosureParams(), got.association.loop_closure
    assert got.graph.range_bias_sigma_m == LoopParams().slam.graph.range_bias_sigma_m, got.graph.range_bias_sigma_m
    # refused before any work starts: the EKF cannot apply merges, known association has none
    with pytest.raises(ValueError, match="--loop-closure: only with --backend gtsam --association auto"):
        params("--loop-closure")                                   # default --backend both
    with pytest.raises(ValueError, match="--loop-closure: only with --backend gtsam --association auto"):
        params("--backend", "gtsam", "--association", "known", "--detector", "oracle", "--loop-closure")


def test_run_cli_border_option():
    import argparse

    from trunkslam._loop_cli import _loop_params, register

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers())

    def params(*extra):
        return _loop_params(ap.parse_args(["run", "--scene", "park", "--out", "x", *extra]))

    plain = params()
    assert plain.border_trunks == ("gtsam",), plain.border_trunks
    got = params("--drop-border-trunks")
    assert got.border_trunks == (), got.border_trunks
    assert got.slam == plain.slam, (got.slam, plain.slam)


def _bar_trunk(u_left, u_right, v0=100.0, v1=200.0):
    from landmarks import Trunk

    rows = np.arange(v0, v1 + 1)
    left = np.column_stack([np.full(rows.size, float(u_left)), rows])
    right = np.column_stack([np.full(rows.size, float(u_right)), rows])
    return Trunk(base=((u_left + u_right) / 2, v1), top=((u_left + u_right) / 2, v0), left=left, right=right,
                 width=float(u_right - u_left), score=1.0)


def test_cut_by_border_finds_the_border_side():
    from trunkslam._closed_loop import cut_by_border

    W = 320
    assert cut_by_border(_bar_trunk(0, 14), W)
    assert cut_by_border(_bar_trunk(300, W - 1), W)
    assert not cut_by_border(_bar_trunk(1.0, 14), W)          # a real side 1 px from the border
    assert not cut_by_border(_bar_trunk(100, 120), W)
    with pytest.raises(ValueError, match="width_px"):
        cut_by_border(_bar_trunk(100, 120), 320.0)


def _count_handed_observations(monkeypatch) -> list:
    """The number of observations each back-end update gets, appended to the returned list as the loop runs."""
    import trunkslam._closed_loop as cl

    handed = []
    real = cl.make_backend

    def spy(name, sp, landmark_ids=None):
        b = real(name, sp, landmark_ids=landmark_ids)
        update = b.update
        b.update = lambda obs: (handed.append(len(obs)), update(obs))[1]
        return b

    monkeypatch.setattr(cl, "make_backend", spy)
    return handed


def test_border_trunks_can_be_kept_from_the_back_ends(small_run, monkeypatch):
    """LoopParams.border_trunks names the back ends that get the border-cut trunks (default: gtsam only)."""
    import trunkslam._closed_loop as cl
    from trunkslam._closed_loop import FrameDetections

    v = float(small_run.camera.height - 20)
    inner, border = _bar_trunk(100, 120, v1=v), _bar_trunk(0, 12, v1=v)
    dets = [FrameDetections(np.array([inner.base, border.base]), [None, None], [inner, border])
            for _ in range(small_run.n_frames)]
    handed = _count_handed_observations(monkeypatch)
    for name, keep, want in (("ekf", ("ekf",), 2), ("ekf", (), 1), ("ekf", LoopParams().border_trunks, 1),
                             ("gtsam", LoopParams().border_trunks, 2), ("gtsam", (), 1)):
        handed.clear()
        cl.run_backend(name, small_run, dets, LoopParams(detector="edgeflow", border_trunks=keep), progress=False)
        assert set(handed) == {want}, (name, keep, sorted(set(handed)), want)
    with pytest.raises(ValueError, match="border_trunks: expected a tuple of back-end names"):
        LoopParams(border_trunks=False)
    with pytest.raises(ValueError, match="border_trunks: expected a tuple of back-end names"):
        LoopParams(border_trunks=("ekf", "orb"))


def test_within_range_keeps_the_near_ranged_observations():
    from slam import Observation
    from trunkslam._closed_loop import within_range

    obs = [Observation(0.1, 0.01, 5.0, 0.5), Observation(0.2, 0.01, 25.0, 2.5), Observation(0.3, 0.01),
           Observation(0.4, 0.01, 20.0, 2.0)]
    assert within_range(obs, 20.0) == [0, 3], within_range(obs, 20.0)
    assert within_range(obs, None) is None
    assert within_range([], 20.0) == []
    for bad in (0.0, -1.0, float("nan"), True, "20"):
        with pytest.raises(ValueError, match="max_detection_range_m: expected None or a positive number"):
            LoopParams(max_detection_range_m=bad)


def test_far_detections_are_not_handed_to_the_back_ends_with_own_association(small_run, monkeypatch):
    """LoopParams.max_detection_range_m: a base whose flat-ground range exceeds it, or above the horizon,
    does not reach the back end with own association and ranges; known association gets every one."""
    import trunkslam._closed_loop as cl
    from trunkslam._closed_loop import FrameDetections

    cam = small_run.camera
    rows = np.arange(cam.height - 1, 0, -1, dtype=float)
    r = np.linalg.norm(cam.ground_point(np.column_stack([np.full(rows.size, 205.0), rows])), axis=1)
    v_near = float(rows[np.argmax(r > 6.0)])
    v_far = float(rows[np.argmax(r > 21.0)])
    r_far = float(r[np.argmax(r > 21.0)])
    assert r_far < 29.0, r_far                                   # ranged (ObservationParams.max_range_m 30)
    near, far = _bar_trunk(100, 120, v0=v_near - 40, v1=v_near), _bar_trunk(200, 210, v0=v_far - 30, v1=v_far)
    sky = _bar_trunk(250, 260, v0=5, v1=20)                     # a base above the horizon: no range
    dets = [FrameDetections(np.array([near.base, far.base, sky.base]), [None, None, None], [near, far, sky])
            for _ in range(small_run.n_frames)]
    handed = _count_handed_observations(monkeypatch)
    assert LoopParams().max_detection_range_m is None
    assert LoopParams.dense_stand(detector="edgeflow").max_detection_range_m == 20.0
    for limit, want in ((20.0, 1), (r_far + 0.5, 2), (None, 3)):
        handed.clear()
        cl.run_backend("ekf", small_run, dets, LoopParams(detector="edgeflow", max_detection_range_m=limit),
                       progress=False)
        assert set(handed) == {want}, (limit, sorted(set(handed)), want)
    handed.clear()
    bearing_only = replace(LoopParams().observation, use_range=False)
    cl.run_backend("ekf", small_run, dets, LoopParams.dense_stand(detector="edgeflow", observation=bearing_only,
                                                                  slam=SlamParams.closed_loop(bearing_only=True)),
                   progress=False)
    assert set(handed) == {3}, sorted(set(handed))
    ids = [int(t.tree_id) for t in small_run.trees if t.kind == "tree"][:3]
    known = [FrameDetections(d.bases, ids, None) for d in dets]
    handed.clear()
    cl.run_backend("ekf", small_run, known, LoopParams.dense_stand(detector="oracle", association="known"),
                   progress=False)
    assert set(handed) == {3}, sorted(set(handed))


def test_landmarks_with_short_ranges_are_left_out_of_the_map(small_run, monkeypatch):
    """gtsam with range biases: a landmark whose bias is below -resolve_max_short_range_m leaves the
    reported map and is counted in unresolved_landmarks; its sightings stay in the graph (same
    trajectory); with the limit off every landmark is reported."""
    import trunkslam._closed_loop as cl

    shortest = {}
    real = cl.make_backend

    def spy(name, sp, landmark_ids=None):
        be = real(name, sp, landmark_ids=landmark_ids)
        if name == "gtsam":
            biases = be.range_biases

            def short():                                       # the first landmark reads 2 m short
                b = biases()
                shortest["id"] = min(b)
                return {**b, min(b): -2.0}
            be.range_biases = short
        return be

    monkeypatch.setattr(cl, "make_backend", spy)
    p = LoopParams(detector="oracle", oracle=OracleParams(pixel_sigma_px=1.0), seed=2)
    dets, _ = detect_run(small_run, p, None, progress=False)
    cut = cl.run_backend("gtsam", small_run, dets, p, progress=False)
    full = cl.run_backend("gtsam", small_run, dets, replace(p, resolve_max_short_range_m=None,
                                                            resolve_min_ranged_fraction=None), progress=False)
    assert full.metrics["landmarks"] >= 2, full.metrics
    assert shortest["id"] in full.landmarks and shortest["id"] not in cut.landmarks, (shortest, sorted(cut.landmarks))
    assert sorted(cut.landmarks) == sorted(set(full.landmarks) - {shortest["id"]}), (sorted(cut.landmarks),
                                                                                     sorted(full.landmarks))
    assert cut.metrics["unresolved_landmarks"] == 1 and full.metrics["unresolved_landmarks"] == 0
    assert cut.metrics["landmarks"] == full.metrics["landmarks"] - 1, (cut.metrics, full.metrics)
    np.testing.assert_allclose(cut.poses, full.poses, err_msg="the trajectory changed with the map's limit")
    ekf = cl.run_backend("ekf", small_run, dets, p, progress=False)
    assert ekf.metrics["unresolved_landmarks"] == 0, ekf.metrics
