"""Shared test worlds of tests/slam (the suite imports with --import-mode=importlib: shared helpers are fixtures)."""

from dataclasses import replace

import gtsam
import pytest
from gtsam.symbol_shorthand import L, X

from slam import AssociationParams, OdometryNoise, SlamParams, World2DParams, simulate_world


def _nees_world(seed):
    """A 30 x 30 m forest of 20 trees, a 60 m loop in 200 steps, a 60 degree camera, 10 % misses."""
    return simulate_world(seed, World2DParams(n_trees=20, size_m=30.0, loop_length_m=60.0, n_steps=200,
                                              fov_deg=60.0, max_range_m=15.0, p_miss=0.1, spurious_fraction=0.0,
                                              min_separation_m=3.0))


def _told_the_truth(w, **ekf):
    """SlamParams (bearing-only, known association) whose odometry noise is the simulator's (2 % of distance,
    1 degree per metre, no floor); ``ekf``: EkfParams settings."""
    p = SlamParams.bearing_only(AssociationParams(mode="known", max_range_m=w.params.max_range_m),
                                initial_pose=tuple(w.poses[0]))
    return replace(p, odometry=OdometryNoise(min_sigma_xy_m=1e-6, min_sigma_theta_rad=1e-7), ekf=replace(p.ekf, **ekf))


def _false_alarm_world(seed=3, **kw):
    """24 x 24 m, 14 trees, a 40 m loop in 160 steps, 10 % misses, 30 % false alarms, noisy odometry."""
    base = dict(n_trees=14, size_m=24.0, loop_length_m=40.0, n_steps=160, fov_deg=90.0, max_range_m=15.0,
                min_separation_m=3.0, p_miss=0.1, spurious_fraction=0.3, odometry_translation_fraction=0.03,
                odometry_rotation_deg_per_m=2.0)
    base.update(kw)
    return simulate_world(seed, World2DParams(**base))


def _graph_books(b):
    """Every listed sighting of GraphSlam ``b`` has exactly one bearing factor in the batch graph and there is
    no other; no serial on two landmarks; each listed landmark's variable is in the optimum."""
    factors, listed, serials = {}, {}, []
    g = b._batch_graph
    for i in range(g.size()):
        f = g.at(i)
        if isinstance(f, gtsam.BearingFactor2D):
            factors[tuple(f.keys())] = factors.get(tuple(f.keys()), 0) + 1
    for lid, s in b._sightings.items():
        assert lid in b._landmarks and b._batch.exists(L(lid)), f"landmark {lid} listed but not in the optimum"
        for k, _, serial in s:
            assert b.assignments[serial] == lid, (serial, b.assignments.get(serial), lid)
            listed[(X(k), L(lid))] = listed.get((X(k), L(lid)), 0) + 1
            serials.append(serial)
    assert len(serials) == len(set(serials)), "a sighting on two landmarks"
    assert factors == listed, f"{len(factors)} factor pairs against {len(listed)} listed sightings"


@pytest.fixture
def graph_books():
    """``graph_books(backend)``: asserts the end-of-run bookkeeping of a GraphSlam (one bearing factor per
    listed sighting, no other, no sighting on two landmarks; test_graph_batch.py, test_graph_gnc_remap.py)."""
    return _graph_books


@pytest.fixture
def false_alarm_world():
    """``false_alarm_world(seed=3, **world_params)``: the small world with 30 % false alarms of the
    end-of-run association tests (test_graph_global.py, test_graph_batch.py)."""
    return _false_alarm_world


@pytest.fixture
def nees_world():
    """``nees_world(seed)``: the known-association NEES world (20 trees in 30 x 30 m, a 60 m loop)."""
    return _nees_world


@pytest.fixture
def told_the_truth():
    """``told_the_truth(world, **ekf_params)``: SlamParams with the world's own odometry noise."""
    return _told_the_truth


def _stream(b, w, known=True):
    """Stream world ``w`` through the back end ``b`` (known association: the true ids); returns ``b``."""
    b.update(w.observations(0, known, keep_spurious=not known))
    for k, u in enumerate(w.odometry):
        b.predict(u)
        b.update(w.observations(k + 1, known, keep_spurious=not known))
    return b


@pytest.fixture
def stream():
    """``stream(backend, world, known=True)``: the world's odometry and observations through a back end
    built directly (e.g. the Euclidean :class:`slam.ekf.EkfSlam` with known association)."""
    return _stream
