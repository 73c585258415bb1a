"""EKF-SLAM with its own association whose landmarks promoted with widths start in inverse depth.

A candidate track whose sightings carry angular widths is promoted with the joint solution of its bearings,
widths and the diameter prior (:class:`slam.ekf.EkfSlam`, Notes 5). Its depth is known from the widths only
to the prior's spread, so the point is far from Gaussian in (x, y) along the ray; it enters as (anchor,
direction, inverse depth, ln D) at the promoting pose (Civera, Davison and Montiel 2008, in 2-D) and is
converted to (x, y) once its depth is linear enough, as with known association (:mod:`slam.ekf._inverse`).
"""

from __future__ import annotations

import numpy as np

from slam._params import InverseDepthParams, SlamParams
from slam._types import Estimate
from slam.ekf._inverse import InverseDepthEKF
from slam.ekf._slam import EkfSlam

__all__ = ["InverseDepthOwnEkfSlam"]


class InverseDepthOwnEkfSlam(EkfSlam):
    """:class:`slam.ekf.EkfSlam` with its own association whose landmarks promoted with widths start in
    inverse depth (own association on bearing-only streams with the diameter state,
    :func:`slam.ekf.resolve_inverse_depth`).

    Parameters
    ----------
    params : SlamParams
        As for :class:`slam.ekf.EkfSlam`; own association ("auto"), bearing-only (``use_range`` False), the
        stated noise (``EkfParams.update_noise`` "stated"), ``EkfParams.diameter`` set.
    landmark_ids : iterable of int, optional
        As for :class:`slam.ekf.EkfSlam`.
    inverse : InverseDepthParams, optional
        None (default): ``params.ekf.inverse_depth``.

    Notes
    -----
    As :class:`slam.ekf.EkfSlam`, with:

    1. A landmark inserted relative to the current pose with ln D (EkfSlam Notes, 3 and 5) enters as
       y = (a, phi, rho, ln D) anchored at the current pose, from the joint solution (l, ln D) and its
       covariance relative to the pose (:meth:`InverseDepthEKF.add_inverse_relative`). Landmarks without
       widths, or initialised from cloned poses, enter as (x, y).
    2. The associator sees an inverse-depth landmark as the point a + m(phi) / rho with covariance
       J P_yy J^T (and J P_ry^T with the pose); its log-width gate uses its ln D with the covariance with
       the pose and that point.
    3. A matched sighting of an inverse-depth landmark is the bearing update and then the log-width update of
       :class:`InverseDepthEKF`; of an (x, y) landmark, that of :class:`EkfSlam`.
    4. After the frame every inverse-depth landmark whose linearity index is below ``convert_linearity`` is
       converted to (x, y) (:meth:`InverseDepthEKF.convert`); ``finalize`` converts the rest before pruning.
    5. ``estimate`` lists the unconverted landmarks as the points a + m / rho with J P_yy J^T: their depth
       already has the widths' and the prior's information.
    """

    def __init__(self, params: SlamParams, landmark_ids=None, inverse: InverseDepthParams | None = None):
        if inverse is None:
            inverse = params.ekf.inverse_depth
        if not isinstance(inverse, InverseDepthParams):
            raise TypeError(f"inverse: expected InverseDepthParams, got {type(inverse).__name__}")
        if params.stream.use_range:
            raise ValueError("params.stream.use_range: inverse depth with own association is for bearing-only "
                             "streams; use make_backend('ekf', ...) with ranges")
        if params.association.mode != "auto":
            raise ValueError(f"params.association.mode: expected 'auto' (own association), got "
                             f"{params.association.mode!r}; use make_backend('ekf', ...)")
        if params.ekf.update_noise != "stated":
            raise ValueError(f"params.ekf.update_noise: inverse depth with own association updates with the "
                             f"stated sigmas only, got {params.ekf.update_noise!r}")
        if params.ekf.diameter is None:
            raise ValueError("params.ekf.diameter: inverse depth with own association needs the diameter state "
                             "(DiameterParams); with None use EkfSlam")
        self.inv = inverse
        super().__init__(params, landmark_ids)
        kf = InverseDepthEKF(np.asarray(params.stream.initial_pose, dtype=float), self.kf.P.copy(), self.linearisation)
        kf.min_rho = inverse.min_inverse_depth
        self.kf = kf
        self.conversions = 0

    def _in_filter(self, lid) -> bool:
        return lid in self.kf.index or lid in self.kf.inverse

    def _add_with_diameter(self, lid, s, P):
        """Notes, 1."""
        self.kf.add_inverse_relative(lid, s, P)

    def _landmark_table(self):
        """As :meth:`EkfSlam._landmark_table`, with the inverse-depth landmarks as points (Notes, 2)."""
        kf = self.kf
        out = super()._landmark_table()
        for lid in kf.inverse:
            p, J, cols = kf.inverse_point(lid)
            out[lid] = (p, J @ kf.P[np.ix_(cols, cols)] @ J.T, kf.P[:3, cols] @ J.T)
        return out

    def _diameter_table(self):
        """As :meth:`EkfSlam._diameter_table`, the cross-covariance of an inverse-depth landmark's ln D with
        its point through J (Notes, 2)."""
        kf = self.kf
        out = dict(self.assoc.log_diameters())
        for lid, cd in kf.diameter.items():
            if lid in kf.index:
                c = kf.index[lid]
                cross = kf.P[cd, [0, 1, 2, c, c + 1]].copy()
            else:
                _, J, cols = kf.inverse_point(lid)
                cross = np.r_[kf.P[cd, [0, 1, 2]], kf.P[cd, cols] @ J.T]
            out[lid] = (float(kf.x[cd, 0]), float(kf.P[cd, cd]), cross)
        return out

    def _update_match(self, lid, o):
        """Notes, 3."""
        kf = self.kf
        if lid not in kf.inverse:
            super()._update_match(lid, o)
            return
        kf.update_inverse(0, lid, o)
        if o.angular_width is not None:
            kf.update_inverse_width(0, lid, o.angular_width, self._diam_R)

    def update(self, observations) -> list:
        """As :meth:`EkfSlam.update`, then the conversions to (x, y) (Notes, 4)."""
        out = super().update(observations)
        kf = self.kf
        if self.inv.convert_linearity > 0:
            for lid in [lid for lid in kf.inverse if kf.linearity(lid) < self.inv.convert_linearity]:
                kf.convert(lid)
                self.conversions += 1
        return out

    def estimate(self, pose_covariances: bool = True) -> Estimate:
        """As :meth:`EkfSlam.estimate`, plus the unconverted landmarks (Notes, 5)."""
        est = super().estimate(pose_covariances)
        kf = self.kf
        for lid in kf.inverse:
            p, J, cols = kf.inverse_point(lid)
            est.landmarks[lid] = (p.copy(), J @ kf.P[np.ix_(cols, cols)] @ J.T)
        return est

    def finalize(self) -> None:
        """Convert the remaining inverse-depth landmarks, then as :meth:`EkfSlam.finalize` (Notes, 4)."""
        for lid in list(self.kf.inverse):
            self.kf.convert(lid)
        super().finalize()
