"""``trunkslam train-color IMAGES --masks MASKS -o model.json``: fit the tree colour model (2.2.1)."""

from __future__ import annotations

from ._cli_detect import IMAGE_EXT as _IMAGE_EXT

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``train-color`` subcommand to the ``trunkslam`` parser."""
    p = subparsers.add_parser(
        "train-color",
        help="fit the tree colour GMM (thesis 2.2.1) from images and trunk masks",
        description=(
            "Fit the Gaussian mixture tree colour model of thesis section 2.2.1 (EM from k-means, "
            "number of components by MDL, Eq. 2.6, unless --components) on the trunk pixels of "
            "IMAGES, after a 5x5 median filter, and write it as JSON. IMAGES is a folder (or image "
            "files); masks are paired by file stem (images/K.jpg <-> masks/K.png). In a single-channel "
            "mask any non-zero pixel is trunk; in a colour mask (128, 0, 0) is trunk. Without --masks "
            "every pixel is used (images that are crops of bark)."
        ),
    )
    p.add_argument("images", nargs="+", help="folder of images, or image files")
    p.add_argument("--masks", help="folder of masks paired with the images by file stem")
    p.add_argument("-o", "--output", required=True,
                   help="output model JSON (its folder must exist and be writable; an existing file is replaced)")
    p.add_argument("--components", type=int, default=None, help="number of components (default: MDL)")
    p.add_argument("--max-components", type=int, default=8, help="largest K tried by MDL (default 8)")
    p.add_argument("--max-pixels", type=int, default=60000, help="training pixels subsampled to this many")
    p.add_argument("--every", type=int, default=1, help="use every N-th image (sorted by stem; default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pixel subsampling and of k-means (default 0)")
    p.add_argument("--provenance", default="", help="free text stored in the model's provenance")
    p.set_defaults(func=_run)


def _list_images(args_images):
    from pathlib import Path

    from ._cli_detect import list_images

    def key(f):
        return (0, int(f.stem), "") if f.stem.isdigit() else (1, 0, f.stem)

    return sorted((Path(f) for f in list_images(args_images)), key=key)


def _read_rgb(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {str(path)!r}.")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _read_mask(path):
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ValueError(f"cannot read mask {str(path)!r}.")
    if m.ndim == 3:
        m = cv2.cvtColor(m[..., :3], cv2.COLOR_BGR2RGB)
    return m


def _run(args) -> int:
    from pathlib import Path

    from tqdm import tqdm

    from ._cli_detect import check_output_file
    from ._color_fit import ColorTrainParams, fit_color_model

    check_output_file(args.output, "-o")
    files = _list_images(args.images)
    if args.every < 1:
        raise ValueError(f"--every must be >= 1; got {args.every}.")
    files = files[:: args.every]
    if not files:
        raise ValueError("no images found in IMAGES (extensions: " + ", ".join(_IMAGE_EXT) + ").")
    images, masks = [], []
    mdir = Path(args.masks) if args.masks else None
    if mdir is not None and not mdir.is_dir():
        raise ValueError(f"--masks {args.masks!r} is not a folder.")
    for f in tqdm(files, desc="reading", unit="img", disable=len(files) < 20):
        if mdir is not None:
            cand = [mdir / (f.stem + e) for e in (".png",) + _IMAGE_EXT]
            mf = next((c for c in cand if c.is_file()), None)
            if mf is None:
                raise ValueError(f"no mask for image {f.name} in {str(mdir)!r} (expected {f.stem}.png).")
            masks.append(_read_mask(mf))
        images.append(_read_rgb(f))
    params = ColorTrainParams(max_components=args.max_components, max_pixels=args.max_pixels, seed=args.seed)
    prov = {"description": args.provenance, "images": len(images),
            "image_source": [str(Path(a)) for a in args.images], "mask_source": args.masks,
            "every": args.every, "tool": "trunkslam train-color"}
    model = fit_color_model(images, masks if mdir is not None else None, n_components=args.components,
                            params=params, provenance=prov, progress=True)
    model.save(args.output)
    print(f"wrote {args.output}: K = {model.n_components} components from "
          f"{model.provenance['training_pixels']} pixels of {len(images)} images")
    return 0
