"""The camera and sensor stage on small drawn images: identity when off, each effect's model, checks."""

import dataclasses

import cv2
import numpy as np
import pytest

from scenes import SensorSpec, load_scene, spec_from_dict
from sim._sensor import apply_sensor, sensor_is_identity, sensor_rng


def _img(value=128, size=(48, 64)):
    return np.full(size + (3,), value, np.uint8)


def _bars():
    """A dark vertical bar on a mid-grey field."""
    a = _img(160)
    a[:, 28:36] = 40
    return a


def test_off_is_the_identity_and_every_builtin_scene_has_it_off():
    a = _bars()
    out = apply_sensor(a, SensorSpec(), None)
    assert out is a
    for name in ("park", "forest", "lowcontrast", "urban", "undergrowth"):
        assert sensor_is_identity(load_scene(name).sensor), name


def test_gain_white_balance_and_gamma_follow_their_formulas():
    a = _img(100)
    s = SensorSpec(exposure_gain=1.5, white_balance=(1.2, 1.0, 0.5), gamma=2.0)
    out = apply_sensor(a, s, None).astype(float)
    for c, w in enumerate((1.2, 1.0, 0.5)):
        y = min(255.0, 100 * 1.5 * w)
        expected = 255.0 * (y / 255.0) ** 0.5
        assert abs(out[..., c].mean() - expected) <= 0.5, (c, out[..., c].mean(), expected)


def test_noise_variance_grows_with_the_signal_and_is_seeded_per_frame():
    s = SensorSpec(read_noise_dn=2.0, shot_noise_dn=0.5)
    for level in (40, 200):
        out = apply_sensor(_img(level, (200, 200)), s, sensor_rng(3, 0)).astype(float)
        expected = np.sqrt(2.0 ** 2 + 0.5 * level)
        assert abs(out.std() - expected) / expected < 0.05, (level, out.std(), expected)
    a = _img(120)
    same = [apply_sensor(a, s, sensor_rng(3, 5)) for _ in range(2)]
    assert np.array_equal(same[0], same[1])
    assert not np.array_equal(same[0], apply_sensor(a, s, sensor_rng(3, 6)))
    with pytest.raises(ValueError, match="rng: expected a numpy Generator"):
        apply_sensor(a, s, None)


def test_blur_spreads_an_edge_by_about_its_size():
    a = _bars()
    for s, size in ((SensorSpec(defocus_px=3.0), 6), (SensorSpec(motion_blur_px=8.0), 8)):
        row = apply_sensor(a, s, None)[24, :, 0].astype(float)
        ramp = int(np.sum((row > 42) & (row < 158)))      # pixels between the two levels, both edges
        assert size - 1 <= ramp / 2 <= size + 1, (s, ramp / 2, size)
    vertical = apply_sensor(a, SensorSpec(motion_blur_px=8.0, motion_blur_deg=90.0), None)
    assert np.array_equal(vertical[20:28], a[20:28]), "a vertical blur leaves a vertical bar as it is"


def test_vignetting_darkens_the_corners_by_its_fraction():
    out = apply_sensor(_img(200, (101, 101)), SensorSpec(vignetting=0.3), None).astype(float)
    assert abs(out[50, 50, 0] - 200) <= 0.5 and abs(out[0, 0, 0] - 140) <= 0.5, (out[50, 50, 0], out[0, 0, 0])


def test_jpeg_quality_costs_detail_as_it_drops():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    err = {q: np.abs(apply_sensor(a, SensorSpec(jpeg_quality=q), None).astype(float) - a).mean() for q in (95, 30)}
    assert 0 < err[95] < err[30], err
    buf = cv2.imencode(".jpg", cv2.cvtColor(a, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 30])[1]
    ref = cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(apply_sensor(a, SensorSpec(jpeg_quality=30), None), ref)


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match=r"sensor\.jpeg_quality: expected a value in \[0, 100\]"):
        spec_from_dict({"sensor": {"jpeg_quality": 101}}, source="s.toml")
    with pytest.raises(ValueError, match=r"s\.toml: sensor\.white_balance: expected \[a, b, c\]"):
        spec_from_dict({"sensor": {"white_balance": [1.0, 1.0]}}, source="s.toml")
    with pytest.raises(ValueError, match=r"sensor\.gamma: expected a value > 0"):
        apply_sensor(_img(), dataclasses.replace(SensorSpec(), gamma=0.0), None)
    with pytest.raises(ValueError, match=r"rgb: expected an \(H, W, 3\) uint8 image"):
        apply_sensor(np.zeros((4, 4)), SensorSpec(), None)
    with pytest.raises(ValueError, match=r"frame: expected a non-negative integer"):
        sensor_rng(1, -1)
