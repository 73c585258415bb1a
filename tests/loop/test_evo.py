"""evo reads the written trajectories as they are: its APE equals the report's ATE."""

import json

import pytest

from trunkslam._closed_loop import LoopParams, closed_loop


def test_evo_ape_on_the_written_tum_files_equals_the_report_ate(small_run, tmp_path):
    pytest.importorskip("evo")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    closed_loop(small_run, LoopParams(), tmp_path / "out", progress=False)
    for name in ("ekf", "gtsam"):
        d = tmp_path / "out" / name
        ref = file_interface.read_tum_trajectory_file(str(d / "ground_truth.tum"))
        est = file_interface.read_tum_trajectory_file(str(d / "trajectory.tum"))
        ref, est = sync.associate_trajectories(ref, est, max_diff=1e-3)
        assert est.num_poses == small_run.n_frames, (est.num_poses, small_run.n_frames)
        est.align_origin(ref)                       # evo_ape tum GT EST --align_origin: the first poses anchored
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        got = ape.get_statistic(metrics.StatisticsType.rmse)
        want = json.loads((d / "metrics.json").read_text())["ate_rmse_m"]
        assert abs(got - want) < 1e-3, (name, got, want)
