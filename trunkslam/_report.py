"""The closed-loop report: a Markdown metrics table and the PNG plots a person would rather look at.

- ``trajectory.png``: truth, odometry alone and each back end over the true trees, with the mapped
  landmarks and their 2-sigma covariance ellipses.
- ``position_error.png``: position error of each back end and of odometry along the run.
- ``frames.png``: a few frames with their detections drawn (trunk sides, a diamond at each base) and a
  legend.

A recorded sequence (:func:`write_sequence_report`) has no true trees, and may have no ground truth: its
report holds the trajectory errors only when a ground truth was given, and the detections per frame
(``detections.png``) in place of the detector's score.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["consistency_lines", "consistency_warnings", "metrics_table", "landmark_errors", "landmark_table", "write_report", "write_sequence_report",
           "plot_trajectories", "plot_position_error", "plot_frame_strip", "plot_detections_per_frame"]

_COLOURS = {"truth": "black", "odometry": "tab:gray", "ekf": "tab:blue", "gtsam": "tab:red"}


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.{digits}f}"


def consistency_lines(result) -> list[str]:
    """One line per back end: "consistent" or "INCONSISTENT: the estimate diverged or its noise model is
    wrong", with the residual statistic, the NEES and their bounds (``slam.consistency``)."""
    lines = []
    for name, r in result.backends.items():
        m = r.metrics
        if "consistency" not in m:
            continue
        figures = (f"residuals {_fmt(m['residual_chi2_per_dof'], 2)} per degree of freedom "
                   f"({m['residual_dof']} dof, bound {_fmt(m['residual_chi2_upper'], 2)})")
        if math.isfinite(float(m.get("nees_pose_upper", float("nan")))):
            figures += f", mean pose NEES {_fmt(m['nees_pose_mean'], 2)} (bound {_fmt(m['nees_pose_upper'], 2)})"
        if m["consistency"] == "consistent":
            lines.append(f"- `{name}`: consistent: {figures}.")
        else:
            lines.append(f"- `{name}`: **INCONSISTENT: the estimate diverged or its noise model is wrong; do not "
                         f"trust its trajectory and map**: {figures}.")
    return lines


def consistency_warnings(result) -> list[str]:
    """The warning lines of the back ends whose run is inconsistent (for stderr)."""
    return [f"warning: {name}: the estimate is inconsistent with its noise model ("
            + "; ".join(r.metrics.get("consistency_reasons", [])) + "); its trajectory and map are not to be trusted"
            for name, r in result.backends.items() if r.metrics.get("consistency") == "inconsistent"]


def metrics_table(result) -> str:
    """The metrics of every back end and the detector's scores as a Markdown table."""
    rows = [("ATE RMSE, anchored (m)", "ate_rmse_m"), ("ATE RMSE, SE(2)-aligned (m)", "ate_rmse_aligned_m"),
            ("RPE (m per m)", "rpe_trans_per_m"), ("map RMSE (m)", "map_rmse_m"), ("landmarks", "landmarks"),
            ("spurious landmarks", "spurious_landmarks"), ("unresolved landmarks", "unresolved_landmarks"),
            ("trees seen", "trees_seen"),
            ("trees mapped", "trees_mapped"), ("odometry-only ATE (m)", "odometry_ate_rmse_m"),
            ("mean pose NEES", "nees_pose_mean"), ("back-end ms per frame", "ms_per_step"),
            ("distance (m)", "distance_m")]
    names = list(result.backends)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, key in rows:
        lines.append(f"| {label} | " + " | ".join(_fmt(result.backends[n].metrics.get(key)) for n in names) + " |")
    s = result.detector_score
    lines += ["", f"Detector `{s.get('method')}` on this run: N = {s.get('N')}, C = {s.get('C')}, "
              f"F = {s.get('F')}, M = {s.get('M')}, recall = {_fmt(s.get('recall'))}, "
              f"false alarm = {_fmt(s.get('false_alarm'))}"
              + (f", clean = {s.get('clean')} of {s.get('C')}" if "clean" in s else "") + "."]
    t = result.timings_ms
    lines += ["", "Time per stage (median ms per frame): "
              + ", ".join(f"{k.replace('_ms_per_frame', '')} {_fmt(v, 1)}" for k, v in t.items()
                          if k.endswith("_ms_per_frame")) + "."]
    return "\n".join(lines)


