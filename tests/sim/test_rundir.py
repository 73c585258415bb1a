"""simulate() -> run directory -> read_run(): format, reproducibility, refusal and clean failure."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim
from sim import read_run, simulate, trajectory

SMALL = dict(frames=4, size=(160, 120), progress=False)
TINY_TOML = """name = "tiny"
[trees]
count = 3
species = { beech = 1.0 }
[canopy]
enabled = false
[lighting]
shadows = false
[camera]
width = 64
height = 48
[traversal]
frames = 4
"""


@pytest.fixture
def tiny(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "tiny.toml"
    p.write_text(TINY_TOML)
    return p


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "park"
    return simulate("park", out, **SMALL)


def test_run_directory_format(run_dir):
    names = sorted(p.name for p in run_dir.iterdir())
    assert names == ["camera.yaml", "frames", "labels", "masks", "odometry.csv", "poses.csv", "run.json", "trees.csv"]
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["format"] == "trunkslam-run/1" and meta["frames"] == 4 and meta["seed"] == 1
    assert set(meta["camera"]) == {"width", "height", "fx", "fy", "cx", "cy", "height_m", "pitch_rad"}
    assert meta["scene"]["name"] == "park" and meta["scene"]["camera"]["width"] == 160
    assert "xy_sigma_per_sqrt_m" in meta["odometry_noise"]
    assert (run_dir / "trees.csv").read_text().splitlines()[0] == "tree_id,x,y,radius,height,lean_deg,lean_azimuth_deg,kind"
    assert (run_dir / "poses.csv").read_text().splitlines()[0] == "frame,t,x,y,theta"
    assert (run_dir / "odometry.csv").read_text().splitlines()[:2] == ["frame,dx,dy,dtheta", "0,0.0,0.0,0.0"]
    for sub, ext in (("frames", "png"), ("masks", "png"), ("labels", "json")):
        assert sorted(p.name for p in (run_dir / sub).iterdir()) == [f"{i:06d}.{ext}" for i in range(4)]
    assert not [p for p in run_dir.parent.iterdir() if p.name.startswith(".")], "temporary directory left behind"


def test_read_run(run_dir):
    run = read_run(run_dir)
    assert run.n_frames == len(run) == 4 and run.seed == 1 and run.scene["name"] == "park"
    assert (run.camera.width, run.camera.height) == (160, 120)
    from sim import read_camera_yaml

    cam = read_camera_yaml(run_dir / "camera.yaml")
    assert cam.to_dict() == run.camera.to_dict() and not cam.distorted, f"{cam} != {run.camera}"
    assert run.poses.shape == (4, 3) and run.times.shape == (4,) and run.odometry.shape == (4, 3)
    from scenes import spec_from_dict

    t, P = trajectory(spec_from_dict(run.scene).traversal)
    np.testing.assert_allclose(run.poses, P, atol=1e-8)
    np.testing.assert_allclose(run.times, t, atol=1e-6)
    assert np.all(run.odometry[0] == 0)
    trees = [tr for tr in run.trees if tr.kind == "tree"]
    assert len(trees) == 25 and {"tree_id", "x", "y", "radius", "height", "lean_deg", "lean_azimuth_deg",
                                 "kind"} <= set(vars(trees[0]))
    img, m, lab = run.frame(2), run.mask(2), run.labels(2)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert m.shape == (120, 160) and m.dtype == np.uint16
    assert lab["frame"] == 2 and {t["tree_id"] + 1 for t in lab["trunks"]} == set(np.unique(m).tolist()) - {0}
    assert run.frame_path(2).name == "000002.png"
    # the extra run.json detail lets a reader rebuild the exact trunk geometry
    from sim import build_world

    w = build_world("park", size=(160, 120))
    w.close()
    for rec, t in zip(trees, w.layout.trees):
        d = run.trees_detail[rec.tree_id]
        assert rec.as_tree(d["taper"], d["species"]) == t
    with pytest.raises(ValueError, match=r"frame index: expected an integer in \[0, 3\]"):
        run.frame(4)


def test_run_matches_in_memory_world(run_dir):
    run = read_run(run_dir)
    w = sim.build_world("park", size=(160, 120))
    try:
        rgb, mask, lab = w.render(run.poses[3], 3)
    finally:
        w.close()
    assert np.array_equal(rgb, run.frame(3)) and np.array_equal(mask, run.mask(3))
    assert json.loads(json.dumps(lab)) == run.labels(3)


def test_same_seed_identical_files_other_seed_differs(run_dir, tmp_path):
    """Same seed: byte-identical frames, masks, labels, odometry; another seed: another forest."""
    again = simulate("park", tmp_path / "again", **SMALL)
    other = simulate("park", tmp_path / "other", seed=2, **SMALL)
    for rel in ("trees.csv", "poses.csv", "odometry.csv", "frames/000003.png", "masks/000003.png",
                "labels/000003.json"):
        assert (run_dir / rel).read_bytes() == (again / rel).read_bytes(), rel
    assert (run_dir / "trees.csv").read_bytes() != (other / "trees.csv").read_bytes()
    assert (run_dir / "odometry.csv").read_bytes() != (other / "odometry.csv").read_bytes()
    assert (run_dir / "frames/000003.png").read_bytes() != (other / "frames/000003.png").read_bytes()


def test_refuses_non_empty_directory_and_force_replaces(tmp_path, tiny):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not empty.*--force"):
        simulate(tiny, out, progress=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    simulate(tiny, out, force=True, progress=False)
    assert (out / "run.json").is_file() and not (out / "keep.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match=r"--out.*cannot create or write the folder .*file.*choose a folder"):
        simulate("park", blocker / "run", **SMALL)
    with pytest.raises(ValueError, match=r"--out.*file\b.* is a file, not a folder; give the path of a folder"):
        simulate("park", blocker, **SMALL)


def test_bad_arguments_leave_nothing(tmp_path):
    with pytest.raises(ValueError, match="unknown scene 'nope'"):
        simulate("nope", tmp_path / "a", **SMALL)
    with pytest.raises(ValueError, match="size: expected WIDTHxHEIGHT"):
        simulate("park", tmp_path / "a", frames=2, size="640by480", progress=False)
    with pytest.raises(ValueError, match="frames: expected a positive integer"):
        simulate("park", tmp_path / "a", frames=0, size=(64, 48), progress=False)
    assert list(tmp_path.iterdir()) == []


def test_interrupted_run_leaves_no_directory(tmp_path, monkeypatch, tiny):
    from sim import _world

    real = _world.World.render
    calls = {"n": 0}

    def flaky(self, pose, frame=0, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, pose, frame, **kw)

    monkeypatch.setattr(_world.World, "render", flaky)
    with pytest.raises(KeyboardInterrupt):
        simulate(tiny, tmp_path / "run", progress=False)
    assert list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_read_run_rejects_incomplete(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        read_run(tmp_path / "none")
    (tmp_path / "r").mkdir()
    with pytest.raises(ValueError, match="run.json: missing"):
        read_run(tmp_path / "r")


def test_cli_simulate_and_errors(tmp_path, capsys, tiny):
    from trunkslam.cli import main

    assert main(["simulate", "--scene", str(tiny), "--frames", "2", "--size", "64x48", "--out",
                 str(tmp_path / "r"), "--no-progress"]) == 0
    assert read_run(tmp_path / "r").n_frames == 2
    assert main(["simulate", "--scene", "park", "--frames", "2", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "is not empty" in err[-1], err
    assert main(["simulate", "--scene", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "unknown scene 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_no_opengl_backend_names_packages(tmp_path):
    """OSMesa is not installed here (only EGL is): forcing it must fail cleanly, naming the package."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "osmesa"
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "trunkslam", "simulate", "--scene", "park", "--frames", "1",
                        "--size", "64x48", "--out", str(out), "--no-progress"], env=env, capture_output=True,
                       text=True, timeout=120)
    if p.returncode == 0:
        pytest.skip("OSMesa works on this machine: cannot provoke a missing backend with it")
    assert p.returncode == 2, (p.returncode, p.stderr)
    line = p.stderr.strip().splitlines()[-1]
    assert "no working OpenGL backend" in line and "libosmesa6" in line, line
    assert list(tmp_path.iterdir()) == []
    # with MUJOCO_GL unset the probe tries the candidates in turn and names every package
    env.pop("MUJOCO_GL")
    code = "from sim._gl import select_backend\ntry:\n    select_backend(('osmesa',))\nexcept RuntimeError as e:\n    print(e)\n"
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                       cwd=str(Path(__file__).resolve().parents[2]))
    assert "libosmesa6" in p.stdout and "MUJOCO_GL=osmesa" in p.stdout, (p.stdout, p.stderr)


