from types import SimpleNamespace

import numpy as np

from trunkslam._closed_loop import BackendRun
from trunkslam._report import landmark_errors


def _tree(tid, x, y, kind="tree"):
    return SimpleNamespace(tree_id=tid, x=x, y=y, kind=kind)


def test_landmark_errors_split_the_map_error_worst_first():
    run = SimpleNamespace(trees=[_tree(0, 0.0, 0.0), _tree(1, 10.0, 0.0), _tree(2, 0.0, 10.0),
                                 _tree(9, 5.0, 5.0, kind="lamp_post")])
    cov = np.diag([0.04, 0.01])
    landmarks = {3: ((0.1, 0.0), cov), 4: ((10.0, 0.5), cov), 5: ((3.0, 10.0), cov)}
    r = BackendRun("gtsam", np.zeros((1, 3)), landmarks, {3: 12, 4: 30, 5: 7}, None, {}, {3: 0, 4: 1}, 0.0)
    rows = landmark_errors(run, r)
    got = [(x["landmark_id"], x["tree_id"], x["nearest_tree_id"], round(x["error_m"], 6)) for x in rows]
    want = [(5, None, 2, 3.0), (4, 1, 1, 0.5), (3, 0, 0, 0.1)]     # the lamp post is not a tree
    assert got == want, (got, want)
    assert abs(rows[0]["sigma_m"] - 0.2) < 1e-12 and rows[1]["n_obs"] == 30, rows


def test_frame_strip_has_gaps_titles_and_a_legend(small_run, tmp_path):
    import cv2

    from trunkslam._closed_loop import LoopParams, detect_run
    from trunkslam._report import plot_frame_strip

    dets, _ = detect_run(small_run, LoopParams(detector="oracle"), None, progress=False)
    p = plot_frame_strip(tmp_path / "frames.png", small_run, dets)
    img = cv2.imread(str(p))
    H, W = img.shape[:2]
    assert 1300 < W < 1500 and 600 < H < 1000, (W, H)               # 3 x 2 tiles at 4.2 in and 110 dpi
    white = np.all(img > 250, axis=2)
    rows_band = slice(int(0.15 * H), int(0.45 * H))                 # through the first row of tiles
    gap_cols = np.flatnonzero(white[rows_band].all(axis=0))
    inner = gap_cols[(gap_cols > 0.2 * W) & (gap_cols < 0.8 * W)]
    assert len(inner) >= 2 and inner.max() - inner.min() > 0.2 * W, inner   # two white gaps between tiles
    bottom = ~white[int(0.95 * H):]                                 # the legend's marks and text
    assert bottom.sum() > 200, bottom.sum()


def test_sweep_plot_has_a_title(tmp_path, monkeypatch):
    import matplotlib.axes

    from trunkslam._sweep import _plot

    titles = []
    real = matplotlib.axes.Axes.set_title
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title",
                        lambda self, t, *a, **k: (titles.append(t), real(self, t, *a, **k))[1])
    rows = [{"scene": "park", "detector": "oracle", "backend": b, "pixel_sigma_px": px, "seed": s,
             "ate_rmse_m": 0.1 * px, "odometry_ate_rmse_m": 0.5} for b in ("ekf", "gtsam") for px in (0.5, 1.0)
            for s in (1, 2)]
    _plot(tmp_path / "sweep.png", rows)
    assert (tmp_path / "sweep.png").stat().st_size > 0
    assert titles == ["Sweep: ATE against pixel noise, mean over 2 seeds (legend: scene, detector, back end)"], titles
