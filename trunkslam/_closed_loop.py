"""The closed loop: simulator frames -> trunk detector -> bearings -> SLAM back ends -> metrics.

This is the one module (with the CLI) that joins the packages: it reads a run directory through
``sim.read_run``, detects trunks with ``landmarks.detect_trunks`` (or the ground-truth oracle of
:mod:`trunkslam._oracle`), turns the bases into :class:`slam.Observation` through the run's camera model
and feeds the back ends chosen by name through :func:`slam.make_backend`.
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from slam import make_backend
from slam._observations import observations_from_pixels
from trunkslam._map_resolve import (base_width_px, few_sighting_landmarks, landmark_sightings, map_sightings,
                                   parallax_landmarks, range_residual_landmarks, rangeless_landmarks,
                                   resolve_landmarks, shadowed_landmarks, short_range_landmarks)
from trunkslam._loop_params import DENSE_STAND_MAX_RANGE_M, DETECTORS, LoopParams, loop_detector_params  # noqa: F401
from trunkslam._oracle import oracle_detections

__all__ = ["DETECTORS", "LoopParams", "FrameDetections", "BackendRun", "LoopResult", "odometry_covariance",
           "cut_by_border", "within_range", "loop_detector_params", "detect_run", "run_backend", "closed_loop"]



@dataclass
class FrameDetections:
    """The detections of one frame.

    Attributes
    ----------
    bases : ndarray (N, 2)
        Base points (u, v), pixels.
    tree_ids : list
        True tree id of each detection when known (oracle), else None.
    trunks : list or None
        ``landmarks.Trunk`` objects (real detectors), for drawing and evaluation.
    ms : float
        Detection time of the frame, milliseconds (0 when read from the cache).
    """

    bases: np.ndarray
    tree_ids: list
    trunks: list | None = None
    ms: float = 0.0


@dataclass
class BackendRun:
    """One back end's result on one run."""

    name: str
    poses: np.ndarray
    landmarks: dict
    n_obs: dict
    pose_covariances: np.ndarray | None
    metrics: dict
    match: dict
    runtime_s: float
    online_poses: np.ndarray | None = None


@dataclass
class LoopResult:
    """Everything a closed-loop run produced (also written to ``out_dir``)."""

    params: LoopParams
    detections: list
    detector_score: dict
    backends: dict
    timings_ms: dict
    out_dir: Path | None = None


def odometry_covariance(u, noise: dict, floor_xy: float = 1e-3, floor_theta: float = 1e-4) -> np.ndarray:
    """Covariance Q of one measured odometry step under the simulator's noise model.

    The model of ``run.json``'s ``odometry_noise``: e_x, e_y ~ N(0, s_xy^2 d) and
    e_theta ~ N(0, s_thm^2 d + s_thr^2 |dtheta|) with d the step length. The robot only knows the
    measured step, so d and dtheta are taken from it.

    Parameters
    ----------
    u : array_like (3,)
        Measured (dx, dy, dtheta) in the previous robot frame.
    noise : dict
        ``run.json``'s ``odometry_noise`` (keys xy_sigma_per_sqrt_m, theta_sigma_per_sqrt_m,
        theta_sigma_per_sqrt_rad).
    floor_xy, floor_theta : float
        Minimum standard deviations (m, rad).

    Returns
    -------
    ndarray (3, 3)
    """
    try:
        s_xy, s_thm, s_thr = (float(noise[k]) for k in ("xy_sigma_per_sqrt_m", "theta_sigma_per_sqrt_m",
                                                        "theta_sigma_per_sqrt_rad"))
    except KeyError as exc:
        raise ValueError(f"odometry_noise: missing key {exc} (run.json of docs/formats.md, written by sim)") from None
    d = math.hypot(float(u[0]), float(u[1]))
    var_xy = s_xy ** 2 * d + floor_xy ** 2                                    # Var e_x = s_xy^2 d
    var_th = s_thm ** 2 * d + s_thr ** 2 * abs(float(u[2])) + floor_theta ** 2   # Var e_th
    return np.diag([var_xy, var_xy, var_th])


