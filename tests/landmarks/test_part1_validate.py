"""Input validation shared by the detector entry points (landmarks._validate.check_image)."""

import numpy as np
import pytest

from landmarks import check_image, color_distance_map, compute_stages
from landmarks._validate import check_map


def test_uint8_and_float_are_accepted_and_scaled():
    u8 = np.full((20, 30, 3), 255, np.uint8)
    out = check_image(u8)
    assert out.dtype == np.float32 and out.shape == (20, 30, 3) and out.max() == pytest.approx(1.0)
    f = np.full((20, 30, 3), 0.25)
    assert check_image(f).dtype == np.float32 and check_image(f)[0, 0, 0] == pytest.approx(0.25)


@pytest.mark.parametrize("bad, exc, msg", [
    ([[1, 2, 3]], TypeError, "numpy array"),
    (np.zeros((20, 20), np.uint8), ValueError, "grayscale.*colour distance map"),
    (np.zeros((20, 20, 1), np.uint8), ValueError, "grayscale"),
    (np.zeros((20, 20, 4), np.uint8), ValueError, "alpha"),
    (np.zeros((20, 20, 2), np.uint8), ValueError, r"\(H, W, 3\)"),
    (np.zeros((0, 0, 3), np.uint8), ValueError, "empty"),
    (np.zeros((8, 40, 3), np.uint8), ValueError, "too small: 8x40"),
    (np.zeros((20, 20, 3), np.uint16), TypeError, "uint16"),
    (np.zeros((20, 20, 3), bool), TypeError, "bool"),
    (np.full((20, 20, 3), 2.0), ValueError, r"values in \[2, 2\]; expected \[0, 1\]"),
    (np.full((20, 20, 3), -0.1), ValueError, r"expected \[0, 1\]"),
])
def test_bad_images_are_refused_with_a_clear_message(bad, exc, msg):
    with pytest.raises(exc, match=msg):
        check_image(bad)


def test_nan_is_refused_everywhere():
    img = np.zeros((20, 20, 3), np.float32)
    img[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match="1 NaN or infinite"):
        check_image(img)
    with pytest.raises(ValueError, match="NaN"):
        compute_stages(img)
    with pytest.raises(ValueError, match="NaN"):
        color_distance_map(img)


def test_name_appears_in_message():
    with pytest.raises(ValueError, match="frame is grayscale"):
        check_image(np.zeros((30, 30)), name="frame")


def test_check_map():
    assert check_map(np.zeros((4, 5), np.int32)).dtype == np.float32
    with pytest.raises(ValueError, match="shape \\(3, 3\\)"):
        check_map(np.zeros((4, 5)), shape=(3, 3))
    with pytest.raises(ValueError, match="single-channel"):
        check_map(np.zeros((4, 5, 3)))
    with pytest.raises(TypeError, match="complex"):
        check_map(np.zeros((4, 5), complex))
