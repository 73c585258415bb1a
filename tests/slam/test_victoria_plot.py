"""victoria.png (slam.datasets.plot_victoria) and the bad trees it marks (slam.datasets.association_score)."""

import numpy as np
import pytest

from slam.datasets import plot_victoria
from slam.datasets import association_score


def test_association_score_names_the_merged_and_split_trees():
    file_ids = {0: 1, 1: 1, 2: 2, 3: 3, 4: 4, 5: 4}
    assigned = {0: 10, 1: 11, 2: 12, 3: 12, 4: 13, 5: 13}        # tree 1 split, trees 2 and 3 merged, 4 good
    s = association_score(file_ids, assigned)
    assert s["bad_tree_ids"] == [1, 2, 3], s
    assert (s["merged_trees"], s["split_trees"], s["bad_trees"]) == (2, 1, 3), s


def _world(n=200):
    a = np.linspace(0, 2 * np.pi, n)
    ref = np.column_stack([20 * np.cos(a), 20 * np.sin(a), a + np.pi / 2])
    est = ref + np.column_stack([0.5 * np.sin(3 * a), 0.3 * np.cos(2 * a), np.zeros(n)])
    trees = {j: np.array([25 * np.cos(j), 25 * np.sin(j)]) for j in range(6)}
    lms = {100 + j: (xy + 0.2, 0.04 * np.eye(2)) for j, xy in trees.items()}
    return ref, est, trees, lms


def test_plot_victoria_writes_a_png_of_both_panels(tmp_path):
    import matplotlib.image as mpimg
    ref, est, trees, lms = _world()
    tree_of = {100 + j: j for j in trees}
    out = plot_victoria(tmp_path / "victoria.png", ref, trees, est, lms, tree_of, bad_trees=[2, 3], title="test")
    assert out == tmp_path / "victoria.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(out)
    assert img.shape[:2] == (600, 1400), img.shape                # 14 x 6 inches at 100 dpi
    r, g, b = (img[:, :, i] for i in range(3))
    blue = (b > r + 0.25) & (b > 0.5)                              # tab:blue: the estimate (left), its error (right)
    red = (r > 0.8) & (g < 0.3) & (b < 0.3)                        # the bad trees and their landmarks
    n_left, n_right, n_red = int(blue[:, :700].sum()), int(blue[:, 700:].sum()), int(red[:, :700].sum())
    assert n_left > 500 and n_right > 500, f"blue pixels left {n_left}, right {n_right}: expected > 500 in each panel"
    assert n_red > 50 and not red[:, 700:].any(), \
        f"red pixels {n_red} in the map, {int(red[:, 700:].sum())} in the error panel: expected > 50 and 0"


def test_plot_victoria_refuses_mismatched_inputs(tmp_path):
    ref, est, trees, lms = _world()
    with pytest.raises(ValueError, match=r"poses: expected two \(N, 3\) arrays of the same shape"):
        plot_victoria(tmp_path / "a.png", ref, trees, est[:-1], lms)
    with pytest.raises(ValueError, match=r"poses: expected two \(N, 3\) arrays of the same shape"):
        plot_victoria(tmp_path / "a.png", ref[:, :2], trees, est[:, :2], lms)
    with pytest.raises(ValueError, match=r"tree_of: tree ids not in reference_landmarks: \[99\]"):
        plot_victoria(tmp_path / "a.png", ref, trees, est, lms, tree_of={100: 99})
