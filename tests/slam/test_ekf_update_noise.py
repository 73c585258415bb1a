"""EkfParams.update_noise: the EKF's R from the association noise, and the EKF's own
settings on Victoria Park (SlamParams.victoria_park(backend="ekf"))."""

import dataclasses

import numpy as np
import pytest

from slam import AssociationParams, CandidateParams, EkfParams, GateParams, Observation, SlamParams, make_backend


def _known_params(update_noise="stated", gates=None):
    ap = AssociationParams(mode="known", candidates=CandidateParams(min_views_range=1),
                           gates=GateParams(**(gates or {})))
    p = SlamParams.ranged(ap)
    return dataclasses.replace(p, ekf=dataclasses.replace(p.ekf, update_noise=update_noise))


def _two_frames(params, out=None):
    """Landmark 0 inserted at frame 0 (ranged sighting), matched at frame 1: return the back end (``out``
    gets the expected covariance after the match, P - P H^T (H P H^T + R)^-1 H P with the R asked for)."""
    b = make_backend("ekf", params, landmark_ids=[0])
    b.update([Observation(0.3, 0.2, 8.0, 0.6, 0)])
    b.predict((1.0, 0.0, 0.0))
    if out is not None:
        c = b.kf.index[0]
        cols = np.array([0, 1, 2, c, c + 1])
        H = np.zeros((2, b.kf.n))
        H[:, cols] = b.kf.observation_jacobian(cols, True)
        P = b.kf.P.copy()
        R = np.diag(np.square(out["sigmas"]))
        out["P"] = P - P @ H.T @ np.linalg.solve(H @ P @ H.T + R, H @ P)      # P - P H^T S^-1 H P
    b.update([Observation(0.34, 0.2, 7.1, 0.6, 0)])
    return b


def test_association_noise_sets_the_update_R():
    """With gate sigmas set, "association" updates with them (R = diag(0.01^2, 0.05^2)), "stated" with the
    observation's (0.2 rad, 0.6 m); the covariance after the match is the Kalman update with that R."""
    gate = dict(sigma_bearing_rad=0.01, sigma_range_m=0.05)
    for mode, sigmas in (("stated", (0.2, 0.6)), ("association", (0.01, 0.05))):
        out = {"sigmas": sigmas}
        b = _two_frames(_known_params(mode, gates=gate), out)
        print(mode, "R", np.diag(b.kf.R), "pose sigma", np.sqrt(np.diag(b.kf.P[:3, :3])))
        np.testing.assert_allclose(np.diag(b.kf.R), np.square(sigmas), rtol=1e-12)
        np.testing.assert_allclose(b.kf.P, out["P"], rtol=1e-7, atol=1e-12)


def test_association_noise_without_gate_sigmas_is_the_stated_noise():
    """No gates.sigma_*: "association" gives the same state and covariance as "stated" to the last bit."""
    a = _two_frames(_known_params())
    b = _two_frames(_known_params("association"))
    np.testing.assert_array_equal(a.kf.x, b.kf.x)
    np.testing.assert_array_equal(a.kf.P, b.kf.P)


def test_bad_update_noise_raises():
    with pytest.raises(ValueError, match="EkfParams.update_noise: expected 'stated' or 'association'"):
        EkfParams(update_noise="file")
    from slam.ekf import InverseDepthEkfSlam
    with pytest.raises(ValueError, match="ekf.update_noise: the inverse-depth EKF"):
        InverseDepthEkfSlam(SlamParams(association=AssociationParams(mode="known"),
                                       ekf=EkfParams(update_noise="association")))


@pytest.mark.slow
def test_victoria_ekf_auto_settings_on_poses_3000_to_4500():
    """Poses 3000-4499 of Victoria Park (the densest part; about 3.5 s): the EKF's own settings split no tree
    and merge only the two pairs of trees under 1.0 m apart (4 bad); the settings without them (the file's
    noise in the updates, 2 ranged views) left 19 bad (12 merged, 13 split)."""
    from slam.datasets import association_score, load_victoria, run_victoria
    d = load_victoria()
    k0, n = 3000, 1500
    d = dataclasses.replace(d, file_pose_ids=d.file_pose_ids[k0:k0 + n], odometry=d.odometry[k0:k0 + n - 1],
                            odometry_cov=d.odometry_cov[k0:k0 + n - 1], observations=d.observations[k0:k0 + n])
    scores = {}
    for backend in (None, "ekf"):
        r = run_victoria(d, "ekf", "auto", params=SlamParams.victoria_park("auto", backend=backend))
        s = association_score(r["file_ids"], r["assignments"])
        s.pop("majority")
        scores[backend] = s
        print("victoria_park backend", backend, s)
    assert scores["ekf"]["split_trees"] == 0 and scores["ekf"]["bad_trees"] <= 4, scores["ekf"]
    assert scores["ekf"]["trees_mapped"] >= 45, scores["ekf"]
    assert scores[None]["bad_trees"] >= 12, scores[None]
