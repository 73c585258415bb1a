"""The live view of a run (``trunkslam run --view``, ``--view-save FILE.rrd``) through the Rerun SDK.

While the loop runs, each frame goes to the viewer with its detections (side contours and base points)
as soon as it is detected; when a back end has finished, its trajectory (pose by pose on the same
``frame`` timeline) and its landmarks with their 2-sigma ellipses follow. The true trees and the true
path are shown when the run has them. ``rerun-sdk`` is the optional extra ``view``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["INSTALL", "require_rerun", "ellipse_points", "RerunView"]

INSTALL = "pip install 'trunkslam[view]' (or pip install rerun-sdk)"

_COLOURS = {"ekf": (230, 120, 20), "gtsam": (30, 110, 230), "truth": (20, 20, 20), "odometry": (150, 150, 150)}


def require_rerun():
    """The ``rerun`` module; a RuntimeError naming the install command when the extra is missing."""
    try:
        import rerun
    except ImportError:
        raise RuntimeError(f"--view: the live view needs the Rerun SDK, which is not installed: {INSTALL}") from None
    return rerun


def ellipse_points(xy, cov, n_sigma: float = 2.0, n: int = 48) -> np.ndarray:
    """(n + 1, 2) points of the ``n_sigma`` ellipse of a 2-D Gaussian, closed (the last point is the first).

    The axes are the eigenvectors of ``cov``, of half-lengths ``n_sigma`` times the square roots of its
    eigenvalues.
    """
    w, V = np.linalg.eigh(0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T))
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    unit = np.column_stack([np.cos(a), np.sin(a)]) * (n_sigma * np.sqrt(np.clip(w, 0.0, None)))
    return np.asarray(xy, float)[None, :] + unit @ V.T


class RerunView:
    """A Rerun recording of one run.

    Parameters
    ----------
    spawn : bool
        Start a Rerun viewer and stream to it.
    save : path, optional
        Write the recording to this ``.rrd`` file (with ``spawn``, as well).
    name : str
        The recording's name.
    """

    def __init__(self, spawn: bool = True, save=None, name: str = "trunkslam"):
        rr = require_rerun()
        if not spawn and save is None:
            raise ValueError("view: give spawn=True or a file to save the recording to")
        self.rr = rr
        self.rec = rr.RecordingStream(name)
        if spawn and save is not None:
            rr.spawn(connect=False)
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(save)))
        elif spawn:
            self.rec.spawn()
        else:
            self.rec.save(str(save))
        self.save = None if save is None else Path(save)

    def _time(self, k: int, t: float) -> None:
        self.rec.set_time("frame", sequence=int(k))
        self.rec.set_time("time", duration=float(t))

    def start(self, run) -> None:
        """The parts known before the loop: the true trees and the true path, when the run has them."""
        rr = self.rr
        if run.trees is not None:
            xy = np.array([[t.x, t.y] for t in run.trees if t.kind == "tree"], float).reshape(-1, 2)
            self.rec.log("world/trees", rr.Points2D(xy, radii=0.25, colors=(40, 140, 40)), static=True)
        if run.poses is not None:
            self.rec.log("world/truth", rr.LineStrips2D([run.poses[:, :2]], colors=_COLOURS["truth"], radii=0.03),
                         static=True)

    def frame(self, k: int, run, rgb, det) -> None:
        """Frame k (RGB, or None to read it from the run) and its detections."""
        rr = self.rr
        self._time(k, run.times[k])
        self.rec.log("camera/image", rr.Image(run.frame(k) if rgb is None else rgb))
        if det.trunks is not None:
            strips = [np.asarray(s, float) for t in det.trunks for s in (t.left, t.right) if len(s) > 1]
            colours = [c for t in det.trunks for c, s in (((255, 40, 40), t.left), ((40, 120, 255), t.right))
                       if len(s) > 1]
            self.rec.log("camera/image/sides", rr.LineStrips2D(strips, colors=colours, radii=1.0))
        self.rec.log("camera/image/bases", rr.Points2D(np.asarray(det.bases, float).reshape(-1, 2),
                                                        colors=(255, 230, 0), radii=3.0))

    def backend(self, name: str, run, result) -> None:
        """A finished back end: its trajectory frame by frame, then its landmarks with 2-sigma ellipses."""
        rr = self.rr
        colour = _COLOURS.get(name, (200, 0, 200))
        P = np.asarray(result.poses, float)
        for k in range(len(P)):
            self._time(k, run.times[k])
            self.rec.log(f"world/{name}/path", rr.LineStrips2D([P[:k + 1, :2]], colors=colour, radii=0.03))
            self.rec.log(f"world/{name}/pose", rr.Arrows2D(origins=P[k:k + 1, :2], colors=colour,
                                                          vectors=[[math.cos(P[k, 2]), math.sin(P[k, 2])]]))
        lids = sorted(result.landmarks)
        xy = np.array([result.landmarks[i][0] for i in lids], float).reshape(-1, 2)
        rings = [ellipse_points(result.landmarks[i][0], result.landmarks[i][1]) for i in lids]
        self.rec.log(f"world/{name}/landmarks", rr.Points2D(xy, colors=colour, radii=0.15,
                                                            labels=[str(i) for i in lids]))
        self.rec.log(f"world/{name}/landmarks/ellipses", rr.LineStrips2D(rings, colors=colour, radii=0.02))

    def close(self) -> None:
        """Flush the recording (and close the file)."""
        self.rec.flush()
        if self.save is not None:
            self.rec.disconnect()
