"""benchmarks/displaced_bases.py: what a drawn mask says covers the rows between a base and its true foot."""

import importlib.util
import sys
from pathlib import Path

import numpy as np

_SPEC = importlib.util.spec_from_file_location(
    "displaced_bases", Path(__file__).resolve().parents[2] / "benchmarks" / "displaced_bases.py")
db = importlib.util.module_from_spec(_SPEC)
sys.modules["displaced_bases"] = db
_SPEC.loader.exec_module(db)


def test_each_class_from_a_drawn_mask():
    # tree 3 (mask value 4) in columns 40..49 down to row 79, its base detected at row 60, true foot at row 79
    mask = np.zeros((100, 100), dtype=np.int32)
    mask[:80, 40:50] = 4
    ranges = {4: 12.0, 6: 8.0, 7: 20.0}
    args = dict(own=4, ranges=ranges, u=44.5, v=60.0, width=10.0, foot_v=79.0, range_m=12.0)
    got = {"own": db.classify(mask, **args)}
    hidden = mask.copy()
    hidden[61:, 30:60] = 0                       # a bush (no tree) in front of the lowest rows
    got["bush"] = db.classify(hidden, **args)
    nearer = hidden.copy()
    nearer[61:, 38:52] = 6                       # a nearer tree (8 m) over them
    got["nearer"] = db.classify(nearer, **args)
    farther = hidden.copy()
    farther[61:, 38:52] = 7                      # a farther tree (20 m) seen there instead: neither rule holds
    got["farther"] = db.classify(farther, **args)
    got["below"] = db.classify(mask, **{**args, "v": 85.0})
    want = {"own": "own trunk", "bush": "not a tree", "nearer": "nearer trunk", "farther": "mixed",
            "below": "below the foot"}
    assert got == want, f"got {got}, expected {want}"
