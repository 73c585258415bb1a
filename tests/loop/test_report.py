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
