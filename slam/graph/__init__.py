"""The factor-graph back end (gtsam iSAM2): the online graph and its end-of-run stages."""

from slam.graph._slam import GraphSlam

__all__ = ["GraphSlam"]