def landmark_errors(run, backend_run) -> list[dict]:
    """Every mapped landmark of one back end with the tree it was matched to and its error, worst first.

    Parameters
    ----------
    run : sim.Run
        Ground truth (trees).
    backend_run : BackendRun
        One back end's result (``landmarks``, ``match`` from ``slam.evaluate_run``, ``n_obs``).

    Returns
    -------
    list of dict
        Keys landmark_id, tree_id (the matched tree, None for a spurious landmark), nearest_tree_id,
        error_m (to the matched tree, else to the nearest one), n_obs, sigma_m (major-axis standard
        deviation of the landmark's covariance). Sorted by error_m, largest first: the landmarks that make
        the map RMSE.
    """
    trees = [t for t in run.trees if t.kind == "tree"]
    if not trees:
        return []
    T = np.array([[t.x, t.y] for t in trees], dtype=float)
    ids = [int(t.tree_id) for t in trees]
    by_id = dict(zip(ids, T))
    rows = []
    for lid, (xy, cov) in backend_run.landmarks.items():
        xy = np.asarray(xy, dtype=float)
        d = np.hypot(*(T - xy).T)
        j = int(np.argmin(d))
        tid = backend_run.match.get(lid)
        err = float(np.hypot(*(by_id[tid] - xy))) if tid is not None else float(d[j])
        sig = float(math.sqrt(max(np.linalg.eigvalsh(np.asarray(cov, dtype=float)).max(), 0.0)))
        rows.append({"landmark_id": int(lid), "tree_id": None if tid is None else int(tid),
                     "nearest_tree_id": ids[j], "error_m": err, "n_obs": int(backend_run.n_obs.get(lid, 0)),
                     "sigma_m": sig})
    rows.sort(key=lambda r: -r["error_m"])
    return rows


def landmark_table(run, result, n: int = 8) -> str:
    """Markdown table of the ``n`` worst landmarks of each back end (:func:`landmark_errors`)."""
    lines = []
    for name, r in result.backends.items():
        rows = landmark_errors(run, r)
        lines += [f"Worst landmarks of `{name}` ({len(rows)} mapped; error to the matched tree, or to the "
                  "nearest tree for a spurious one):", "",
                  "| landmark | tree | error (m) | 1-sigma (m) | sightings |", "|---|---|---|---|---|"]
        for row in rows[:n]:
            tree = (str(row["tree_id"]) if row["tree_id"] is not None
                    else f"spurious (nearest {row['nearest_tree_id']})")
            lines.append(f"| {row['landmark_id']} | {tree} | {row['error_m']:.2f} | {row['sigma_m']:.2f} | "
                         f"{row['n_obs']} |")
        lines.append("")
    return "\n".join(lines)


def _ellipse(ax, xy, cov, colour, n_sigma=2.0):
    from matplotlib.patches import Ellipse

    w, V = np.linalg.eigh(0.5 * (np.asarray(cov) + np.asarray(cov).T))
    w = np.clip(w, 0, None)
    angle = math.degrees(math.atan2(V[1, 1], V[0, 1]))
    ax.add_patch(Ellipse(xy, 2 * n_sigma * math.sqrt(w[1]), 2 * n_sigma * math.sqrt(w[0]), angle=angle,
                         fill=False, color=colour, lw=0.8))


