"""What each realism effect of the scenes costs the detector (edgeflow by default), on rendered runs.

Three steps. ``render`` writes the run directory ``trunkslam simulate`` writes, with only the frames
that are scored (every tenth by default): the same trajectory, odometry and trees, and the same pixels,
masks and labels for those frames (a frame's content and sensor noise do not depend on the other
frames), in a tenth of the time. ``sensor`` takes a rendered run whose scene has the sensor stage off and writes, for each
effect of a spec's ``[sensor]`` table alone and for all of them, a copy of the run whose scored frames
went through ``sim._sensor.apply_sensor`` with the renderer's own per-frame noise streams; the sensor
stage follows the render, so such a copy holds the frames a render with that ``[sensor]`` table would
have written (masks and labels are shared through symbolic links). ``score`` runs
``trunkslam eval-detector RUN --method M --frames 0:300:10 --json`` on runs and prints a Markdown table
of recall, false alarm and clean (pooled over the runs of a group, and the mean, median and worst run).

    MUJOCO_GL=egl nice -n 5 .venv/bin/python benchmarks/bench_sim_realism.py render orchard --seed 100 \
        --out R/orchard_s100          # or: trunkslam simulate --scene orchard --seed 100 --out R/orchard_s100
    .venv/bin/python benchmarks/bench_sim_realism.py sensor R/park_s100 --spec benchmarks/data/park_effects.toml \
        --out R/park_s100_sensor
    .venv/bin/python benchmarks/bench_sim_realism.py score --group park=R/park_s10[0-4] \
        --group "defocus alone=R/park_s100_sensor/defocus_px" ... [--md out.md]

``benchmarks/data/park_effects.toml`` is ``park`` with the effects of the ``orchard`` scene: its sensor
stage, ground cover over most feet, trees beside the path and low branches.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: The sensor fields and the value that switches each off.
OFF = {"defocus_px": 0.0, "motion_blur_px": 0.0, "vignetting": 0.0, "exposure_gain": 1.0,
       "white_balance": (1.0, 1.0, 1.0), "read_noise_dn": 0.0, "gamma": 1.0, "jpeg_quality": 0}
#: Fields that go with another one (shown together).
WITH = {"read_noise_dn": ("shot_noise_dn",), "motion_blur_px": ("motion_blur_deg",)}


def _frames(text: str) -> range:
    a = [int(v) for v in text.split(":")]
    return range(*a)


def cmd_sensor(args) -> int:
    import dataclasses

    import cv2

    import scenes
    import sim
    from sim._sensor import apply_sensor, sensor_is_identity, sensor_rng

    run = sim.read_run(args.run)
    if not sensor_is_identity(scenes.spec_from_dict(run.scene).sensor):
        raise SystemExit(f"{args.run}: its scene already has sensor effects; give a run rendered without them")
    full = scenes.load_scene(args.spec).sensor
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.force:
        raise SystemExit(f"--out {out}: exists and is not empty (give --force)")
    variants = {}
    for name, off in OFF.items():
        if getattr(full, name) != (off if not isinstance(off, tuple) else tuple(off)):
            keep = {name, *WITH.get(name, ())}
            variants[name] = dataclasses.replace(scenes.SensorSpec(), **{k: getattr(full, k) for k in keep})
    variants["all"] = full
    frames = [i for i in _frames(args.frames) if i < run.n_frames]
    for name, s in variants.items():
        d = out / name
        if d.exists():
            shutil.rmtree(d)
        (d / "frames").mkdir(parents=True)
        for f in ("trees.csv", "poses.csv", "odometry.csv", "camera.yaml"):
            shutil.copy(run.path / f, d / f)
        for sub in ("masks", "labels"):
            os.symlink((run.path / sub).resolve(), d / sub)
        meta = dict(run.meta)
        meta["scene"] = dict(meta["scene"], sensor={k: list(v) if isinstance(v, tuple) else v
                                                    for k, v in dataclasses.asdict(s).items()})
        for i in frames:
            rgb = apply_sensor(run.frame(i), s, sensor_rng(run.seed, i))
            cv2.imwrite(str(d / "frames" / sim._rundir.frame_name(i, "png")), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        (d / "run.json").write_text(json.dumps(meta, indent=2) + "\n")
        print(f"wrote {d} ({len(frames)} frames)")
    return 0


def cmd_render(args) -> int:
    import scenes
    from sim import _rundir as rd
    from sim._simulate import _write_one
    from sim._traverse import simulate_odometry, trajectory
    from sim._world import build_world

    spec = scenes.load_scene(args.scene).with_overrides(seed=args.seed, frames=args.frames)
    tmp = rd.prepare_output(args.out, force=args.force)
    try:
        with build_world(spec) as world:
            times, poses = trajectory(spec.traversal, world.path)
            odo = simulate_odometry(poses, world.odometry_noise, world.odometry_rng)
            rd.write_trees_csv(tmp, world.trees)
            rd.write_poses_csv(tmp, times, poses)
            rd.write_odometry_csv(tmp, odo)
            for i in range(0, len(poses), args.every):
                _write_one(tmp, i, *world.render(poses[i], i))
            detail = [{"tree_id": t.tree_id, "species": t.species, "taper": t.taper} for t in world.layout.trees]
            rd.write_run_json(tmp, frames=len(poses), seed=spec.seed, scene=spec.to_dict(), camera=world.camera,
                              odometry_noise=world.odometry_noise.to_dict(), extra={"trees_detail": detail})
            rd.write_camera_file(tmp, world.camera)
        rd.finish_output(tmp, args.out)
    except BaseException:
        rd.discard_output(tmp)
        raise
    print(f"wrote {args.out} (every {args.every}th of {len(poses)} frames)")
    return 0


def _score(run: str, method: str, frames: str, cache: str | None = None) -> dict:
    key = None
    if cache:
        key = Path(cache) / f"{Path(run).resolve().as_posix().strip('/').replace('/', '_')}_{method}_{frames.replace(':', '-')}.json"
        if key.is_file():
            return json.loads(key.read_text())
    cmd = [str(Path(sys.executable).parent / "trunkslam"), "eval-detector", run, "--method", method,
           "--frames", frames, "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {res.stderr.strip()[-400:]}")
    out = json.loads(res.stdout)["methods"][method]
    if key is not None:
        key.parent.mkdir(parents=True, exist_ok=True)
        key.write_text(json.dumps(out))
    return out


def cmd_score(args) -> int:
    rows = []
    for g in args.group:
        label, _, pattern = g.partition("=")
        runs = sorted(glob.glob(pattern)) or [pattern]
        per = [_score(r, args.method, args.frames, args.cache) for r in runs]
        N = sum(p["N"] for p in per)
        C = sum(p["C"] for p in per)
        F = sum(p["F"] for p in per)
        clean = sum(p["clean"] for p in per)
        rec = [p["recall"] for p in per]
        fa = [p["false_alarm"] for p in per]
        rows.append((label, len(runs), N, C / N if N else float("nan"), statistics.mean(rec), statistics.median(rec),
                     min(rec), F / (C + F) if C + F else 0.0, statistics.mean(fa), max(fa),
                     clean / C if C else float("nan")))
        print(f"{label}: {len(runs)} runs, N={N}, recall {rows[-1][3]:.3f}", file=sys.stderr)
    lines = ["| runs | seeds | N | recall pooled / mean / median / worst | false alarm pooled / mean / worst | clean |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.3f} / {r[4]:.3f} / {r[5]:.3f} / {r[6]:.3f} "
                     f"| {r[7]:.3f} / {r[8]:.3f} / {r[9]:.3f} | {r[10]:.3f} |")
    text = "\n".join(lines)
    print(text)
    if args.md:
        Path(args.md).write_text(text + "\n")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="a run directory with only the scored frames rendered")
    r.add_argument("scene", help="built-in scene name or .toml spec")
    r.add_argument("--seed", type=int, required=True, help="random seed")
    r.add_argument("--out", required=True, help="run directory to create")
    r.add_argument("--frames", type=int, default=300, help="frames of the trajectory (default 300)")
    r.add_argument("--every", type=int, default=10, help="render every N-th frame (default 10)")
    r.add_argument("--force", action="store_true", help="replace a non-empty --out")
    a = sub.add_parser("sensor", help="copies of a run with each sensor effect of --spec alone, and all")
    a.add_argument("run", help="a run directory rendered with the sensor stage off")
    a.add_argument("--spec", required=True, help="scene spec whose [sensor] table gives the effects")
    a.add_argument("--out", required=True, help="folder for the copies (one run directory per effect)")
    a.add_argument("--frames", default="0:300:10", help="frames to process, START:STOP:STEP")
    a.add_argument("--force", action="store_true", help="replace a non-empty --out")
    b = sub.add_parser("score", help="eval-detector on groups of runs, as a Markdown table")
    b.add_argument("--group", action="append", required=True,
                   help="LABEL=GLOB: the runs of one row (repeatable)")
    b.add_argument("--method", default="edgeflow", help="detector method (default edgeflow)")
    b.add_argument("--frames", default="0:300:10", help="frames scored, START:STOP:STEP")
    b.add_argument("--md", help="also write the table to this file")
    b.add_argument("--cache", help="keep each run's scores in this folder and reuse them")
    args = ap.parse_args(argv)
    return {"render": cmd_render, "sensor": cmd_sensor, "score": cmd_score}[args.cmd](args)


if __name__ == "__main__":
    raise SystemExit(main())
