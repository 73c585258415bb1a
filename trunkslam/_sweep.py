"""Sweeps: a grid of closed-loop runs over scenes x seeds x detectors x back ends x noise levels.

Jobs run in parallel with joblib on this machine (``jobs``) or on a Dask cluster (``dask_address``);
the same job gives the same row wherever it runs, because every random stream is seeded from the job.
The result is one table (CSV, one row per job and back end) and summary plots.
"""

from __future__ import annotations

import csv
import itertools
import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

__all__ = ["SweepConfig", "SweepJob", "load_sweep_config", "sweep_jobs", "run_job", "run_sweep",
           "write_sweep_table", "map_jobs", "SWEEP_COLUMNS"]

SWEEP_COLUMNS = ("scene", "seed", "detector", "pixel_sigma_px", "backend", "frames", "ate_rmse_m",
                 "ate_rmse_aligned_m", "map_rmse_m", "landmarks", "spurious_landmarks", "trees_mapped",
                 "trees_seen", "odometry_ate_rmse_m", "nees_pose_mean", "recall", "false_alarm", "ms_per_step")


@dataclass(frozen=True)
class SweepConfig:
    """A sweep grid (the TOML file of ``trunkslam sweep``).

    Parameters
    ----------
    scenes : tuple of str
        Built-in scene names or TOML paths.
    seeds : tuple of int
    detectors : tuple of str
        Of ``slam.DETECTORS``.
    backends : tuple of str
        Of ``slam.BACKENDS``.
    pixel_sigma_px : tuple of float
        Noise levels: the oracle's base-point noise and the pixel sigma every back end is told, pixels.
    frames : int
        Frames per run.
    size : tuple of int
        (width, height) of the renders, pixels.
    association : str
        "auto" or "known" (known only with the oracle; other detectors use auto).
    dropout, false_alarms_per_frame : float
        Oracle errors.
    """

    scenes: tuple = ("park",)
    seeds: tuple = (1,)
    detectors: tuple = ("oracle",)
    backends: tuple = ("ekf", "gtsam")
    pixel_sigma_px: tuple = (1.0,)
    frames: int = 120
    size: tuple = (320, 240)
    association: str = "auto"
    dropout: float = 0.0
    false_alarms_per_frame: float = 0.0

    def __post_init__(self):
        from slam._backend import BACKENDS
        from trunkslam._closed_loop import DETECTORS

        for name, allowed in (("detectors", DETECTORS), ("backends", BACKENDS)):
            vals = tuple(getattr(self, name))
            bad = [v for v in vals if v not in allowed]
            if not vals or bad:
                raise ValueError(f"sweep {name}: expected a non-empty list of {allowed}, got {list(vals)}")
        if not self.scenes or not self.seeds:
            raise ValueError("sweep scenes, seeds: expected non-empty lists")
        if not all(isinstance(s, int) for s in self.seeds):
            raise ValueError(f"sweep seeds: expected integers, got {list(self.seeds)}")
        if not all(math.isfinite(float(p)) and float(p) >= 0 for p in self.pixel_sigma_px) or not self.pixel_sigma_px:
            raise ValueError(f"sweep pixel_sigma_px: expected non-negative numbers, got {list(self.pixel_sigma_px)}")
        if not 2 <= int(self.frames) <= 100000:
            raise ValueError(f"sweep frames: expected an integer in [2, 100000], got {self.frames}")
        if len(self.size) != 2 or min(self.size) < 32:
            raise ValueError(f"sweep size: expected [width, height] >= 32 px, got {list(self.size)}")
        if self.association not in ("auto", "known"):
            raise ValueError(f"sweep association: expected 'auto' or 'known', got {self.association!r}")


@dataclass(frozen=True)
class SweepJob:
    """One closed-loop run of a sweep (all its back ends)."""

    scene: str
    seed: int
    detector: str
    pixel_sigma_px: float
    backends: tuple
    frames: int
    size: tuple
    association: str
    dropout: float = 0.0
    false_alarms_per_frame: float = 0.0
    runs_dir: str = field(default="", compare=False)


_KEYS = frozenset(f.name for f in fields(SweepConfig))   # the TOML keys are the config's fields


