"""``trunkslam detect``: the trunk detector on image files and folders (thesis chapter 2)."""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["register", "list_images", "read_color_image", "check_output_dir", "check_output_file", "PRESETS",
           "preset_params"]

_METHODS = ("edgeflow", "gabor", "asmar")
#: Image file extensions taken from a folder (lower case).
IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Named detector presets (``DetectorParams.default`` / ``DetectorParams.thesis``).
PRESETS = ("default", "thesis")


def register(subparsers) -> None:
    """Add the ``detect`` subcommand to the ``trunkslam`` parser."""
    p = subparsers.add_parser(
        "detect",
        help="detect tree trunks in images (one detection JSON and one overlay PNG per image)",
        description=(
            "Detect tree trunks (Ali 2010, chapter 2) in IMAGES and write, per image, OUT/<stem>.json "
            "(format trunkslam-detections/1, docs/formats.md) and OUT/<stem>.png (trunk sides drawn thick, "
            "a diamond at each base, as in thesis figure 2.1). With --stages also OUT/<stem>_grouping.png "
            "(the grouping steps, figure 2.37) and part 1's stage panels under OUT/<stem>_stages/. "
            "A folder stands for the images in it (extensions " + ", ".join(IMAGE_EXT) + "), sorted by "
            "file name. The detector needs colour: a grayscale image file (one channel, or gray and "
            "alpha) is refused. An image that cannot be read or is refused is reported and skipped; the "
            "others are still processed and the exit status is 1 at the end."
        ),
    )
    p.add_argument("images", nargs="+", help="image files (RGB colour; PNG, JPEG, ...) or folders of them")
    p.add_argument("--method", choices=_METHODS, default="edgeflow", help="edge detector / method (default edgeflow)")
    p.add_argument("--preset", choices=PRESETS, default="default",
                   help="detector parameters: 'default' (the thesis with this package's additions) or 'thesis' "
                        "(chapter 2 as written, every addition off; DetectorParams.thesis)")
    p.add_argument("--color-model", default=None, help="colour model JSON (trunkslam train-color); default: packaged")
    p.add_argument("--out", required=True, help="output folder (created; must be writable)")
    p.add_argument("--stages", action="store_true", help="also write the grouping-step and stage panels")
    p.set_defaults(func=_run_detect)


def preset_params(name: str):
    """The ``DetectorParams`` of a preset name (one of :data:`PRESETS`)."""
    from landmarks._detector import DetectorParams

    if name not in PRESETS:
        raise ValueError(f"--preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    return DetectorParams.thesis() if name == "thesis" else DetectorParams.default()


def list_images(items, what: str = "IMAGES") -> list:
    """Files of ``items``: a file as given (unchanged), a folder as its image files (Paths) sorted by name.

    Numeric stems sort by number (2.png before 10.png), then the others by name. Raises ValueError
    for an item that is neither a file nor a folder, or a folder without images.
    """
    files: list = []
    for a in items:
        p = Path(a)
        if p.is_dir():
            inside = [f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_EXT]
            if not inside:
                raise ValueError(f"{what}: folder {str(p)!r} holds no image ({', '.join(IMAGE_EXT)}); "
                                 "give image files or a folder of them")
            files += sorted(inside, key=lambda f: (0, int(f.stem), "") if f.stem.isdigit() else (1, 0, f.name))
        elif p.is_file():
            files.append(a)
        else:
            raise ValueError(f"{what}: {str(a)!r} is neither a file nor a folder; check the path")
    return files


def read_color_image(path):
    """Read an image file as RGB uint8; refuse a grayscale file.

    Raises
    ------
    ValueError
        Naming the file: it does not exist, cannot be decoded, or holds one channel (gray) or two
        (gray and alpha). The detector needs colour: the colour distance map (thesis 2.2.2) and the
        colour check of 2.7.5.2 are computed from each pixel's RGB value, which a gray image does
        not have.
    """
    import cv2
    import numpy as np

    from landmarks._evaluate import read_rgb

    rgb = read_rgb(path)  # decoded as before (8-bit, EXIF orientation applied); names a missing or bad file
    a = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    channels = 3 if a is None else (1 if a.ndim == 2 else a.shape[2])
    if channels < 3:
        raise ValueError(
            f"{path}: grayscale image ({channels} channel{'s' if channels > 1 else ''}); the detector needs "
            "a colour (RGB) image, since the tree colour distance map and the colour check (thesis 2.2, "
            "2.7.5.2) are computed from each pixel's colour. Give the colour original of the image.")
    return rgb


def _writable_ancestor(p: Path, option: str, target: Path) -> None:
    """Raise ValueError unless the nearest existing ancestor of ``p`` is a folder we can write in."""
    import tempfile

    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{option} {str(target)!r}: {str(probe)!r} is a file, so no folder can be made there; "
                         "choose another path")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as exc:
        raise ValueError(f"{option} {str(target)!r}: cannot write in {str(probe)!r} ({exc.strerror or exc}); "
                         "choose a writable folder or change its permissions") from None


def check_output_dir(path, option: str = "--out") -> Path:
    """Check, before any work, that ``path`` is or can become a folder we can write in.

    Raises ValueError naming the path and the fix: an existing file, a file among its parents, or a
    folder without write permission.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {str(p)!r} is an existing file, not a folder; give a folder path "
                         "(created if missing) or move the file away")
    _writable_ancestor(p, option, p)
    return p


def check_output_file(path, option: str = "-o") -> Path:
    """Check, before any work, that the file ``path`` can be written (its folder exists and is writable).

    An existing file is overwritten; an existing folder, a missing parent folder or a parent without
    write permission raise ValueError naming the path and the fix.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {str(p)!r} is a folder; give the path of the file to write, e.g. "
                         f"{str(p / 'model.json')!r}")
    if not p.parent.is_dir():
        raise ValueError(f"{option} {str(p)!r}: folder {str(p.parent)!r} does not exist; create it first")
    _writable_ancestor(p.parent, option, p)
    return p


def _load_model(path):
    if path is None:
        return None
    from landmarks._color import ColorModel

    return ColorModel.load(path)


def _run_detect(args) -> int:
    from landmarks._detector import run_detector
    from landmarks._draw import save_grouping_panels, save_overlay
    from landmarks._io import write_detections

    out = check_output_dir(args.out, "--out")
    images = list_images(args.images)
    params = preset_params(args.preset)
    model = _load_model(args.color_model)
    out.mkdir(parents=True, exist_ok=True)
    failed = 0
    it = images
    if len(images) > 5:
        from tqdm import tqdm

        it = tqdm(images, desc="detect", unit="image", file=sys.stderr)
    stems: dict[str, int] = {}
    for name in it:
        try:
            rgb = read_color_image(name)
            steps = run_detector(rgb, method=args.method, color_model=model, params=params,
                                 all_stages=bool(args.stages))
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
