"""The edge-mask tables 2.5-2.7 of thesis section 2.7.5.2, entry by entry, on drawn masks.

Two vertical sides (u = 40 left, u = 70 right) around a tree-coloured region, so that the geometry and
the colour check accept the pair; only the polarities written into the intensity and colour masks
change. The expected decisions are the printed tables, copied here from the thesis. Table 2.5 is read
with rows = S1 (the left side), as the text of 2.7.5.2 reads it (a trunk's left side negative and its right
side positive in the colour mask are accepted, a positive left side rejected); table 2.7 with rows = the
intensity decision, columns = the colour decision (its corner label "Intensity/Color"). As printed, the
intensity decision's accept and reject rows of table 2.7 are the same: only an indeterminate intensity side
changes the outcome.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from landmarks._detector import DetectorParams
from landmarks._symmetry import SymmetryParams, group_symmetry
from landmarks._symmetry_checks import verify_pair

H, W, U0, U1 = 160, 120, 40, 70
NAMES = {-1: "negative", 0: "indeterminate", 1: "positive"}

# Table 2.5 (colour), rows S1 = left side, columns S2 = right side (negative, indeterminate, positive)
T25 = {-1: "R U A", 0: "R U U", 1: "R R R"}
# Table 2.6 (intensity), same layout
T26 = {-1: "R U A", 0: "U U U", 1: "A U R"}
# Table 2.7 (confirmation), rows the intensity decision, columns the colour decision (A, U, R)
T27 = {"A": "A R A", "U": "A R R", "R": "A R A"}
# polarities (S1, S2) that give each decision, in either table
GIVES = {"A": (-1, 1), "U": (0, 0)}
GIVES_REJECT = {"intensity": (1, 1), "colour": (1, -1)}


def _decision(table: dict, p1: int, p2: int) -> str:
    return table[p1].split()[p2 + 1]


def _final(d_int: str, d_col: str) -> str:
    return T27[d_int].split()["AUR".index(d_col)]


def _pols(which: str, d: str) -> tuple[int, int]:
    return GIVES_REJECT[which] if d == "R" else GIVES[d]


def _maps(int_pols, col_pols):
    cdm = np.full((H, W), 0.8, np.float32)
    cdm[:, U0 + 1 : U1] = 0.1  # tree-coloured between the sides
    mi = np.zeros((H, W), np.int8)
    mc = np.zeros((H, W), np.int8)
    mi[:, U0], mi[:, U1] = int_pols
    mc[:, U0], mc[:, U1] = col_pols
    return cdm, mi, mc


def _sides():
    v = np.arange(20, 141, dtype=float)
    return np.column_stack([np.full_like(v, U0), v]), np.column_stack([np.full_like(v, U1), v])


def _kept(int_pols, col_pols, p: SymmetryParams) -> bool:
    cdm, mi, mc = _maps(int_pols, col_pols)
    pairs = group_symmetry(list(_sides()), cdm, mi, mc, p)
    assert len(pairs) <= 1, f"two sides give at most one pair, got {len(pairs)}"
    return len(pairs) == 1


@pytest.fixture(scope="module")
def thesis_symmetry() -> SymmetryParams:
    return DetectorParams.thesis().symmetry


@pytest.mark.parametrize("d_int,d_col", list(itertools.product("AUR", "AUR")))
def test_table_2_7_each_cell_decides_the_pair(thesis_symmetry, d_int, d_col):
    ip, cp = _pols("intensity", d_int), _pols("colour", d_col)
    assert _decision(T26, *ip) == d_int and _decision(T25, *cp) == d_col  # the test's own inputs
    want = _final(d_int, d_col) == "A"
    got = _kept(ip, cp, thesis_symmetry)
    assert got == want, (f"intensity {d_int} {ip}, colour {d_col} {cp}: table 2.7 says "
                         f"{'accept' if want else 'reject'}, the detector {'kept' if got else 'dropped'} the pair")


@pytest.mark.parametrize("c1,c2", list(itertools.product((-1, 0, 1), repeat=2)))
def test_table_2_5_each_entry_through_the_confirmation(thesis_symmetry, c1, c2):
    # the colour decision is told apart by two intensity decisions: with intensity unknown only a colour
    # accept passes, with intensity accept everything but a colour unknown passes (table 2.7)
    d_col = _decision(T25, c1, c2)
    for d_int in "UA":
        want = _final(d_int, d_col) == "A"
        got = _kept(GIVES[d_int], (c1, c2), thesis_symmetry)
        assert got == want, (f"colour S1 {NAMES[c1]}, S2 {NAMES[c2]} (table 2.5: {d_col}) with intensity "
                             f"{d_int}: expected {'kept' if want else 'dropped'}, got {'kept' if got else 'dropped'}")


@pytest.mark.parametrize("i1,i2", list(itertools.product((-1, 0, 1), repeat=2)))
def test_table_2_6_each_entry(thesis_symmetry, i1, i2):
    d_int = _decision(T26, i1, i2)
    # through table 2.7 with a colour reject: only an intensity unknown rejects
    want = _final(d_int, "R") == "A"
    got = _kept((i1, i2), GIVES_REJECT["colour"], thesis_symmetry)
    assert got == want, (f"intensity S1 {NAMES[i1]}, S2 {NAMES[i2]} (table 2.6: {d_int}) with colour reject: "
                         f"expected {'kept' if want else 'dropped'}, got {'kept' if got else 'dropped'}")
    # the intensity mask alone (no colour): the pair is dropped exactly when table 2.6 rejects
    s1, s2 = _sides()
    _, mi, _ = _maps((i1, i2), (0, 0))
    p = SymmetryParams(use_color=False)
    got = verify_pair(s1, s2, None, mi, None, p)
    assert got == (d_int != "R"), f"intensity alone, table 2.6 {d_int}: verify_pair gave {got}"


def test_the_default_uses_the_same_tables():
    # the default's additions (border sides, interior test, ...) do not change the mask decision of
    # a pair away from the borders
    p = DetectorParams.default().symmetry
    for d_int, d_col in itertools.product("AUR", "AUR"):
        ip, cp = _pols("intensity", d_int), _pols("colour", d_col)
        cdm, mi, mc = _maps(ip, cp)
        pairs = [t for t in group_symmetry(list(_sides()), cdm, mi, mc, p) if t.border == 0]
        want = _final(d_int, d_col) == "A"
        assert (len(pairs) == 1) == want, (d_int, d_col, len(pairs), want)
