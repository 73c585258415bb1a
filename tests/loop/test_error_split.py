"""benchmarks/error_split.py: the variants' parsing and what each change does to one frame's detections."""

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from landmarks._detector import Trunk
from trunkslam._closed_loop import LoopParams

_SPEC = importlib.util.spec_from_file_location(
    "error_split", Path(__file__).resolve().parents[2] / "benchmarks" / "error_split.py")
es = importlib.util.module_from_spec(_SPEC)
sys.modules["error_split"] = es
_SPEC.loader.exec_module(es)


def _trunk(u, v):
    side = np.array([[u - 5.0, v], [u - 5.0, v - 50.0]])
    return Trunk(base=(u, v), top=(u, v - 50.0), left=side, right=side + [10.0, 0.0], width=10.0, score=1.0)


RUN = SimpleNamespace(trees=[SimpleNamespace(tree_id=7, kind="tree"), SimpleNamespace(tree_id=8, kind="rock")],
                      camera=SimpleNamespace(width=640))
FRAMES = [[_trunk(100.0, 300.0), _trunk(200.0, 310.0), _trunk(400.0, 320.0)]]
MATCH = [[(7, (103.0, 280.0)), None, (8, (401.0, 321.0))]]   # a tree, a false alarm, a labelled non-tree


def test_parse_variant_names_the_unknown_change():
    assert es.parse_variant("u+v+nofa") == {"u", "v", "nofa"}
    assert es.parse_variant("cur") == frozenset()
    with pytest.raises(ValueError, match=r"'u\+w'.*\['w'\]"):
        es.parse_variant("u+w")


@pytest.mark.parametrize("spec, expected", [
    ("cur", [(100.0, 300.0), (200.0, 310.0), (400.0, 320.0)]),
    ("u", [(103.0, 300.0), (200.0, 310.0), (401.0, 320.0)]),
    ("v", [(100.0, 280.0), (200.0, 310.0), (400.0, 321.0)]),
    ("u+v+nofa", [(103.0, 280.0), (401.0, 321.0)]),
])
def test_each_change_moves_only_the_matched_bases_or_drops_the_false_alarms(spec, expected):
    det = es.build(RUN, FRAMES, MATCH, es.parse_variant(spec), "gtsam", LoopParams.dense_stand())[0]
    np.testing.assert_allclose(det.bases, np.array(expected), err_msg=f"{spec}: {det.bases} against {expected}")
    assert det.tree_ids == [None] * len(expected), det.tree_ids