# ------------------------------------------------- broken run files, refused by read_run with file:line
_CAMERA = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0, "height_m": 1.0,
           "pitch_rad": 0.0}


def _tiny_run(d: Path, frames: int = 3) -> Path:
    """A run directory of ``frames`` frames with only the files read_run parses (no images)."""
    d.mkdir()
    (d / "run.json").write_text(json.dumps({"format": "trunkslam-run/1", "frames": frames, "seed": 0,
                                            "scene": {"name": "hand"}, "camera": _CAMERA, "odometry_noise": {}}))
    (d / "trees.csv").write_text("tree_id,x,y,radius,height,lean_deg,lean_azimuth_deg,kind\n"
                                 "0,1.0,2.0,0.3,6.0,0.0,0.0,tree\n1,4.0,-2.0,0.25,5.0,1.0,90.0,tree\n")
    (d / "poses.csv").write_text("frame,t,x,y,theta\n" + "".join(f"{i},{0.1 * i},{0.5 * i},0.0,0.0\n"
                                                                 for i in range(frames)))
    (d / "odometry.csv").write_text("frame,dx,dy,dtheta\n0,0.0,0.0,0.0\n" + "".join(
        f"{i},0.5,0.0,0.0\n" for i in range(1, frames)))
    return d


def _edit(path: Path, line: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line - 1] = text
    path.write_text("\n".join(lines) + "\n")


