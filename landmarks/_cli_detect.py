"""``trunkslam detect`` and ``trunkslam eval-detector`` (thesis chapter 2 and section 3.1.3)."""

from __future__ import annotations

import sys

__all__ = ["register"]

_METHODS = ("edgeflow", "gabor", "asmar")


def register(subparsers) -> None:
    """Add the ``detect`` and ``eval-detector`` subcommands to the ``trunkslam`` parser."""
    p = subparsers.add_parser(
        "detect",
        help="detect tree trunks in images (one detection JSON and one overlay PNG per image)",
        description=(
            "Detect tree trunks (Ali 2010, chapter 2) in IMAGES and write, per image, OUT/<stem>.json "
            "(format trunkslam-detections/1, PROTOCOL.md) and OUT/<stem>.png (trunk sides drawn thick, "
            "a diamond at each base, as in thesis figure 2.1). With --stages also OUT/<stem>_grouping.png "
            "(the grouping steps, figure 2.37) and part 1's stage panels under OUT/<stem>_stages/. "
            "An image that cannot be read is reported and skipped; the others are still processed "
            "and the exit status is 1 at the end."
        ),
    )
    p.add_argument("images", nargs="+", help="image files (RGB; PNG, JPEG, ...)")
    p.add_argument("--method", choices=_METHODS, default="edgeflow", help="edge detector / method (default edgeflow)")
    p.add_argument("--color-model", default=None, help="colour model JSON (trunkslam train-color); default: packaged")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--stages", action="store_true", help="also write the grouping-step and stage panels")
    p.set_defaults(func=_run_detect)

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
    e.add_argument("path", metavar="RUN_DIR|PHOTO_DIR")
    e.add_argument("--method", action="append", choices=_METHODS, default=None,
                   help="method to score (repeatable; default all three)")
    e.add_argument("--color-model", default=None,
                   help="colour model JSON; default: the packaged model of the run's scene (ColorModel.for_scene), "
                        "else the shipped one")
    e.add_argument("--frames", default=None, help="frame range START:STOP[:STEP] of a run (default all)")
    e.add_argument("--limit", type=int, default=None, help="photo folder: score only the first N photos")
    e.add_argument("--detections", default=None,
                   help="run only: read OUT/<stem>.json from this folder (trunkslam detect) instead of detecting")
    e.add_argument("--json", action="store_true", help="print the scores as JSON")
    e.set_defaults(func=_run_eval)


def _load_model(path):
    if path is None:
        return None
    from landmarks._color import ColorModel

    return ColorModel.load(path)


def _run_detect(args) -> int:
    from pathlib import Path

    from landmarks._detector import run_detector
    from landmarks._draw import save_grouping_panels, save_overlay
    from landmarks._evaluate import read_rgb
    from landmarks._io import write_detections

    model = _load_model(args.color_model)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    images = list(args.images)
    it = images
    if len(images) > 5:
        from tqdm import tqdm

        it = tqdm(images, desc="detect", unit="image", file=sys.stderr)
    stems: dict[str, int] = {}
    for name in it:
        try:
            rgb = read_rgb(name)
            steps = run_detector(rgb, method=args.method, color_model=model, all_stages=bool(args.stages))
        except (ValueError, TypeError, OSError) as exc:
            msg = str(exc)
            print(f"trunkslam detect: {msg if str(name) in msg else f'{name}: {msg}'}", file=sys.stderr)
            failed += 1
            continue
        stem = Path(name).stem
        if stem in stems:  # same file name in two folders: keep both
            stems[stem] += 1
            stem = f"{stem}_{stems[stem]}"
        else:
            stems[stem] = 0
        write_detections(out / f"{stem}.json", steps.trunks, image=str(name), method=args.method)
        save_overlay(out / f"{stem}.png", steps.image, steps.trunks)
        if args.stages:
            save_grouping_panels(out / f"{stem}_grouping.png", steps)
            if steps.stages is not None:
                from landmarks._stages import save_stage_panels

                save_stage_panels(steps.stages, out / f"{stem}_stages")
        if len(images) <= 5:
            print(f"{name}: {len(steps.trunks)} trunk(s) -> {out / (stem + '.json')}")
    if failed:
        print(f"trunkslam detect: {failed} of {len(images)} image(s) could not be processed", file=sys.stderr)
        return 1
    return 0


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


def format_table(scores) -> str:
    """The thesis's table (3.1/3.2 combined) with one column per method."""
    rows = [
        ("N", lambda s: f"{s.N}"),
        ("C", lambda s: f"{s.C}"),
        ("F", lambda s: f"{s.F}" + ("*" if s.false_alarm_lower_bound else "")),
        ("M", lambda s: f"{s.M}"),
        ("recall", lambda s: _pct(s.recall)),
        ("false alarm", lambda s: _pct(s.false_alarm) + ("*" if s.false_alarm_lower_bound else "")),
        ("miss", lambda s: _pct(s.miss)),
        ("clean", lambda s: f"{s.clean} ({_pct(s.clean_rate)})"),
        ("noisy", lambda s: f"{s.noisy}"),
        ("precision", lambda s: _pct(s.precision)),
        ("F1", lambda s: f"{s.f1:.3f}" if s.f1 == s.f1 else "n/a"),
        ("frames", lambda s: f"{s.frames}"),
        ("ms/frame", lambda s: f"{s.ms_per_frame:.0f}" if s.ms_per_frame == s.ms_per_frame else "n/a"),
    ]
    w0 = max(len(r[0]) for r in rows)
    cols = [[f(s) for _, f in rows] for s in scores]
    widths = [max(len(s.method), *(len(c) for c in col)) for s, col in zip(scores, cols)]
    lines = [" " * w0 + "  " + "  ".join(s.method.rjust(w) for s, w in zip(scores, widths))]
    for k, (name, _) in enumerate(rows):
        lines.append(name.ljust(w0) + "  " + "  ".join(col[k].rjust(w) for col, w in zip(cols, widths)))
    if any(s.false_alarm_lower_bound for s in scores):
        lines.append("* photo folder: only annotated trunks are ground truth; false alarms are a lower bound")
    return "\n".join(lines)


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.1f}%"


def _run_eval(args) -> int:
    import json
    from pathlib import Path

    from landmarks._evaluate import evaluate_photos, evaluate_run

    path = Path(args.path)
    if not path.is_dir():
        raise ValueError(f"RUN_DIR|PHOTO_DIR: {str(path)!r} is not a folder")
    methods = args.method or list(_METHODS)
    model = _load_model(args.color_model)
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
            scores.append(evaluate_run(path, m, color_model=model, frames=frames, detections_dir=det,
                                       progress=True))
        else:
            scores.append(evaluate_photos(path, m, color_model=model, limit=args.limit, progress=True))
    if args.json:
        doc = {"path": str(path), "kind": "run" if is_run else "photos",
               "false_alarm_lower_bound": not is_run, "methods": {s.method: s.to_dict() for s in scores}}
        print(json.dumps(doc, indent=1))
    else:
        print(f"{path} ({'simulator run' if is_run else 'photo folder'})")
        print(format_table(scores))
    return 0
