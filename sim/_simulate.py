"""``simulate``: a scene spec -> a complete run directory (docs/formats.md)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sim import _rundir as rd
from sim._traverse import simulate_odometry, trajectory

__all__ = ["simulate", "parse_size"]


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size: expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    return w, h


def simulate(spec, out_dir, *, frames=None, size=None, seed=None, force=False, progress=True) -> Path:
    """Render a traversal of a scene and write its run directory.

    Parameters
    ----------
    spec : scenes.SceneSpec or str or path
        A spec, a built-in scene name or a TOML file.
    out_dir : str or Path
        The run directory to create. Must not exist or be empty, unless ``force``.
    frames : int, optional
        Overrides ``traversal.frames``.
    size : (int, int) or str, optional
        (width, height) or ``"640x480"``; overrides the camera size.
    seed : int, optional
        Overrides the spec's seed.
    force : bool
        Replace a non-empty ``out_dir``.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    Path
        ``out_dir``.

    Notes
    -----
    1. Validate everything first (spec, overrides, output directory), then build the world.
    2. Write into a temporary sibling ``.NAME.partial-PID``; ``run.json`` is written last and the
       directory is renamed into place only when every frame is on disk. On any error or interrupt the
       temporary directory is removed, so no half-written run is ever left where a run is expected.
    3. Per frame: render RGB + segmentation, derive mask and labels, write the three files (PNG
       encoding runs in a worker thread while the next frame renders).
    """
    from scenes import SceneSpec, load_scene
    from sim._world import build_world

    if not isinstance(spec, SceneSpec):
        spec = load_scene(spec)
    if isinstance(size, str):
        size = parse_size(size)
    if frames is not None and not (isinstance(frames, int) and frames >= 1):
        raise ValueError(f"frames: expected a positive integer, got {frames!r}")
    spec = spec.with_overrides(frames=frames, size=size, seed=seed)
    tmp = rd.prepare_output(out_dir, force=force)
    try:
        world = build_world(spec)
        try:
            times, poses = trajectory(spec.traversal, world.path)
            odo = simulate_odometry(poses, world.odometry_noise, world.odometry_rng)
            rd.write_trees_csv(tmp, world.trees)
            rd.write_poses_csv(tmp, times, poses)
            rd.write_odometry_csv(tmp, odo)
            n = len(poses)
            it = range(n)
            if progress:
                from tqdm import tqdm

                it = tqdm(it, total=n, desc=f"simulate {spec.name}", unit="frame")
            pending = []
            with ThreadPoolExecutor(max_workers=1) as pool:
                for i in it:
                    rgb, mask, labels = world.render(poses[i], i)
                    pending.append(pool.submit(_write_one, tmp, i, rgb, mask, labels))
                    if len(pending) > 4:
                        pending.pop(0).result()
                for f in pending:
                    f.result()
            detail = [{"tree_id": t.tree_id, "species": t.species, "taper": t.taper} for t in world.layout.trees]
            rd.write_run_json(tmp, frames=n, seed=spec.seed, scene=spec.to_dict(), camera=world.camera,
                              odometry_noise=world.odometry_noise.to_dict(),
                              extra={"trees_detail": detail})
            rd.write_camera_file(tmp, world.camera)
        finally:
            world.close()
        return rd.finish_output(tmp, out_dir)
    except BaseException:
        rd.discard_output(tmp)
        raise


def _write_one(d, i, rgb, mask, labels):
    rd.write_frame(d, i, rgb)
    rd.write_mask(d, i, mask)
    rd.write_labels(d, i, labels)
