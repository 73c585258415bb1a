import math

import pytest

import scenes
from scenes import SceneSpec, list_scenes, load_scene, spec_from_dict

BUILTINS = {"park", "forest", "lowcontrast", "urban", "undergrowth"}


def test_builtins_listed_and_valid():
    names = set(list_scenes())
    assert BUILTINS <= names, names
    for n in names:
        s = load_scene(n)
        assert isinstance(s, SceneSpec) and s.name == n and s.description, n


def test_to_dict_round_trips():
    for n in list_scenes():
        s = load_scene(n)
        s2 = spec_from_dict(s.to_dict())
        assert s2 == s, n


def test_builtins_match_the_issue():
    park, forest = load_scene("park"), load_scene("forest")
    assert 20 <= park.trees.count <= 30 and park.area.size_m == (40.0, 40.0)
    assert park.lighting.shadows and park.sky.kind == "clear" and park.ground.kind == "grass"
    assert park.traversal.path == "loop"
    # one loop in the default frames: distance driven ~ path perimeter (ellipse, Ramanujan)
    a, b = park.traversal.size_m[0] / 2, park.traversal.size_m[1] / 2
    h = ((a - b) / (a + b)) ** 2
    perim = math.pi * (a + b) * (1 + 3 * h / (10 + math.sqrt(4 - 3 * h)))
    dist = park.traversal.frames * park.traversal.speed_m_s * park.traversal.frame_dt_s
    assert abs(dist - perim) / perim < 0.05, (dist, perim)
    assert 100 <= forest.trees.count <= 150 and forest.trees.placement == "poisson"
    assert forest.ground.kind == "litter" and forest.sky.kind == "overcast"
    assert forest.traversal.path == "figure8"
    low = load_scene("lowcontrast")
    assert low.ground.match_trunk_luminance and not low.lighting.shadows
    urb = load_scene("urban").distractors
    assert min(urb.lamp_posts, urb.sign_poles, urb.bins, urb.building_fronts) > 0
    ug = load_scene("undergrowth").undergrowth
    assert ug.bushes > 0 and ug.rocks > 0 and ug.near_trunk_fraction >= 0.5


def test_unknown_scene():
    with pytest.raises(ValueError, match=r"unknown scene 'nope'.*park"):
        load_scene("nope")


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_scene(tmp_path / "missing.toml")


def _write(tmp_path, text):
    p = tmp_path / "my.toml"
    p.write_text(text)
    return p


def test_malformed_toml_names_file(tmp_path):
    p = _write(tmp_path, "[trees\ncount = 3\n")
    with pytest.raises(ValueError, match=r"my\.toml: malformed TOML"):
        load_scene(p)


def test_unknown_key_names_key_and_file(tmp_path):
    p = _write(tmp_path, "[trees]\ncount = 3\nheigth_m = [1.0, 2.0]\n")
    with pytest.raises(ValueError, match=r"my\.toml: \[trees\]: unknown key 'heigth_m'; allowed keys"):
        load_scene(p)
    p = _write(tmp_path, "colour = 1\n")
    with pytest.raises(ValueError, match=r"my\.toml: unknown key 'colour'"):
        load_scene(p)


def test_out_of_range_names_key_range_and_file(tmp_path):
    p = _write(tmp_path, "[trees]\ncount = 5000\n")
    with pytest.raises(ValueError, match=r"my\.toml: trees\.count: expected a value in \[0, 2000\], got 5000"):
        load_scene(p)
    p = _write(tmp_path, "[trees]\nmax_lean_deg = 30.0\n")
    with pytest.raises(ValueError, match=r"trees\.max_lean_deg: expected a value in \[0\.0, 15\.0\]"):
        load_scene(p)
    p = _write(tmp_path, "[trees]\nradius_m = [0.5, 0.2]\n")
    with pytest.raises(ValueError, match=r"trees\.radius_m: expected \[min, max\]"):
        load_scene(p)
    p = _write(tmp_path, "[camera]\nwidth = 'big'\n")
    with pytest.raises(ValueError, match=r"camera\.width: expected an integer"):
        load_scene(p)
    p = _write(tmp_path, "[trees]\nspecies = { palm = 1.0 }\n")
    with pytest.raises(ValueError, match=r"trees\.species\.palm: expected a species among"):
        load_scene(p)
    p = _write(tmp_path, "[sky]\nfog = true\nfog_start_m = 50.0\nfog_end_m = 40.0\n")
    with pytest.raises(ValueError, match=r"sky\.fog_start_m"):
        load_scene(p)


def test_user_spec_defaults_and_overrides(tmp_path):
    p = _write(tmp_path, "seed = 7\n[trees]\ncount = 3\n")
    s = load_scene(p)
    assert s.name == "my" and s.seed == 7 and s.trees.count == 3
    assert s.camera == scenes.CameraSpec()
    s2 = s.with_overrides(frames=12, size=(160, 120), seed=9)
    assert (s2.traversal.frames, s2.camera.width, s2.camera.height, s2.seed) == (12, 160, 120, 9)
    with pytest.raises(ValueError, match=r"camera\.width: expected a value in \[32, 4096\]"):
        s.with_overrides(size=(8, 120))


def test_cli_lists_scenes(capsys):
    from trunkslam.cli import main

    assert main(["scenes"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert {ln.split()[0] for ln in lines} == set(list_scenes())
    assert all(len(ln.split(None, 1)) == 2 for ln in lines)


def test_density_sets_count(tmp_path):
    p = _write(tmp_path, "[area]\nsize_m = [50.0, 40.0]\n[trees]\ndensity_per_ha = 300.0\n")
    assert load_scene(p).trees.count == 60
    p = _write(tmp_path, "[trees]\ncount = 5\ndensity_per_ha = 300.0\n")
    with pytest.raises(ValueError, match="either trees.count or trees.density_per_ha"):
        load_scene(p)
    s = load_scene(_write(tmp_path, "[trees]\ndensity_per_ha = 100.0\n"))
    assert spec_from_dict(s.to_dict()) == s
