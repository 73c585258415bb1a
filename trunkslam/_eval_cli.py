"""``trunkslam eval-detector``: the detector scored on a simulator run or a folder of annotated photos."""

from __future__ import annotations

__all__ = ["register"]

from landmarks._cli_detect import PRESETS

_METHODS = ("edgeflow", "gabor", "asmar")


def register(subparsers) -> None:
    """Add the ``eval-detector`` subcommand to the ``trunkslam`` parser."""
    e = subparsers.add_parser(
        "eval-detector",
        help="score the detector on a simulator run or a folder of annotated photos",
        description=(
            "Run the detector on every frame of RUN_DIR (a run directory, read with sim.read_run) or of "
            "PHOTO_DIR and score it with the protocol of docs/formats.md (thesis 3.1.3): N, C, F, M, recall, "
            "false alarm, miss, clean, noisy, precision and F1 for every --method, side by side. A photo "
            "folder holds images/K.* with either labels/K.txt (YOLO boxes around every trunk, bottom edge = "
            "base: the box rule, false alarms counted) or masks/K.png (some trunks masked: false alarms are "
            "a lower bound)."
        ),
    )
    e.add_argument("path", metavar="RUN_DIR|PHOTO_DIR",
                   help="simulator run directory (run.json) or photo folder (images/ with labels/ or masks/)")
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
    e.add_argument("--photos", default=None,
                   help="photo folder: score only photos whose name's number is in START:STOP (e.g. 4477:4800 "
                        "for SAM_4477 ... SAM_4799, 160:240 for K = 160 ... 239; a validation block)")
    e.add_argument("--min-box-height", type=float, default=40.0,
                   help="labels/ folder: a box at least this many pixels tall is a trunk to find (default 40)")
    e.add_argument("--overlays", default=None,
                   help="labels/ folder: write OVERLAYS/<method>/<stem>.png, detections over the boxes")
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
    from landmarks import BoxEvalParams, evaluate_box_photos
    from landmarks._evaluate import evaluate_photos, format_table
    from scenes._outdir import check_output_dir
    from trunkslam._detector_eval import evaluate_detector_run

    path = Path(args.path)
    if not path.is_dir():
        raise ValueError(f"RUN_DIR|PHOTO_DIR: {str(path)!r} is not a folder")
    methods = args.method or list(_METHODS)
    detector_params = preset_params(args.preset)
    model = None if args.color_model is None else ColorModel.load(args.color_model)
    is_run = (path / "run.json").exists()
    if not is_run and not (path / "images").is_dir():
        raise ValueError(f"{path}: neither a run directory (run.json) nor a photo folder (images/ with "
                         f"labels/ or masks/)")
    boxes = not is_run and (path / "labels").is_dir()
    if not boxes and (args.overlays is not None or args.min_box_height != 40.0):
        raise ValueError("--overlays and --min-box-height apply to a photo folder with labels/ (YOLO boxes) only")
    if is_run and (args.photos is not None or args.limit is not None):
        raise ValueError("--photos and --limit apply to photo folders; a run takes --frames")
    box_params = BoxEvalParams(min_box_height_px=args.min_box_height)
    photos = _photo_stems(path, args.photos) if args.photos is not None else None
    if args.overlays is not None:
        check_output_dir(args.overlays, "--overlays")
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
        elif boxes:
            overlay_dir = None if args.overlays is None else Path(args.overlays) / m
            scores.append(evaluate_box_photos(path, m, detector_params=detector_params, color_model=model,
                                              photos=photos, limit=args.limit, overlay_dir=overlay_dir,
                                              progress=True, params=box_params))
        else:
            scores.append(evaluate_photos(path, m, detector_params=detector_params, color_model=model,
                                          limit=args.limit, progress=True, photos=photos))
    if args.json:
        kind = "run" if is_run else "boxed photos" if boxes else "photos"
        doc = {"path": str(path), "kind": kind,
               "false_alarm_lower_bound": not (is_run or boxes), "methods": {s.method: s.to_dict() for s in scores}}
        print(json.dumps(doc, indent=1))
    else:
        kind = "simulator run" if is_run else "photo folder, boxes" if boxes else "photo folder, masks"
        print(f"{path} ({kind}, preset {args.preset})")
        print(format_table(scores))
    return 0


def _photo_stems(path, spec: str) -> list[str]:
    """Stems of ``path/images`` whose last number lies in ``START:STOP`` (half open)."""
    import re

    m = re.fullmatch(r"(\d*):(\d*)", spec.strip())
    if m is None:
        raise ValueError(f"--photos: expected START:STOP photo numbers, e.g. 4477:4800, got {spec!r}")
    lo = int(m.group(1)) if m.group(1) else -1
    hi = int(m.group(2)) if m.group(2) else float("inf")
    stems = []
    for f in sorted((path / "images").iterdir()):
        nums = re.findall(r"\d+", f.stem)
        if nums and lo <= int(nums[-1]) < hi:
            stems.append(f.stem)
    if not stems:
        raise ValueError(f"--photos {spec}: no photo in {path / 'images'} has a number in that range")
    return stems
