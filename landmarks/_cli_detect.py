"""``trunkslam detect``: the trunk detector on image files (thesis chapter 2)."""

from __future__ import annotations

import sys

__all__ = ["register"]

_METHODS = ("edgeflow", "gabor", "asmar")


def register(subparsers) -> None:
    """Add the ``detect`` subcommand to the ``trunkslam`` parser."""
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
