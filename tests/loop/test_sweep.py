import math

import pytest

from trunkslam._sweep import SweepConfig, load_sweep_config, run_sweep, sweep_jobs


def _config(spec):
    return SweepConfig(scenes=(str(spec),), seeds=(1, 2), detectors=("oracle",), backends=("ekf", "gtsam"),
                       pixel_sigma_px=(0.0, 2.0), frames=40, size=(160, 120))


def test_config_file_is_validated(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('scenes = ["park"]\nseeds = [1]\ndetectors = ["oracle"]\nbogus = 1\n')
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['bogus'\]"):
        load_sweep_config(p)
    p.write_text('scenes = ["park"]\nseeds = [1]\ndetectors = ["sift"]\n')
    with pytest.raises(ValueError, match="detectors"):
        load_sweep_config(p)
    p.write_text('scenes = ["park"\n')
    with pytest.raises(ValueError, match="malformed TOML"):
        load_sweep_config(p)


def test_grid_order_and_size(noisy_park_spec, tmp_path):
    jobs = sweep_jobs(_config(noisy_park_spec), tmp_path)
    assert len(jobs) == 4
    assert [(j.seed, j.pixel_sigma_px) for j in jobs] == [(1, 0.0), (1, 2.0), (2, 0.0), (2, 2.0)]


@pytest.mark.slow
def test_dask_cluster_gives_the_local_results(noisy_park_spec, tmp_path):
    from dask.distributed import LocalCluster

    cfg = _config(noisy_park_spec)
    local = run_sweep(cfg, tmp_path / "local", jobs=1, progress=False)
    assert len(local) == 8 and (tmp_path / "local" / "sweep.csv").exists()
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", processes=True,
                      dashboard_address=None) as cluster:
        remote = run_sweep(cfg, tmp_path / "dask", dask_address=cluster.scheduler_address, progress=False)
    assert any(r["landmarks"] > 0 for r in local), "the sweep should map something"
    assert len(remote) == len(local)
    for a, b in zip(local, remote):
        for k in a:
            if k == "ms_per_step":          # wall time differs; every other number must be equal
                continue
            same = a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k]))
            assert same, f"{k}: local {a[k]} != dask {b[k]} in {a}"
