import math

import numpy as np
import pytest

from scenes import load_scene, spec_from_dict
from sim import Tree, make_path
from sim._layout import make_layout
from sim._mjcf import trunk_mesh
from sim._textures import BARK_SIZE, bark_texture, ground_texture, periodic_noise


def test_trunk_mesh_geometry_and_square_texels():
    t = Tree(0, 1.0, 2.0, 0.3, 8.0, lean_deg=6.0, lean_azimuth_deg=40.0, taper=0.6)
    V, N, T, F = trunk_mesh(t)
    ground = V[np.isclose(V[:, 2], 0.0)]
    np.testing.assert_allclose(np.hypot(ground[:, 0] - 1.0, ground[:, 1] - 2.0), 0.3, atol=1e-9)
    top = V[np.isclose(V[:, 2], 8.0)][:-1]
    c = t.axis_point(8.0)[0]
    assert math.hypot(c[0] - 1, c[1] - 2) == pytest.approx(8.0 * math.tan(math.radians(6.0)))
    np.testing.assert_allclose(np.hypot(top[:, 0] - c[0], top[:, 1] - c[1]), 0.18, atol=1e-9)
    # texels square at the ground: metres per texel along u (around) equals along v (up)
    ring0 = np.isclose(V[:, 2], 0.0)
    du = np.diff(T[ring0, 0])[0]
    arc = 2 * math.pi * 0.3 / (ring0.sum() - 1)
    m_per_texel_u = arc / (du * BARK_SIZE[0])
    i0 = np.nonzero(ring0)[0][0]
    i1 = i0 + ring0.sum()                       # same angle, next ring up
    m_per_texel_v = (V[i1, 2] - V[i0, 2]) / ((T[i1, 1] - T[i0, 1]) * BARK_SIZE[1])
    assert m_per_texel_u == pytest.approx(m_per_texel_v, rel=1e-6)
    # the seam closes with a whole number of texture repeats (no discontinuity)
    assert T[ring0, 0][-1] == pytest.approx(round(T[ring0, 0][-1])) and T[ring0, 0][0] == 0
    assert F.min() >= 0 and F.max() < len(V)


def test_textures_tile_and_are_seeded():
    n = periodic_noise(np.random.default_rng(0), 64, 96, 5, 5)
    assert abs(n.std() - 1) < 1e-6
    # wrap-around step is no larger than a typical neighbour step
    inner = np.abs(np.diff(n, axis=1)).mean()
    assert np.abs(n[:, 0] - n[:, -1]).mean() < 1.5 * inner
    for sp in ("beech", "oak", "birch", "pine", "plane", "street"):
        a = bark_texture(sp, np.random.default_rng(3))
        b = bark_texture(sp, np.random.default_rng(3))
        c = bark_texture(sp, np.random.default_rng(4))
        assert a.shape == (BARK_SIZE[1], BARK_SIZE[0], 3) and np.array_equal(a, b) and not np.array_equal(a, c)
    means = {sp: bark_texture(sp, np.random.default_rng(1)).mean() for sp in ("birch", "oak")}
    assert means["birch"] > 2 * means["oak"], means
    with pytest.raises(ValueError, match="species: expected one of"):
        bark_texture("palm", np.random.default_rng(0))
    g = ground_texture("grass", np.random.default_rng(0), [(0.6, 0.3, 0.2)], share=0.2, size=128)
    reddish = (g[..., 0] > g[..., 1]).mean()
    assert 0.1 < reddish < 0.3, reddish


def test_poisson_layout_respects_spacing_and_path():
    spec = load_scene("forest")
    tv = spec.traversal
    path = make_path(tv.path, tv.size_m)
    lay = make_layout(spec, path, np.random.default_rng(0))
    xy = np.array([(t.x, t.y) for t in lay.trees])
    assert len(xy) == spec.trees.count
    D = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    D[np.diag_indices(len(xy))] = np.inf
    assert D.min() >= spec.trees.min_spacing_m - 1e-9
    assert path.distance_to(xy).min() >= spec.trees.clear_path_m
    leans = np.array([t.lean_deg for t in lay.trees])
    assert leans.max() <= spec.trees.max_lean_deg and np.median(leans) < 0.8 * spec.trees.max_lean_deg


def test_impossible_layout_is_a_clear_error():
    d = load_scene("park").to_dict()
    d["trees"]["count"] = 400
    d["trees"]["min_spacing_m"] = 5.0
    spec = spec_from_dict(d, source="crowded.toml")
    path = make_path("loop", spec.traversal.size_m)
    with pytest.raises(ValueError, match=r"crowded\.toml: trees\.count: could place only \d+ of 400"):
        make_layout(spec, path, np.random.default_rng(0))
