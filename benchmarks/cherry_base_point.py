"""The cherry photos' clean rate scored at two true base points: the mask's lowest-row centre and its bottom edge's midpoint.

docs/formats.md puts a masked photo's true base at the centre of the mask's lowest row. Many cherry polygons end in
a slanted edge drawn across the trunk, so that row is one corner of the edge, up to half a width beside the trunk's
axis. This benchmark scores the same detections (``landmarks.detect_trunks``, the default) once by that rule and once
with the base at the midpoint of the bottom edge: over the columns of the mask piece whose lowest pixel lies within
one mean width of the piece's lowest row, the mean column and the mean of those lowest pixels' rows. Detections,
assignment and widths are the rule's; only the base point of the clean test differs. The blocks are those of
``benchmarks/bench_photos.py``.

    .venv/bin/python benchmarks/cherry_base_point.py [--blocks tuning,validation] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def bottom_edge_midpoint(piece: np.ndarray, width: float) -> tuple[float, float]:
    """(u, v) of the midpoint of a mask piece's bottom edge (see the module's docstring)."""
    cols = np.flatnonzero(piece.any(axis=0))
    low = piece.shape[0] - 1 - np.argmax(piece[::-1, cols], axis=0)  # each column's lowest pixel
    sel = low >= low.max() - max(width, 2.0)
    return float(cols[sel].mean()), float(low[sel].mean())


def score(folder: Path, stems: list[str]) -> dict:
    """Found, and clean at the lowest-row centre and at the bottom edge's midpoint, over one block."""
    import cv2
    from tqdm import tqdm

    from landmarks import detect_trunks
    from landmarks._color_fit import trunk_mask_from_array
    from landmarks._evaluate import evaluate_frame, photo_ground_truth, read_rgb

    n = found = clean_row = clean_edge = 0
    for stem in tqdm(stems, desc="cherry", unit="photo"):
        rgb = read_rgb(next((folder / "images").glob(f"{stem}.*")))
        raw = cv2.imread(str(folder / "masks" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        if raw.ndim == 3:
            raw = cv2.cvtColor(raw[..., :3], cv2.COLOR_BGR2RGB)
        lab, labels = photo_ground_truth(trunk_mask_from_array(raw, stem))
        dets = detect_trunks(rgb)
        res = evaluate_frame(dets, lab, labels)
        info = {t["tree_id"]: t for t in labels["trunks"]}
        n += res.N
        for d in res.correct:
            t = info[res.assigned[d]]
            base, w = np.asarray(dets[d].base), t["width_px"]
            found += 1
            clean_row += bool(np.hypot(*(base - t["base_uv"])) < w / 2)
            clean_edge += bool(np.hypot(*(base - bottom_edge_midpoint(lab == t["tree_id"] + 1, w))) < w / 2)
    return {"N": n, "found": found / max(n, 1), "clean_lowest_row": clean_row / max(found, 1),
            "clean_bottom_edge": clean_edge / max(found, 1)}


def main(argv=None) -> int:
    from bench_photos import BLOCKS, SHARED, _stems

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blocks", default="tuning,validation", help="cherry blocks to score (tuning, validation, held-out)")
    ap.add_argument("--data", default=str(SHARED), help="folder holding cherry/")
    a = ap.parse_args(argv)
    blocks = a.blocks.split(",")
    bad = [b for b in blocks if b not in BLOCKS["cherry"]]
    if bad:
        raise SystemExit(f"--blocks: unknown {bad}; expected some of {', '.join(BLOCKS['cherry'])}")
    folder = Path(a.data) / "cherry"
    if not (folder / "images").is_dir():
        raise SystemExit(f"{folder}: no images/ folder; give --data the folder holding cherry/")
    print("| block | N | found | clean (lowest-row centre) | clean (bottom edge's midpoint) |\n|---|---|---|---|---|")
    for b in blocks:
        s = score(folder, _stems(folder, *BLOCKS["cherry"][b]))
        print(f"| {b} | {s['N']} | {s['found']:.3f} | {s['clean_lowest_row']:.3f} | {s['clean_bottom_edge']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
