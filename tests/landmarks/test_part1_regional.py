"""Regional attributes (2.6): edge classification masks, contour polarity, suitable band, band stats."""

import numpy as np
import pytest

from landmarks import EdgeMaskParams, band_statistics, contour_polarity, edge_classification_mask, suitable_band
from landmarks._regional import horizontal_doog


def test_doog_sign_convention_of_2_7_5_2():
    # a dark trunk in a bright colour distance map: left side negative, right side positive
    cdm = np.ones((30, 60), np.float32)
    cdm[:, 20:40] = 0.0
    lab, r = edge_classification_mask(cdm, return_response=True)
    assert r[15, 19] < -0.3 and r[15, 40] > 0.3
    assert lab[15, 19] == -1 and lab[15, 39] == 1 and lab[15, 30] == 0 and lab[15, 5] == 0
    assert lab.dtype == np.int8 and set(np.unique(lab)) <= {-1, 0, 1}
    ramp = np.tile(np.linspace(0, 1, 50, dtype=np.float32), (10, 1))
    assert (horizontal_doog(ramp)[:, 10:40] > 0).all()


def test_indeterminate_threshold():
    m = np.zeros((10, 40), np.float32)
    m[:, 20:] = 0.03  # a faint step
    assert not edge_classification_mask(m, EdgeMaskParams(indeterminate=0.05)).any()
    assert edge_classification_mask(m, EdgeMaskParams(indeterminate=0.001)).max() == 1


def test_contour_polarity_by_majority():
    mask = np.zeros((10, 10), np.int8)
    mask[0:3, 2] = 1
    mask[3, 2] = -1
    c = np.array([[2, 0], [2, 1], [2, 2], [2, 3]])
    assert contour_polarity(c, mask) == 1
    mask[0, 2] = -1
    assert contour_polarity(c, mask) == 0  # 2 vs 2: indeterminate
    mask[1, 2] = -1
    assert contour_polarity(c, mask) == -1
    assert contour_polarity(np.array([[50, 50], [2, 1]]), mask) == -1  # outside pixels ignored
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        contour_polarity(np.zeros((3, 3)), mask)


def test_suitable_band_without_collision():
    c = np.array([[10, v] for v in range(5)])
    right = suitable_band(c, "right", (20, 30), o=1, w=3)
    assert sorted(set(right[:, 0])) == [12, 13, 14] and len(right) == 15
    left = suitable_band(c, -1, (20, 30))
    assert sorted(set(left[:, 0])) == [6, 7, 8]
    edge = suitable_band(np.array([[1, 0]]), "left", (20, 30))
    assert len(edge) == 0, "band pixels outside the image are dropped"


def test_suitable_band_collision_rule():
    c = np.array([[10, v] for v in range(5)])
    occ = np.zeros((20, 30), bool)
    occ[2, 13] = True  # another contour crosses row 2 at u = 13
    b = suitable_band(c, "right", (20, 30), occupied=occ)
    row2 = sorted(b[b[:, 1] == 2, 0])
    assert row2 == [12], "pixels at and after the collision are deleted"
    assert sorted(b[b[:, 1] == 3, 0]) == [12, 13, 14]
    occ[4, 11] = True  # collision inside the offset: nothing left in row 4
    b = suitable_band(c, "right", (20, 30), occupied=occ)
    assert not (b[:, 1] == 4).any()
    # the contour's own pixels (a slanted contour) are not collisions and not band pixels
    s = np.array([[10, 0], [10, 1], [12, 1]])  # two pixels of the contour in row 1
    own = np.zeros((20, 30), bool)
    own[s[:, 1], s[:, 0]] = True
    b = suitable_band(s, "right", (20, 30), occupied=own)
    assert sorted(b[b[:, 1] == 1, 0]) == [13, 14, 15, 16]  # 12 is the contour itself: skipped, no collision


def test_band_statistics():
    m = np.arange(100, dtype=np.float32).reshape(10, 10)
    band = np.array([[1, 0], [2, 0], [3, 0], [1, 1]])
    st = band_statistics(band, m)
    vals = np.array([1, 2, 3, 11.0])
    assert st.n == 4 and st.mean == pytest.approx(vals.mean()) and st.std == pytest.approx(vals.std())
    assert st.min == 1 and st.max == 11 and st.median == pytest.approx(2.5)
    e = band_statistics(np.zeros((0, 2), int), m)
    assert e.empty and np.isnan(e.mean)
    with pytest.raises(ValueError, match="side must be"):
        suitable_band(band, "up", (10, 10))
