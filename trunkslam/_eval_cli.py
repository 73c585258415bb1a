"""``trunkslam eval-detector``: the detector scored on a simulator run or a folder of annotated photos."""

from __future__ import annotations

__all__ = ["register"]

from landmarks._cli_detect import PRESETS

_METHODS = ("edgeflow", "gabor", "asmar")


def register(subparsers) -> None:
    """Add the ``eval-detector`` subcommand to the ``trunkslam`` parser."""
    e = subparsers.add_parser(
        "eval-detector",
        help="score the detector on a simulator run or a folder of photos with trunk masks",
        description=(
            "Run the detector on every frame of RUN_DIR (a run directory, read with sim.read_run) or of "
            "PHOTO_DIR (images/K.* with masks/K.png) and score it with the protocol of PROTOCOL.md "
            "(thesis 3.1.3): N, C, F, M, recall, false alarm, miss, clean, noisy, precision and F1 for "
            "every --method, side by side. On a photo folder only the annotated trunks are ground truth, "
            "so the false alarms are a lower bound."
        ),
    )
    e.add_argument("path", metavar="RUN_DIR|PHOTO_DIR",
                   help="simulator run directory (run.json) or photo folder (images/, masks/)")
    e.add_argument("--method", action="append", choices=_METHODS, default=None,
                   help="method to score (repeatable; default all three)")
    e.add_argument("--preset", choices=PRESETS, default="default",
                   help="detector parameters: 'default' or 'thesis' (chapter 2 as written, every addition off; "
                        "DetectorParams.thesis); not used with --detections")
    e.add_argument("--color-model", default=None,
                   help="colour model JSON; default: the packaged model of the run's scene (ColorModel.for_scene), "
                        "else the shipped one")
    e.add_argument("--frames", default=None, help="frame range START:STOP[:STEP] of a run (default all)")
    e.add_argument("--limit", type=int, default=None, help="photo folder: score only the first N photos")
    e.add_argument("--detections", default=None,
                   help="run only: read OUT/<stem>.json from this folder (trunkslam detect) instead of detecting")
    e.add_argument("--json", action="store_true", help="print the scores as JSON")
    e.set_defaults(func=_run_eval)


def _parse_frames(spec):
    if spec is None:
        return None
    parts = spec.split(":")
    try:
        nums = [int(x) if x else None for x in parts]
    except ValueError:
        raise ValueError(f"--frames: expected START:STOP[:STEP], got {spec!r}") from None
    if len(nums) not in (2, 3):
        raise ValueError(f"--frames: expected START:STOP[:STEP], got {spec!r}")
    return slice(*nums)


def _run_eval(args) -> int:
    import json
    from pathlib import Path

    from landmarks import ColorModel
    from landmarks._cli_detect import preset_params
    from landmarks._evaluate import evaluate_photos, format_table
    from trunkslam._detector_eval import evaluate_detector_run

    path = Path(args.path)
    if not path.is_dir():
        raise ValueError(f"RUN_DIR|PHOTO_DIR: {str(path)!r} is not a folder")
    methods = args.method or list(_METHODS)
    detector_params = preset_params(args.preset)
    model = None if args.color_model is None else ColorModel.load(args.color_model)
    is_run = (path / "run.json").exists()
    if not is_run and not (path / "images").is_dir():
        raise ValueError(f"{path}: neither a run directory (run.json) nor a photo folder (images/, masks/)")
    scores = []
    for m in methods:
        if is_run:
            frames = None
            sl = _parse_frames(args.frames)
            if sl is not None:
                import sim

                frames = range(sim.read_run(path).n_frames)[sl]
            det = None
            if args.detections is not None:
                det = Path(args.detections)
            scores.append(evaluate_detector_run(path, m, detector_params=detector_params, color_model=model,
                                                frames=frames, detections_dir=det, progress=True))
        else:
            scores.append(evaluate_photos(path, m, detector_params=detector_params, color_model=model,
                                          limit=args.limit, progress=True))
    if args.json:
        doc = {"path": str(path), "kind": "run" if is_run else "photos",
               "false_alarm_lower_bound": not is_run, "methods": {s.method: s.to_dict() for s in scores}}
        print(json.dumps(doc, indent=1))
    else:
        print(f"{path} ({'simulator run' if is_run else 'photo folder'}, preset {args.preset})")
        print(format_table(scores))
    return 0
