"""The detector scored on a simulator run: frames, masks and labels read with ``sim.read_run``.

The scoring itself (the protocol of docs/formats.md, thesis section 3.1.3) is ``landmarks.evaluate_frame``;
this module joins it to the simulator's run directories.
"""

from __future__ import annotations

import time
from pathlib import Path

from tqdm import tqdm

import sim
from landmarks import ColorModel, detect_trunks
from landmarks._evaluate import DetectorScore, EvalParams, evaluate_frame
from landmarks._io import read_detections

__all__ = ["evaluate_detector_run"]


def evaluate_detector_run(run_dir, method: str = "edgeflow", *, detector_params=None, color_model=None,
                 frames=None, detections_dir=None, progress: bool = False,
                 params: EvalParams | None = None) -> DetectorScore:
    """Score a detector on a simulator run (read with ``sim.read_run``).

    Parameters
    ----------
    run_dir : str or Path
    method : str
        Detector method; the detector is run on every frame unless ``detections_dir`` is given.
    detector_params, color_model
        Passed to :func:`landmarks.detect_trunks`; ``color_model`` None is
        ``ColorModel.for_scene(run.scene)`` (the scene's packaged model, ``lowcontrast``, or the
        shipped default).
    frames : iterable of int, optional
        Frame indices (default all).
    detections_dir : str or Path, optional
        Read ``<stem>.json`` detections (written by ``trunkslam detect``) instead of detecting.
    progress : bool
        Show a tqdm progress bar.
    params : EvalParams, optional

    Returns
    -------
    DetectorScore
    """
    run = sim.read_run(run_dir)
    if color_model is None and detections_dir is None:  # the scene's own bark model where one is packaged
        color_model = ColorModel.for_scene(run.scene)
    idx = list(range(run.n_frames)) if frames is None else list(frames)
    score = DetectorScore(method=method)
    it = idx
    if progress:
        it = tqdm(idx, desc=f"eval {method}", unit="frame")
    total_ms = 0.0
    for i in it:
        if detections_dir is not None:
            stem = Path(run.frame_path(i)).stem
            _, dets = read_detections(Path(detections_dir) / f"{stem}.json")
        else:
            t0 = time.perf_counter()
            dets = detect_trunks(run.frame(i), method=method, color_model=color_model, params=detector_params)
            total_ms += (time.perf_counter() - t0) * 1e3
        score.add(evaluate_frame(dets, run.mask(i), run.labels(i), params))
    if detections_dir is None and idx:
        score.ms_per_frame = total_ms / len(idx)
    return score
