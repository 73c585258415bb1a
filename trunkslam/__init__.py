"""trunkslam: tree trunks as landmarks for robots.

The distribution's code lives in the top-level packages ``landmarks`` (the trunk detector),
``sim`` (the MuJoCo forest simulator), ``slam`` (EKF and factor-graph back ends, the closed loop)
and ``scenes`` (built-in scene specs). This package only holds the ``trunkslam`` command.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
