"""The EKF back end: the filter, EKF-SLAM with the association, and the inverse-depth EKF with known association."""

from slam.ekf._filter import SlamEKF
from slam.ekf._inverse import InverseDepthEKF, InverseDepthEkfSlam, resolve_inverse_depth
from slam.ekf._slam import EkfSlam

__all__ = ["SlamEKF", "EkfSlam", "InverseDepthEKF", "InverseDepthEkfSlam", "resolve_inverse_depth"]