def plot_trajectories(path, run, result) -> Path:
    """Truth, odometry and each back end's trajectory over the true trees and mapped landmarks."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from slam._metrics import dead_reckoning

    fig, ax = plt.subplots(figsize=(9.5, 7), dpi=110)
    trees = run.trees if run.trees is not None else []       # a recorded sequence has no map of its trees
    txy = np.array([[t.x, t.y] for t in trees if t.kind == "tree"], dtype=float).reshape(-1, 2)
    others = [t for t in trees if t.kind != "tree"]
    if run.trees is not None:
        ax.scatter(txy[:, 0], txy[:, 1], s=40, marker="o", facecolors="none", edgecolors="green",
                   label="true trees")
    if others:
        oxy = np.array([[t.x, t.y] for t in others], dtype=float)
        ax.scatter(oxy[:, 0], oxy[:, 1], s=25, marker="s", facecolors="none", edgecolors="olive",
                   label="distractors")
    if run.poses is not None:
        P = np.asarray(run.poses)
        ax.plot(P[:, 0], P[:, 1], color=_COLOURS["truth"], lw=1.5, label="truth")
    odo = dead_reckoning(np.asarray(run.odometry)[1:], P[0] if run.poses is not None else run.start_pose)
    ax.plot(odo[:, 0], odo[:, 1], color=_COLOURS["odometry"], lw=1.0, ls="--", label="odometry only")
    for name, r in result.backends.items():
        c = _COLOURS.get(name, None)
        ax.plot(r.poses[:, 0], r.poses[:, 1], color=c, lw=1.0, label=f"{name}")
        if r.landmarks:
            L = np.array([xy for xy, _ in r.landmarks.values()])
            ax.scatter(L[:, 0], L[:, 1], s=14, marker="x", color=c, label=f"{name} landmarks")
            for xy, cov in r.landmarks.values():
                _ellipse(ax, xy, cov, c)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    ax.set_title("Trajectories and map (ellipses: 2 sigma)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_position_error(path, run, result) -> Path:
    """Position error (m) over frames for odometry alone and each back end."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from slam._metrics import dead_reckoning

    P = np.asarray(run.poses)
    t = np.asarray(run.times)
    fig, ax = plt.subplots(figsize=(8, 3.5), dpi=110)
    odo = dead_reckoning(np.asarray(run.odometry)[1:], P[0])
    ax.plot(t, np.hypot(*(odo[:, :2] - P[:, :2]).T), color=_COLOURS["odometry"], ls="--", label="odometry only")
    for name, r in result.backends.items():
        ax.plot(t, np.hypot(*(r.poses[:, :2] - P[:, :2]).T), color=_COLOURS.get(name), label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("position error (m)")
    ax.set_title("Position error |estimate - truth| along the run (the back ends start at the true first pose)",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def plot_frame_strip(path, run, detections, n: int = 6) -> Path:
    """``n`` evenly spaced frames with their detections drawn, in rows of three, with a legend.

    Real detectors: each trunk's left and right side contours and a diamond at its base
    (``landmarks._draw.draw_trunks``); the oracle: a diamond at each base, another colour for its false
    alarms.
    """
    import cv2
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from landmarks._draw import _BASE, _LEFT, _RIGHT, draw_trunks

    oracle_hit, oracle_false = (255, 220, 0), (255, 0, 255)
    idx = np.linspace(0, run.n_frames - 1, min(n, run.n_frames)).round().astype(int)
    cols = min(3, len(idx))
    rows = int(math.ceil(len(idx) / cols))
    H, W = run.camera.height, run.camera.width
    tile_w, gap, title_h, top_h, legend_h = 4.2, 0.12, 0.3, 0.4, 0.45     # inches
    tile_h = tile_w * H / W
    fig_w = cols * tile_w + (cols + 1) * gap
    fig_h = top_h + rows * (title_h + tile_h) + (rows - 1) * gap + legend_h
    fig, axes = plt.subplots(rows, cols, figsize=(fig_w, fig_h), dpi=110, squeeze=False)
    fig.subplots_adjust(left=gap / fig_w, right=1 - gap / fig_w, top=1 - (top_h + title_h) / fig_h,
                        bottom=legend_h / fig_h, wspace=gap / tile_w, hspace=(gap + title_h) / tile_h)
    real = False
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), idx):
        img = run.frame(int(i)).copy()
        det = detections[int(i)]
        if det.trunks is not None:
            real = True
            img = draw_trunks(img, det.trunks)
        else:
            for (u, v), tid in zip(det.bases, det.tree_ids):
                colour = oracle_hit if tid is not None else oracle_false
                cv2.drawMarker(img, (int(round(u)), int(round(v))), colour, cv2.MARKER_DIAMOND, 14, 2)
        ax.imshow(img)
        ax.set_title(f"frame {int(i)}, t = {float(run.times[int(i)]):.1f} s: {len(det.bases)} detections",
                     fontsize=9)

    def rgb(c):
        return tuple(v / 255 for v in c)

    if real:
        handles = [Line2D([], [], color=rgb(_LEFT), lw=3, label="left side of a trunk"),
                   Line2D([], [], color=rgb(_RIGHT), lw=3, label="right side"),
                   Line2D([], [], ls="none", marker="D", ms=8, mfc=rgb(_BASE), mec="black", label="base point")]
    else:
        handles = [Line2D([], [], ls="none", marker="D", ms=8, mfc="none", mec=rgb(oracle_hit), mew=2,
                          label="base of a true trunk (oracle)"),
                   Line2D([], [], ls="none", marker="D", ms=8, mfc="none", mec=rgb(oracle_false), mew=2,
                          label="oracle false alarm")]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    fig.suptitle(f"Detections on {len(idx)} of {run.n_frames} frames", fontsize=11, y=1 - 0.08 / fig_h,
                 va="top")
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def write_report(run, result, out_dir=None) -> Path:
    """Write ``report.md`` with the metrics table and the three plots; return its path."""
    out_dir = Path(out_dir if out_dir is not None else result.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_trajectories(out_dir / "trajectory.png", run, result)
    plot_position_error(out_dir / "position_error.png", run, result)
    plot_frame_strip(out_dir / "frames.png", run, result.detections)
    scene = run.scene.get("name", "?") if isinstance(run.scene, dict) else "?"
    text = "\n".join([
        f"# trunkslam run: scene `{scene}`, {run.n_frames} frames, detector `{result.params.detector}`, "
        f"association `{result.params.association}`",
        "",
        "Consistency of each back end with its own noise model (docs/formats.md, `consistency`):",
        "",
        *consistency_lines(result),
        "",
        metrics_table(result),
        "",
        landmark_table(run, result),
        "![trajectories](trajectory.png)",
        "",
        "![position error](position_error.png)",
        "",
        "![frames with detections](frames.png)",
        "",
        "SLAM outputs (docs/formats.md) per back end: " + ", ".join(f"`{n}/`" for n in result.backends) + ".",
        ""])
    p = out_dir / "report.md"
    p.write_text(text)
    return p


def plot_detections_per_frame(path, run, detections) -> Path:
    """The number of detections of each frame against time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3), dpi=110)
    ax.step(np.asarray(run.times, float), [len(d.bases) for d in detections], where="mid", color="tab:green")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("detections")
    ax.set_title("Detections per frame")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def _sequence_table(result, truth: bool) -> str:
    rows = ([("ATE RMSE, anchored (m)", "ate_rmse_m"), ("ATE RMSE, SE(2)-aligned (m)", "ate_rmse_aligned_m"),
             ("RPE (m per m)", "rpe_trans_per_m"), ("odometry-only ATE (m)", "odometry_ate_rmse_m"),
             ("mean pose NEES", "nees_pose_mean"), ("distance (m)", "distance_m")] if truth else [])
    names = list(result.backends)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, key in rows + [("landmarks", "landmarks"), ("back-end ms per frame", "ms_per_step")]:
        lines.append(f"| {label} | " + " | ".join(_fmt(result.backends[n].metrics.get(key)) for n in names) + " |")
    sig = []
    for n in names:
        C = result.backends[n].pose_covariances
        sig.append(_fmt(math.sqrt(max(C[-1][0, 0] + C[-1][1, 1], 0.0))) if C is not None else "n/a")
    lines.append("| final position 1-sigma (m) | " + " | ".join(sig) + " |")
    return "\n".join(lines)


def write_sequence_report(run, result, out_dir=None) -> Path:
    """Write ``report.md`` of a recorded sequence (:class:`trunkslam.Sequence`); return its path.

    Without ground truth it says that no error can be computed and shows the trajectories, the map, the
    number of landmarks, each back end's own final position uncertainty and the detections per frame.
    """
    out_dir = Path(out_dir if out_dir is not None else result.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    truth = run.poses is not None
    plot_trajectories(out_dir / "trajectory.png", run, result)
    if truth:
        plot_position_error(out_dir / "position_error.png", run, result)
    plot_detections_per_frame(out_dir / "detections.png", run, result.detections)
    plot_frame_strip(out_dir / "frames.png", run, result.detections)
    counts = np.array([len(d.bases) for d in result.detections])
    t = result.timings_ms
    text = "\n".join([
        f"# trunkslam run: sequence `{run.path.name}`, {run.n_frames} frames, detector `{result.params.detector}`",
        "",
        "Consistency of each back end with its own noise model (docs/formats.md, `consistency`):",
        "",
        *consistency_lines(result),
        "",
        ("The errors are against the ground truth given, the estimate anchored at its first pose."
         if truth else "No ground truth was given: no error can be computed. The trajectories start at the "
                       "odometry's first pose."),
        "",
        _sequence_table(result, truth),
        "",
        f"Detections: {int(counts.sum())} on {run.n_frames} frames, {counts.mean():.2f} per frame "
        f"(min {int(counts.min())}, max {int(counts.max())}); frames without a detection: "
        f"{int(np.sum(counts == 0))}."
        + (f" Images outside the odometry's time range, left out: {run.dropped}." if run.dropped else "")
        + (f" Images with the stamp of an earlier image, left out: {run.repeated}." if getattr(run, "repeated", 0)
           else "")
        + (f" Images that cannot be decoded, skipped: {len(run.undecodable)} ("
           + ", ".join(f"`{n}`" for n in run.undecodable[:5])
           + (f" and {len(run.undecodable) - 5} more" if len(run.undecodable) > 5 else "") + ")."
           if getattr(run, "undecodable", None) else ""),
        "",
        "Time per stage (median ms per frame): "
        + ", ".join(f"{k.replace('_ms_per_frame', '')} {_fmt(v, 1)}" for k, v in t.items()
                    if k.endswith("_ms_per_frame")) + ".",
        "",
        "![trajectories](trajectory.png)",
        "",
        *(["![position error](position_error.png)", ""] if truth else []),
        "![detections per frame](detections.png)",
        "",
        "![frames with detections](frames.png)",
        "",
        "SLAM outputs (docs/formats.md) per back end: " + ", ".join(f"`{n}/`" for n in result.backends) + ".",
        ""])
    p = out_dir / "report.md"
    p.write_text(text)
    return p