def load_sweep_config(path) -> SweepConfig:
    """Read and validate a sweep TOML file; unknown keys are errors naming the key and the file."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            d = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"sweep config {p}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep config {p}: malformed TOML: {exc}") from None
    unknown = sorted(set(d) - _KEYS)
    if unknown:
        raise ValueError(f"sweep config {p}: unknown key(s) {unknown}; allowed: {sorted(_KEYS)}")
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
    try:
        return SweepConfig(**kw)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"sweep config {p}: {exc}") from None


def sweep_jobs(cfg: SweepConfig, runs_dir) -> list[SweepJob]:
    """The grid as a list of jobs, in a fixed order (scene, seed, detector, noise)."""
    jobs = []
    for scene, seed, det, px in itertools.product(cfg.scenes, cfg.seeds, cfg.detectors, cfg.pixel_sigma_px):
        assoc = cfg.association if det == "oracle" else "auto"
        jobs.append(SweepJob(str(scene), int(seed), det, float(px), tuple(cfg.backends), int(cfg.frames),
                             tuple(int(s) for s in cfg.size), assoc, float(cfg.dropout),
                             float(cfg.false_alarms_per_frame), str(runs_dir)))
    return jobs


def _run_dir(job: SweepJob) -> Path:
    name = Path(job.scene).stem
    return Path(job.runs_dir) / f"{name}_s{job.seed}_{job.frames}f_{job.size[0]}x{job.size[1]}"


def simulate_job_run(job: SweepJob) -> str:
    """Render the run a job needs unless it is already on disk (``run.json`` is written last)."""
    from sim import simulate

    d = _run_dir(job)
    if not (d / "run.json").exists():
        simulate(job.scene, d, frames=job.frames, size=job.size, seed=job.seed, force=True, progress=False)
    return str(d)


def run_job(job: SweepJob) -> list[dict]:
    """Run one job; return one row per back end (keys ``SWEEP_COLUMNS``)."""
    from sim import read_run
    from trunkslam._closed_loop import LoopParams, closed_loop
    from trunkslam._oracle import OracleParams

    run = read_run(simulate_job_run(job))
    obs = replace(LoopParams().observation, pixel_sigma_px=max(job.pixel_sigma_px, 0.5))   # loop's defaults
    oracle = OracleParams(pixel_sigma_px=job.pixel_sigma_px, dropout=job.dropout,
                          false_alarms_per_frame=job.false_alarms_per_frame)
    params = LoopParams(detector=job.detector, backends=job.backends, association=job.association,
                        oracle=oracle, observation=obs, seed=job.seed)
    res = closed_loop(run, params, None, progress=False)
    rows = []
    for name, r in res.backends.items():
        m = r.metrics
        rows.append({"scene": job.scene, "seed": job.seed, "detector": job.detector,
                     "pixel_sigma_px": job.pixel_sigma_px, "backend": name, "frames": job.frames,
                     **{k: m[k] for k in SWEEP_COLUMNS if k in m},
                     "recall": res.detector_score.get("recall"), "false_alarm": res.detector_score.get("false_alarm")})
    return rows


def run_sweep(cfg: SweepConfig, out_dir, *, jobs: int = 1, dask_address: str | None = None,
              progress: bool = True) -> list[dict]:
    """Run every job of a sweep; write ``sweep.csv`` and ``sweep.png`` into ``out_dir``.

    Notes
    -----
    1. Unique runs (scene, seed) are rendered first, so no two jobs render the same directory.
    2. Jobs run with joblib (``jobs`` processes) or, with ``dask_address``, on that Dask scheduler
       through ``dask.distributed.Client.map``.
    3. Rows come back in job order whatever the executor, so tables from both compare equal.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    all_jobs = sweep_jobs(cfg, out / "runs")
    unique = list({_run_dir(j): j for j in all_jobs}.values())
    map_jobs(simulate_job_run, unique, jobs=jobs, dask_address=dask_address, desc="simulate", unit="run",
             progress=progress)
    results = map_jobs(run_job, all_jobs, jobs=jobs, dask_address=dask_address, desc="sweep", unit="job",
                       progress=progress)
    rows = [r for rs in results for r in rs]
    write_sweep_table(out / "sweep.csv", rows)
    _plot(out / "sweep.png", rows)
    return rows


def map_jobs(fn, items, *, jobs: int = 1, dask_address: str | None = None, desc: str = "jobs",
             unit: str = "job", progress: bool = True) -> list:
    """``[fn(x) for x in items]`` with joblib (``jobs`` processes) or on the Dask scheduler ``dask_address``.

    Results come back in the order of ``items`` whatever the executor.
    """
    from tqdm import tqdm

    items = list(items)
    if dask_address:
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise RuntimeError("sweep --dask needs dask.distributed: pip install 'trunkslam[dask]'") from exc
        with Client(dask_address) as client:
            futures = client.map(fn, items, pure=False)
            return [f.result() for f in tqdm(futures, desc=f"{desc} (dask)", unit=unit, disable=not progress)]
    from joblib import Parallel, delayed

    results = Parallel(n_jobs=jobs, return_as="generator")(delayed(fn)(x) for x in items)
    return list(tqdm(results, total=len(items), desc=desc, unit=unit, disable=not progress))


def write_sweep_table(path, rows) -> Path:
    """Write the sweep's rows as CSV with ``SWEEP_COLUMNS``."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SWEEP_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SWEEP_COLUMNS})
    return Path(path)


def _plot(path, rows) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = {}
    for r in rows:
        groups.setdefault((r["scene"], r["detector"], r["backend"]), {}).setdefault(r["pixel_sigma_px"], []).append(
            r["ate_rmse_m"])
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for (scene, det, be), by_noise in sorted(groups.items()):
        xs = sorted(by_noise)
        ax.plot(xs, [np.nanmean(by_noise[x]) for x in xs], "o-", label=f"{scene} {det} {be}")
    odo = {}
    for r in rows:
        odo.setdefault(r["pixel_sigma_px"], []).append(r["odometry_ate_rmse_m"])
    xs = sorted(odo)
    ax.plot(xs, [np.nanmean(odo[x]) for x in xs], "k--", label="odometry only")
    ax.set_xlabel("pixel noise sigma (px)")
    ax.set_ylabel("mean ATE RMSE over seeds (m)")
    seeds = sorted({r["seed"] for r in rows})
    ax.set_title(f"Sweep: ATE against pixel noise, mean over {len(seeds)} seed{'s' if len(seeds) != 1 else ''} "
                 f"(legend: scene, detector, back end)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
