"""The detector's targets on the real photographs, per block of photos and per method.

Vineyard (``../shared/data/vine``, every trunk boxed, the box rule of docs/formats.md, boxes >= 40 px):
recall, precision, F1 and clean. Cherry (``../shared/data/cherry``, the centre trunk masked, in one or more
pieces): recall and clean over the mask's pieces, and per photo the annotated trunk found (a correct
detection on any piece) and its base clean (of the found ones: a clean detection on the piece holding the
trunk's lowest row); false alarms are a lower bound there. The photos are
split by blocks of photo numbers (neighbours are near-duplicate views); the blocks are fixed:

    vine   tuning SAM_4477..SAM_4833 (4477:4834), validation 4834:4980, held-out 4980:5150
    cherry tuning K 0..159 (0:160), validation 160:240, held-out 240:321

Defaults were chosen on the tuning and validation blocks; the held-out blocks are for the final report.
Methods: ``edgeflow`` (the default), ``asmar`` (the intensity-only baseline) and ``thesis`` (edgeflow
with ``DetectorParams.thesis()``).

    .venv/bin/python benchmarks/bench_photos.py [--sets vine,cherry] [--blocks tuning,validation,held-out] \
        [--methods edgeflow,asmar,thesis] [--json out.json] [--md out.md]

Targets: vine recall >= 0.80, precision >= 0.70, clean >= 0.80; cherry photos found >= 90 %, base clean >= 70 %;
asmar's F1 at least 0.10 below edgeflow's.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
BLOCKS = {
    "vine": {"tuning": (4477, 4834), "validation": (4834, 4980), "held-out": (4980, 5150)},
    "cherry": {"tuning": (0, 160), "validation": (160, 240), "held-out": (240, 321)},
}
METHODS = ("edgeflow", "asmar", "thesis")


def _stems(folder: Path, lo: int, hi: int) -> list[str]:
    out = []
    for f in sorted((folder / "images").iterdir()):
        nums = re.findall(r"\d+", f.stem)
        if nums and lo <= int(nums[-1]) < hi:
            out.append(f.stem)
    return out


def score_block(kind: str, folder: Path, block: str, method: str):
    """DetectorScore of one method on one block of one photo set."""
    from landmarks import evaluate_box_photos, evaluate_photos
    from landmarks._detector import DetectorParams

    params = DetectorParams.thesis() if method == "thesis" else None
    m = "edgeflow" if method == "thesis" else method
    stems = _stems(folder, *BLOCKS[kind][block])
    if kind == "vine":
        s = evaluate_box_photos(folder, m, detector_params=params, photos=stems, progress=True)
    else:
        s = evaluate_photos(folder, m, detector_params=params, photos=stems, progress=True)
    s.method = method
    return s


def _row(kind, block, s) -> str:
    if kind == "vine":
        return (f"| vine | {block} | {s.method} | {s.frames} | {s.N} | {s.recall:.3f} | {s.precision:.3f} | "
                f"{s.f1:.3f} | {s.clean_rate:.3f} | - | - | {s.ms_per_frame:.0f} |")
    return (f"| cherry | {block} | {s.method} | {s.frames} | {s.N} | {s.recall:.3f} | >= {s.precision:.3f}* | "
            f"{s.f1:.3f}* | {s.clean_rate:.3f} | {s.photo_found_rate:.3f} | {s.photo_base_clean_rate:.3f} | "
            f"{s.ms_per_frame:.0f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default="vine,cherry", help="photo sets to score (vine, cherry)")
    ap.add_argument("--blocks", default="tuning,validation,held-out", help="blocks to score")
    ap.add_argument("--methods", default=",".join(METHODS), help="methods: edgeflow, asmar, thesis")
    ap.add_argument("--data", default=str(SHARED), help="folder holding vine/ and cherry/")
    ap.add_argument("--json", default=None, help="write the scores as JSON here")
    ap.add_argument("--md", default=None, help="write the table as markdown here")
    a = ap.parse_args(argv)
    sets = a.sets.split(",")
    blocks = a.blocks.split(",")
    methods = a.methods.split(",")
    for name, given, allowed in (("--sets", sets, BLOCKS), ("--blocks", blocks, BLOCKS["vine"]),
                                 ("--methods", methods, METHODS)):
        bad = [x for x in given if x not in allowed]
        if bad:
            raise SystemExit(f"{name}: unknown {bad}; expected some of {', '.join(allowed)}")
    for out in (a.json, a.md):
        if out is not None and Path(out).is_dir():
            raise SystemExit(f"{out}: is a folder; give a file")
    lines = ["| set | block | method | photos | N | recall | precision | F1 | clean | photos found | base clean | ms/photo |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    doc = {}
    for kind in sets:
        folder = Path(a.data) / kind
        if not (folder / "images").is_dir():
            print(f"{folder}: absent, skipped", file=sys.stderr)
            continue
        for block in blocks:
            for method in methods:
                s = score_block(kind, folder, block, method)
                lines.append(_row(kind, block, s))
                doc.setdefault(kind, {}).setdefault(block, {})[method] = s.to_dict()
                print(lines[-1], flush=True)
    table = "\n".join(lines) + ("\n\n* cherry: only the centre trunk is masked; precision and F1 are lower bounds. N, recall "
                                "and clean count the mask's pieces; photos found and base clean count the photos "
                                "(docs/formats.md).\n")
    print(table)
    if a.md:
        Path(a.md).write_text(table)
    if a.json:
        Path(a.json).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
