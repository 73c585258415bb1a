"""The Victoria Park plot of ``trunkslam victoria`` (``victoria.png``): trajectory and map over the reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_victoria"]


def plot_victoria(path, reference_poses, reference_landmarks, poses, landmarks, tree_of=None, bad_trees=(),
                  title="") -> Path:
    """Victoria Park: a back end's trajectory and map over the reference solution, and its position error.

    Parameters
    ----------
    path : str or Path
        The PNG to write.
    reference_poses : ndarray, shape (N, 3)
        The reference trajectory (x, y, theta), one row per pose of the file.
    reference_landmarks : dict
        ``{file tree id: (x, y)}`` of the reference.
    poses : ndarray, shape (N, 3)
        The back end's trajectory, on the same poses.
    landmarks : dict
        ``{landmark id: (xy, covariance)}`` as in ``Estimate.landmarks``.
    tree_of : dict, optional
        ``{landmark id: file tree id}``: a line joins each landmark to that tree (the metrics' 2 m matching,
        or in auto mode the tree most of its sightings are of).
    bad_trees : iterable of int
        Trees the association merged with another or split (auto mode); drawn in red, and so are the
        landmarks ``tree_of`` gives them.
    title : str
        The figure's title.

    Returns
    -------
    Path
        ``path``.

    Notes
    -----
    Left: the reference trajectory and trees, the estimated trajectory and landmarks. Right: the position error
    |t_k - t_k^ref| along the file on a log scale (dead reckoning ends 155 m RMS from the reference, a good run
    within a few metres).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    R = np.asarray(reference_poses, dtype=float)
    E = np.asarray(poses, dtype=float)
    if R.ndim != 2 or R.shape[1] != 3 or E.shape != R.shape:
        raise ValueError(f"poses: expected two (N, 3) arrays of the same shape (the estimate and the reference), got "
                         f"{E.shape} and {R.shape}")
    tree_of = dict(tree_of or {})
    bad = {int(t) for t in bad_trees}
    unknown = {t for t in tree_of.values() if t not in reference_landmarks}
    if unknown:
        raise ValueError(f"tree_of: tree ids not in reference_landmarks: {sorted(unknown)[:5]}")
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(14, 6), dpi=100, gridspec_kw={"width_ratios": [1.4, 1]})
    ax.plot(R[:, 0], R[:, 1], color="black", lw=0.8, label="reference (iSAM2 + batch LM)")
    ax.plot(E[:, 0], E[:, 1], color="tab:blue", lw=0.8, alpha=0.8, label="estimate")
    ids = sorted(reference_landmarks)
    T = np.array([reference_landmarks[j] for j in ids], dtype=float).reshape(-1, 2)
    good_t = [i for i, j in enumerate(ids) if j not in bad]
    bad_t = [i for i, j in enumerate(ids) if j in bad]
    ax.scatter(T[good_t, 0], T[good_t, 1], s=30, facecolors="none", edgecolors="green", label="reference trees")
    if bad_t:
        ax.scatter(T[bad_t, 0], T[bad_t, 1], s=45, facecolors="none", edgecolors="red",
                   label=f"trees merged or split ({len(bad_t)})")
    if landmarks:
        lids = sorted(landmarks)
        L = np.array([landmarks[lid][0] for lid in lids], dtype=float)
        is_bad = np.array([tree_of.get(lid) in bad for lid in lids])
        ax.scatter(L[~is_bad, 0], L[~is_bad, 1], s=12, marker="x", color="tab:blue", label="landmarks")
        if is_bad.any():
            ax.scatter(L[is_bad, 0], L[is_bad, 1], s=16, marker="x", color="red", label="landmarks of those trees")
        for lid, xy in zip(lids, L):
            if lid in tree_of:
                t = np.asarray(reference_landmarks[tree_of[lid]], dtype=float)
                ax.plot([xy[0], t[0]], [xy[1], t[1]], color="red" if tree_of[lid] in bad else "tab:blue", lw=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    err = np.hypot(E[:, 0] - R[:, 0], E[:, 1] - R[:, 1])
    ax_err.semilogy(np.arange(len(err)), np.maximum(err, 1e-3), color="tab:blue", lw=0.8)
    ax_err.set_xlabel("pose index")
    ax_err.set_ylabel("position error against the reference (m)")
    ax_err.set_title(f"RMS {float(np.sqrt(np.mean(err ** 2))):.3f} m, final {float(err[-1]):.3f} m", fontsize=9)
    ax_err.grid(alpha=0.3, which="both")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
