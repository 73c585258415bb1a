"""The EKF back end: the filter, EKF-SLAM with the association, and the inverse-depth EKF (known and own association)."""

from slam.ekf._filter import SlamEKF
from slam.ekf._inverse import InverseDepthEKF, InverseDepthEkfSlam, resolve_inverse_depth
from slam.ekf._inverse_own import InverseDepthOwnEkfSlam
from slam.ekf._slam import EkfSlam

__all__ = ["SlamEKF", "EkfSlam", "InverseDepthEKF", "InverseDepthEkfSlam", "InverseDepthOwnEkfSlam",
           "resolve_inverse_depth"]