def test_read_run_reads_a_hand_made_run(tmp_path):
    run = read_run(_tiny_run(tmp_path / "r"))
    assert run.n_frames == 3 and [t.tree_id for t in run.trees] == [0, 1], run
    assert np.array_equal(run.poses[:, 0], [0.0, 0.5, 1.0]), run.poses
    assert np.array_equal(run.odometry[2], [0.5, 0.0, 0.0]), run.odometry


@pytest.mark.parametrize("name, line, text, message", [
    ("poses.csv", 3, "1,0.1,nan,0.0,0.0", r"poses.csv:3: x: expected a finite number, got 'nan'"),
    ("poses.csv", 4, "2,0.2,1.0,inf,0.0", r"poses.csv:4: y: expected a finite number, got 'inf'"),
    ("poses.csv", 2, "0,0.0,0.0,zero,0.0", r"poses.csv:2: y: expected a number, got 'zero'"),
    ("odometry.csv", 4, "2,0.5,0.0", r"odometry.csv:4: expected 4 values \(frame,dx,dy,dtheta\), got 3; "
                                     r"the file is cut"),
    ("odometry.csv", 3, "1,0.5,0.0,0.0,7", r"odometry.csv:3: expected 4 values .*, got 5"),
    ("odometry.csv", 1, "frame,dx,dy", r"odometry.csv:1: expected the header frame,dx,dy,dtheta"),
    ("poses.csv", 3, "2,0.1,0.5,0.0,0.0", r"poses.csv:3: expected frame 1, got 2"),
    ("trees.csv", 3, "1,4.0,-2.0,0.25,5.0,1.0,-inf,tree", r"trees.csv:3: lean_azimuth_deg: expected a finite"),
    ("trees.csv", 2, "0,1.0,2.0,0.3,6.0,0.0,0.0", r"trees.csv:2: expected 8 values"),
])
def test_read_run_names_the_file_and_line_of_a_bad_value(tmp_path, name, line, text, message):
    d = _tiny_run(tmp_path / "r")
    _edit(d / name, line, text)
    with pytest.raises(ValueError, match=message):
        read_run(d)


def test_read_run_refuses_a_file_cut_short(tmp_path):
    d = _tiny_run(tmp_path / "r")
    (d / "poses.csv").write_text("\n".join((d / "poses.csv").read_text().splitlines()[:3]) + "\n")
    with pytest.raises(ValueError, match=r"poses.csv: expected frames 0..2 \(run.json frames = 3\), got 2 rows"):
        read_run(d)


def test_run_command_refuses_a_bad_run_before_detection(tmp_path, capsys, monkeypatch):
    from trunkslam import _closed_loop
    from trunkslam.cli import main

    def no_work(*a, **k):
        raise AssertionError("a bad run must be refused before detection starts")

    monkeypatch.setattr(_closed_loop, "detect_run", no_work)
    d = _tiny_run(tmp_path / "r")
    _edit(d / "poses.csv", 3, "1,0.1,nan,0.0,0.0")
    assert main(["run", "--run", str(d), "--detector", "oracle", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"trunkslam run: error: {d / 'poses.csv'}:3: x: expected a finite number, got 'nan'; the " \
                  f"file is corrupt: simulate the run again", err
