"""The consistency verdict in the run's report and on stderr."""

from types import SimpleNamespace

from trunkslam._report import consistency_lines, consistency_warnings


def _result(**verdicts):
    """A loop result whose back ends carry only the verdict's metrics."""
    backends = {}
    for name, (verdict, s, nees) in verdicts.items():
        m = {"consistency": verdict, "residual_chi2_per_dof": s, "residual_dof": 900, "residual_chi2_upper": 3.3,
             "nees_pose_mean": nees, "nees_pose_upper": 11.34 if nees == nees else float("nan"),
             "consistency_reasons": [] if verdict == "consistent" else [f"residuals {s:.2f} above 3.30"]}
        backends[name] = SimpleNamespace(metrics=m)
    return SimpleNamespace(backends=backends)


def test_report_and_stderr_name_the_inconsistent_back_end_with_its_figures():
    r = _result(ekf=("consistent", 0.9, 2.5), gtsam=("inconsistent", 14.2, float("nan")))
    lines = consistency_lines(r)
    print("\n".join(lines))
    assert lines[0].startswith("- `ekf`: consistent") and "0.90 per degree of freedom" in lines[0], lines[0]
    assert "NEES 2.50 (bound 11.34)" in lines[0], lines[0]
    assert "INCONSISTENT" in lines[1] and "14.20" in lines[1] and "NEES" not in lines[1], lines[1]
    warn = consistency_warnings(r)
    assert len(warn) == 1 and warn[0].startswith("warning: gtsam:") and "14.20 above 3.30" in warn[0], warn


def test_no_warning_when_every_back_end_is_consistent():
    assert consistency_warnings(_result(ekf=("consistent", 1.0, 3.0), gtsam=("consistent", 1.1, 3.1))) == []
