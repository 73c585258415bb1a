"""Subcommands contributed by the ``slam`` package (see ``trunkslam.cli``)."""

from __future__ import annotations

__all__ = ["register"]


def register(subparsers) -> None:
    """Add this package's subcommands to the ``trunkslam`` parser."""
    p = subparsers.add_parser(
        "victoria", help="run a SLAM back end over gtsam's Victoria Park data set",
        description="Stream Victoria Park (gtsam's victoria_park.txt: 6969 poses, 151 trees, 3640 "
                    "range-bearing observations) through a back end; report runtime, graph error and ATE "
                    "against the reference (iSAM2 + batch LM, cached) and write trajectory.tum, "
                    "landmarks.csv, metrics.json, ground_truth.tum (the reference trajectory, against which the "
                    "ATE is measured) (+ victoria.json with the Victoria-only numbers and victoria.png, the "
                    "trajectory and map over the reference and the position error) to --out.")
    p.add_argument("--backend", choices=("ekf", "gtsam"), required=True, help="SLAM back end to run")
    p.add_argument("--association", choices=("known", "auto"), default="known",
                   help="known: the file's landmark ids; auto: ids hidden, used only to score (default known)")
    p.add_argument("--bearing-only", action="store_true", help="drop the ranges")
    p.add_argument("--out", required=True,
                   help="output folder (created; not a simulator run directory)")
    p.add_argument("--data", default=None, help="victoria_park.txt (default: gtsam's copy)")
    p.add_argument("--cache", default=None, help="cache directory of the reference (default ~/.cache/trunkslam)")
    p.add_argument("--no-batch", action="store_true", help="gtsam: skip the final batch LM step")
    p.add_argument("--loop-closure", action="store_true",
                   help="gtsam, auto association: add the loop closure by map registration "
                        "(slam.LoopClosureParams; off by default)")
    p.add_argument("--odometry-cov-scale", type=float, default=None,
                   help="multiply the file's odometry covariances (default: 1 for gtsam known, the "
                        "reference's graph; 30 for gtsam auto, whose gates must cover the odometry's "
                        "correlated drift; 100 for ekf, whose filter diverges with the file's covariances)")
    p.set_defaults(func=_victoria)


def _victoria(args) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from scenes._outdir import check_output_dir
    from slam._io import write_slam_outputs, write_trajectory_tum
    from slam._metrics import evaluate_run
    from slam._params import SlamParams
    from slam.datasets import (association_score, graph_error, load_victoria, plot_victoria, reference_solution,
                               run_victoria)

    if args.loop_closure and (args.backend != "gtsam" or args.association != "auto"):
        raise ValueError(f"--loop-closure: only with --backend gtsam --association auto, got --backend "
                         f"{args.backend} --association {args.association}")
    scale = args.odometry_cov_scale
    if scale is not None and not scale > 0:
        raise ValueError(f"--odometry-cov-scale: expected a positive factor, got {scale}")
    data = load_victoria(args.data)
    check_output_dir(args.out)               # before the reference and the run, not after them
    ref_poses, ref_lms, ref_error, ref_isam_error = reference_solution(data, args.cache, progress=True)
    params = SlamParams.victoria_park(args.association, args.bearing_only, final_batch=not args.no_batch,
                                      loop_closure=args.loop_closure, backend=args.backend)
    r = run_victoria(data, args.backend, args.association, args.bearing_only, params=params, progress=True,
                     odometry_cov_scale=scale)
    scale = r["odometry_cov_scale"]
    est = r["estimate"]
    ref_ids = sorted(ref_lms)
    ref_xy = np.array([ref_lms[j] for j in ref_ids])
    m = evaluate_run(est.poses, ref_poses, data.odometry, est.landmarks, ref_xy, len(data.landmark_ids),
                     None, r["runtime_s"])
    tree_ids = {lid: ref_ids[t] for lid, t in m.pop("_match").items()}
    report = {"backend": args.backend, "association": args.association, "bearing_only": args.bearing_only,
              "final_batch": not args.no_batch,
              "odometry_cov_scale": scale, "runtime_s": r["runtime_s"], "ms_per_step": r["ms_per_step"]}
    if args.association == "known":
        by_file = {lid: xy for lid, (xy, _) in est.landmarks.items()}
        tree_of = {lid: lid for lid in est.landmarks if lid in ref_lms}
    else:
        score = association_score(r["file_ids"], r["assignments"])
        by_file = {}
        tree_of = {}
        for lid, fid in score.pop("majority").items():
            by_file.setdefault(fid, est.landmarks[lid][0])
            if lid in est.landmarks and fid in ref_lms:
                tree_of[lid] = fid
        report["association_score"] = score
    err = graph_error(data, est.poses, by_file)
    report.update({"graph_error": err, "reference_graph_error": ref_error,
                   "reference_isam2_graph_error": ref_isam_error, "graph_error_ratio": err / ref_error,
                   "ate_vs_reference_m": m["ate_rmse_m"], "landmarks": len(est.landmarks),
                   "trees_in_file": len(data.landmark_ids)})
    out = write_slam_outputs(args.out, data.file_pose_ids, est.poses, est.landmarks, est.n_obs, tree_ids, m)
    write_trajectory_tum(Path(out) / "ground_truth.tum", data.file_pose_ids, ref_poses)
    (Path(out) / "victoria.json").write_text(json.dumps(report, indent=2) + "\n")
    mode = f"{args.backend}/{args.association}{', bearing-only' if args.bearing_only else ''}"
    plot_victoria(Path(out) / "victoria.png", ref_poses, ref_lms, est.poses, est.landmarks, tree_of,
                  report.get("association_score", {}).get("bad_tree_ids", ()),
                  title=f"Victoria Park, {mode}: ATE {m['ate_rmse_m']:.3f} m against the reference, "
                        f"{len(est.landmarks)} landmarks")
    print(f"victoria {args.backend}/{args.association}{' bearing-only' if args.bearing_only else ''}: "
          f"{r['runtime_s']:.1f} s ({r['ms_per_step']:.2f} ms/step), ATE vs reference {m['ate_rmse_m']:.3f} m "
          f"(first pose anchored at the reference's), {len(est.landmarks)} landmarks")
    given = "" if scale == 1 else f", not the x{scale:g} the back end was given"
    print(f"graph error {err:.1f}: gtsam's chi^2 / 2 of this trajectory and map in the file's full graph (the "
          f"file's own covariances{given}; trees missing from the map triangulated), {err / ref_error:.4f} "
          f"times the reference's {ref_error:.1f} (the iSAM2 + batch LM optimum of the same graph)")
    spurious, near = m["spurious_landmarks"], m["landmarks"] - m["spurious_landmarks"]
    if args.association == "known":
        print(f"map: {near} landmarks within 2 m of a reference tree after the first-pose anchoring; "
              f"{spurious} farther (spurious_landmarks in metrics.json: with known ids these are trees of the "
              f"file placed more than 2 m from every reference tree, not extra landmarks)")
    else:
        print(f"map: {near} landmarks within 2 m of a reference tree after the first-pose anchoring; "
              f"{spurious} spurious (no reference tree within 2 m)")
    if "association_score" in report:
        s = report["association_score"]
        print(f"association: {s['merged_trees']} trees merged, {s['split_trees']} split ({s['bad_trees']} of "
              f"{len(data.landmark_ids)} bad), {s['unassigned_observations']} observations left out of the map")
    print(f"wrote {out}/trajectory.tum, ground_truth.tum (the reference), landmarks.csv, metrics.json, "
          f"victoria.json, victoria.png")
    return 0