def cut_by_border(trunk, width_px: int, tol_px: float = 0.5) -> bool:
    """Whether one side of a detected trunk is the image border.

    Parameters
    ----------
    trunk : landmarks.Trunk
        A detection; its ``left`` / ``right`` contours are (N, 2) arrays of (u, v) pixels.
    width_px : int
        Image width W, pixels.
    tol_px : float
        A side lying within this of u = 0 (left) or u = W - 1 (right) over all its points is the border.

    Returns
    -------
    bool
        True for a trunk cut by the image border (the border column stands in for its missing side,
        ``landmarks.SymmetryParams.border_sides``).

    Notes
    -----
    Read off the contours rather than the detector's ``SymmetricPair.border``: the detection JSON of
    docs/formats.md (the loop's cache) keeps the contours but not that flag, so cached and fresh detections
    give the same answer.
    """
    if not isinstance(width_px, (int, np.integer)) or width_px < 2:
        raise ValueError(f"width_px: expected the image width in pixels (an int >= 2), got {width_px!r}")
    left = np.asarray(trunk.left, dtype=float).reshape(-1, 2)
    right = np.asarray(trunk.right, dtype=float).reshape(-1, 2)
    on_left = len(left) > 0 and bool(np.all(np.abs(left[:, 0]) <= tol_px))
    on_right = len(right) > 0 and bool(np.all(np.abs(right[:, 0] - (width_px - 1)) <= tol_px))
    return on_left or on_right


@functools.lru_cache(maxsize=1)
def _detector_code_digest() -> str:
    """SHA-256 of the detector's code and packaged data (every file of the ``landmarks`` package).

    Part of the detection cache's stamp, so that detections made by another version of the detector
    (an edited stage, a refitted packaged colour model) are not read back as this version's.
    """
    import hashlib

    import landmarks

    root = Path(landmarks.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file() and p.suffix in (".py", ".json")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


def _detector_fingerprint(method: str, color_model, run, detector_params=None) -> str:
    """What the cached detections depend on: method, detector code and parameters, colour model, the run."""
    import hashlib

    from landmarks import ColorModel
    from landmarks._detector import DetectorParams

    cm = color_model if color_model is not None else ColorModel.default()
    dp = detector_params if detector_params is not None else DetectorParams()
    text = json.dumps({"method": method, "params": repr(dp), "code": _detector_code_digest(),
                       "color_model": json.dumps(cm.to_dict(), sort_keys=True, default=str),
                       "run": str(Path(run.path).resolve()), "frames": run.n_frames}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _open_cache(out_dir, method, color_model, run, detector_params=None):
    """The detection cache folder; emptied when it was made by another detector configuration."""
    if out_dir is None:
        return None
    d = Path(out_dir) / "detections"
    fp = _detector_fingerprint(method, color_model, run, detector_params)
    stamp = d / "detector.sha256"
    if d.exists() and (not stamp.exists() or stamp.read_text().strip() != fp):
        for f in d.glob("*.json"):
            f.unlink()
    d.mkdir(parents=True, exist_ok=True)
    stamp.write_text(fp + "\n")
    return d


def detect_run(run, params: LoopParams, out_dir=None, *, color_model=None, progress: bool = True, view=None):
    """Detect trunks on every frame of a run; score them against the run's ground truth.

    Parameters
    ----------
    run : sim.Run or trunkslam.Sequence
        From ``sim.read_run`` or :func:`trunkslam.read_sequence`.
    params : LoopParams
    out_dir : path, optional
        Real detectors cache their detections as ``out_dir/detections/NNNNNN.json`` (the detection
        format of docs/formats.md); frames already there are read back, so an interrupted run resumes. The
        cache is stamped with a hash of the method, the detector's code (every file of the ``landmarks``
        package), its parameters, the colour model and the run, and emptied when any of them changed.
    color_model : landmarks.ColorModel, optional
        Default ``landmarks.ColorModel.for_scene(run.scene)``: the scene's packaged model if it has
        one (``lowcontrast``), else the shipped default.
    progress : bool
        Show a progress bar.
    view : trunkslam._view.RerunView, optional
        Gets each frame with its detections as soon as they are made (``view.frame``).

    Returns
    -------
    detections : list of FrameDetections
    score : dict
        The detector's counts and rates on this run (``landmarks`` evaluation protocol; for the oracle,
        the counts it produced by construction).
    """
    from tqdm import tqdm

    n = run.n_frames
    labelled = _labelled(run)
    if params.detector == "oracle" and not labelled:
        raise ValueError("detector: the oracle reads the true trunks of a simulator run; a recorded sequence "
                         "has none: choose edgeflow, gabor or asmar")
    rng = np.random.default_rng(params.seed)
    out: list[FrameDetections] = []
    frames = tqdm(range(n), desc=f"detect ({params.detector})", unit="frame", disable=not progress,
                  leave=False)
    if params.detector == "oracle":
        C = F = N = 0
        size = (run.camera.width, run.camera.height)
        horizon = run.camera.cy - run.camera.fy * math.tan(run.camera.pitch_rad)
        measured = None
        if params.oracle.model is not None:     # errors drawn from the measured detector-error model
            from trunkslam._oracle_measured import MeasuredOracle, as_trunks

            measured = MeasuredOracle(params.oracle.model, run.camera, rng)
        for i in frames:
            lab = run.labels(i)
            dets = (measured.frame(lab, run.poses[i]) if measured is not None else
                    oracle_detections(lab, size, params.oracle, rng=rng, horizon_v=horizon))
            bases = np.array([d.base for d in dets], dtype=float).reshape(-1, 2)
            out.append(FrameDetections(bases, [d.tree_id for d in dets],
                                       None if measured is None else as_trunks(dets)))
            if view is not None:
                view.frame(i, run, None, out[-1])
            salient = {int(t["tree_id"]) for t in lab["trunks"] if t.get("salient")}
            N += len(salient)
            C += sum(1 for d in dets if d.tree_id in salient)     # of other trunks: ignored, as in the protocol
            F += sum(1 for d in dets if d.tree_id is None)
        score = {"method": "oracle", "frames": n, "N": N, "C": C, "F": F, "M": max(N - C, 0),
                 "recall": C / N if N else None, "false_alarm": F / (C + F) if C + F else None}
        return out, score

    from landmarks import detect_trunks
    from landmarks._evaluate import DetectorScore, evaluate_frame
    from landmarks._io import read_detections, write_detections

    if color_model is None:  # the scene's own bark model where one is packaged, else the default
        from landmarks import ColorModel

        color_model = ColorModel.for_scene(run.scene)
    total = DetectorScore(method=params.detector)
    ms_list = []
    cache_dir = _open_cache(out_dir, params.detector, color_model, run, params.detector_params)
    for i in frames:
        cache = cache_dir / f"{i:06d}.json" if cache_dir is not None else None
        img = None
        if cache is not None and cache.exists():
            _, trunks = read_detections(cache)
            ms = 0.0
        else:
            img = run.frame(i)
            t0 = time.perf_counter()
            trunks = detect_trunks(img, method=params.detector, color_model=color_model,
                                   params=params.detector_params)
            ms = (time.perf_counter() - t0) * 1e3
            ms_list.append(ms)
            if cache is not None:
                write_detections(cache, trunks, image=str(run.frame_path(i)), method=params.detector)
        bases = np.array([t.base for t in trunks], dtype=float).reshape(-1, 2)
        out.append(FrameDetections(bases, [None] * len(trunks), trunks, ms))
        if view is not None:
            view.frame(i, run, img, out[-1])
        if labelled:
            total.add(evaluate_frame(trunks, run.mask(i), run.labels(i)))
    if ms_list:
        total.ms_per_frame = float(np.median(ms_list))
    if not labelled:
        return out, {"method": params.detector, "frames": n, "detections": sum(len(d.bases) for d in out),
                     "ms_per_frame": total.ms_per_frame}
    return out, total.to_dict()


def within_range(observations, max_range_m):
    """Indices of the observations with a range of at most ``max_range_m`` metres (None: all of them).

    Parameters
    ----------
    observations : list of slam.Observation
    max_range_m : float or None

    Returns
    -------
    list of int or None
        None when ``max_range_m`` is None (nothing is dropped); else the indices, in order, of the
        observations that carry a range <= ``max_range_m`` (one without a range, a base at or above the
        horizon, is dropped with the far ones).
    """
    if max_range_m is None:
        return None
    return [j for j, o in enumerate(observations) if o.range is not None and o.range <= max_range_m]


def _labelled(run) -> bool:
    """Whether ``run`` has the simulator's per-frame ground truth (labels and masks)."""
    return callable(getattr(run, "labels", None)) and callable(getattr(run, "mask", None))


def run_backend(name: str, run, detections, params: LoopParams, *, progress: bool = True,
                record_online: bool = False) -> BackendRun:
    """Run one back end over a run's odometry and detections and score it.

    Notes
    -----
    1. The map frame is anchored at the true first pose (docs/formats.md: ATE "first pose anchored at the
       truth"); the back end knows nothing else of the truth.
    2. Each frame k > 0: ``predict(odometry[k], Q_k)`` with Q_k from :func:`odometry_covariance`.
    3. Each frame: the bases become bearings (and ranges) through the run's camera
       (``observations_from_pixels``, with each real detection's width at its base for the foot -> axis
       range correction), with the true tree ids in known-association mode, and go to ``update``.
    4. ``finalize`` (gtsam: batch LM), ``estimate`` with pose covariances; gtsam with range biases: the
       map re-solved (:func:`resolve_landmarks`) and the landmarks it cannot resolve left out of it: ranges
       too short (:func:`short_range_landmarks`, ``LoopParams.resolve_max_short_range_m``), too few ranged
       sightings (:func:`rangeless_landmarks`, ``LoopParams.resolve_min_ranged_fraction``). Any back end: too
       few sightings (:func:`few_sighting_landmarks`, ``LoopParams.resolve_min_sightings``), ranges that
       miss the estimate (:func:`range_residual_landmarks`, ``LoopParams.resolve_max_range_residual_m``);
       gtsam, of the others, those whose bearings alone place them elsewhere (:func:`parallax_landmarks`,
       ``LoopParams.resolve_parallax``) and the displaced copies of a nearer landmark
       (:func:`shadowed_landmarks`, ``LoopParams.resolve_shadowed``).
    5. ``slam.evaluate_run``, the consistency verdict (``slam.consistency``) and ``unresolved_landmarks``
       (the landmarks left out in 4) added to the metrics.

    With ``record_online`` the estimate of the current pose after each frame's update is kept too
    (``BackendRun.online_poses``): what the robot believed at that moment, before any smoothing by
    later frames, which is what shows a loop closure.
    """
    from tqdm import tqdm

    from slam._consistency import consistency
    from slam._metrics import evaluate_run

    known = params.association == "known"
    tree_rows = [t for t in run.trees if t.kind == "tree"] if run.trees is not None else []
    tree_ids = [int(t.tree_id) for t in tree_rows]
    trees_xy = (np.array([[t.x, t.y] for t in tree_rows], dtype=float).reshape(-1, 2)
                if run.trees is not None else None)
    start = run.poses[0] if run.poses is not None else run.start_pose
    assoc = replace(params.slam.association, mode="known" if known else "auto")
    if name == "gtsam" and not params.observation.use_range and params.bearing_only_min_parallax_deg is not None:
        assoc = replace(assoc, candidates=replace(assoc.candidates,
                                                  min_parallax_deg=params.bearing_only_min_parallax_deg))
    sp = replace(params.slam, association=assoc,
                 stream=replace(params.slam.stream, initial_pose=tuple(float(v) for v in start),
                                use_range=params.observation.use_range),
                 end_of_run=replace(params.slam.end_of_run, final_batch=params.final_batch))
    backend = make_backend(name, sp, landmark_ids=tree_ids if known else None)
    noise = run.odometry_noise
    online = []
    handed = []                                    # (frame, Observation) of every observation, in serial order
    resolve = (name == "gtsam" and sp.graph.range_bias_sigma_m is not None and params.resolve_biased_map
               and sp.stream.use_range)
    map_obs = replace(params.observation, range_sigma_fraction=params.resolve_range_sigma_fraction,
                      range_to_axis=params.resolve_to_axis or params.observation.range_to_axis)
    handed_map = []                                # the same observations as the map re-solve sees them
    t0 = time.perf_counter()
    steps = tqdm(range(run.n_frames), desc=f"slam ({name})", unit="frame", disable=not progress, leave=False)
    for k in steps:
        if record_online and k > 0:
            online.append(backend.current_pose())
        if k > 0:
            u = run.odometry[k]
            backend.predict(u, odometry_covariance(u, noise, params.odometry_floor_xy_m,
                                                   params.odometry_floor_theta_rad))
        det = detections[k]
        if len(det.bases) == 0:
            backend.update([])
            continue
        ids = det.tree_ids if known else None
        if known:   # false alarms of the oracle carry no id: in known mode they are not handed over
            keep = [j for j, t in enumerate(ids) if t is not None]
            bases, ids = det.bases[keep], [ids[j] for j in keep]
            trunks = None if det.trunks is None else [det.trunks[j] for j in keep]
        else:
            bases, trunks = det.bases, det.trunks
            if trunks is not None and name not in params.border_trunks:
                keep = [j for j, t in enumerate(trunks) if not cut_by_border(t, int(run.camera.width))]
                bases, trunks = bases[keep].reshape(-1, 2), [trunks[j] for j in keep]
        use_widths = trunks is not None          # the angular widths, and the foot -> axis correction
        widths = [base_width_px(t) for t in trunks] if use_widths else None
        obs = observations_from_pixels(bases, run.camera, params.observation, landmark_ids=ids,
                                       widths_px=widths)
        near = (within_range(obs, params.max_detection_range_m)
                if params.observation.use_range and not known else None)
        if near is not None:
            obs = [obs[j] for j in near]
        handed.extend((k, o) for o in obs)
        if resolve:
            mw = [base_width_px(t) for t in trunks] if trunks is not None and map_obs.range_to_axis else None
            mo = observations_from_pixels(bases, run.camera, map_obs, landmark_ids=ids, widths_px=mw)
            handed_map.extend(mo if near is None else [mo[j] for j in near])
        backend.update(obs)
    if record_online:
        online.append(backend.current_pose())
    backend.finalize()
    est = backend.estimate(pose_covariances=True)
    landmarks = est.landmarks
    unresolved = set()
    if resolve:
        sightings = map_sightings(backend.assignments, handed, handed_map, params.observation.range_to_axis)
        landmarks = resolve_landmarks(est.poses, sightings, est.landmarks, huber_k=sp.graph.huber_k)
        if params.resolve_max_short_range_m is not None:
            unresolved |= set(short_range_landmarks(backend.range_biases(), params.resolve_max_short_range_m))
        if params.resolve_min_ranged_fraction is not None:
            unresolved |= set(rangeless_landmarks({lid: sightings.get(lid, []) for lid in landmarks},
                                                  params.resolve_min_ranged_fraction))
    smoothed = name == "gtsam"              # the EKF's poses are each the filter's at its time, not smoothed
    copies = smoothed and (params.resolve_parallax is not None or params.resolve_shadowed is not None)
    if copies or params.resolve_min_sightings is not None or params.resolve_max_range_residual_m is not None:
        own = landmark_sightings(backend.assignments, handed)
    if params.resolve_min_sightings is not None:
        unresolved |= set(few_sighting_landmarks({lid: own.get(lid, []) for lid in landmarks},
                                                 params.resolve_min_sightings))
    if params.resolve_max_range_residual_m is not None:
        unresolved |= set(range_residual_landmarks(est.poses, own, est.landmarks,
                                                   params.resolve_max_range_residual_m))
    kept = {lid: v for lid, v in landmarks.items() if lid not in unresolved}     # the map as reported so far
    if smoothed and params.resolve_parallax is not None:
        unresolved |= set(parallax_landmarks(est.poses, own, kept, params.resolve_parallax.max_shift_sigma,
                                             params.resolve_parallax.min_shift_m, huber_k=sp.graph.huber_k))
    if smoothed and params.resolve_shadowed is not None:
        sh = params.resolve_shadowed
        unresolved |= set(shadowed_landmarks(est.poses, own, kept, math.radians(sh.bearing_sigma_deg),
                                             sh.max_bearing_chi2, sh.min_range_excess_m, sh.co_sighting_deg))
    unresolved &= set(landmarks)
    landmarks = {lid: v for lid, v in landmarks.items() if lid not in unresolved}
    runtime = time.perf_counter() - t0
    seen = set()
    for k in range(run.n_frames if _labelled(run) else 0):
        seen.update(int(t["tree_id"]) for t in run.labels(k)["trunks"] if t.get("salient"))
    seen &= set(tree_ids)
    m = evaluate_run(est.poses, run.poses, run.odometry[1:], landmarks, trees_xy, len(seen),
                     pose_covariances=est.pose_covariances, runtime_s=runtime)
    m.update(consistency(backend, m["nees_pose_mean"]))
    m["unresolved_landmarks"] = len(unresolved)
    match = {lid: tree_ids[j] for lid, j in m.pop("_match").items()}
    return BackendRun(name, est.poses, landmarks, est.n_obs, est.pose_covariances, m, match, runtime,
                      np.array(online) if record_online else None)


def closed_loop(run, params: LoopParams = LoopParams(), out_dir=None, *, color_model=None,
                progress: bool = True, view=None) -> LoopResult:
    """Detect on every frame of a run, run the back ends, write the SLAM outputs and the report.

    Parameters
    ----------
    run : sim.Run, trunkslam.Sequence or path
        A run directory (``sim.read_run``) or its path.
    params : LoopParams
    out_dir : path, optional
        Where the outputs go: ``detections/`` (cache), and per back end the SLAM outputs of
        docs/formats.md (``trajectory.tum``, ``landmarks.csv``, ``metrics.json``) in ``out_dir/<backend>/``,
        then ``report.md`` and its PNG plots. Nothing is written when None.
    color_model : landmarks.ColorModel, optional
    progress : bool
    view : trunkslam._view.RerunView, optional
        The live view: each frame with its detections, then each back end's trajectory and map.

    Returns
    -------
    LoopResult
    """
    from sim import read_run

    if not isinstance(params, LoopParams):
        raise TypeError(f"params: expected slam.LoopParams, got {type(params).__name__}")
    if isinstance(run, (str, Path)):
        run = read_run(run)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    detections, score = detect_run(run, params, out_dir, color_model=color_model, progress=progress, view=view)
    t_det = (time.perf_counter() - t0) * 1e3
    results = {}
    timings = {"detect_ms_per_frame": (float(np.median([d.ms for d in detections if d.ms > 0]))
                                       if any(d.ms > 0 for d in detections) else 0.0),
               "detect_total_ms": t_det}
    for name in params.backends:
        r = run_backend(name, run, detections, params, progress=progress)
        results[name] = r
        if view is not None:
            view.backend(name, run, r)
        timings[f"{name}_ms_per_frame"] = r.runtime_s * 1e3 / max(run.n_frames, 1)
    result = LoopResult(params, detections, score, results, timings, out_dir)
    if out_dir is not None:
        write_loop_outputs(run, result)
    return result


def write_loop_outputs(run, result: LoopResult) -> None:
    """Write each back end's SLAM outputs (docs/formats.md) with the true trajectory beside them as
    ``ground_truth.tum`` (the reference of its ATE; not for a sequence without ground truth), and the
    run's summary JSON."""
    from slam._io import write_slam_outputs, write_trajectory_tum

    out_dir = Path(result.out_dir)
    for name, r in result.backends.items():
        write_slam_outputs(out_dir / name, run.times, r.poses, r.landmarks, r.n_obs, r.match, r.metrics)
        if run.poses is not None:
            write_trajectory_tum(out_dir / name / "ground_truth.tum", run.times, run.poses)
    summary = {"detector": result.params.detector, "association": result.params.association,
               "detector_score": result.detector_score, "timings_ms": result.timings_ms,
               "backends": {n: r.metrics for n, r in result.backends.items()}}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
