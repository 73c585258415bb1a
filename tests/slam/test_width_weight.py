"""The bearing weight from the width's consistency (``GraphParams.width_outlier_ratio``).

A 2-D world: a straight drive past four trees of 0.3 m diameter, seen with bearings (0.5 degree sigma), ranges
(10 %) and the angular width each diameter subtends. In a third of one tree's sightings the detection is
wrong the way a real one is: its bearing is 3 sigma off, all to one side, and its range 70 % long (a base
found up the trunk), so width x range gives a diameter 70 % too large.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from slam import AssociationParams, Observation, SlamParams, make_backend
from slam._params import GraphParams

TREES = np.array([[14.0, 3.0], [8.0, -3.5], [10.0, 3.0], [18.0, -3.0]])
DIAMETER_M = 0.3
SIGMA_B = math.radians(0.5)


def _drive(seed, width_weight):
    """Known-association gtsam run with the closed loop's settings (range bias per landmark, the width weight)
    or without the width weight; returns (landmark 0's distance to its tree, the number of widened
    sightings)."""
    rng = np.random.default_rng(seed)
    p = SlamParams.closed_loop()
    g = p.graph if width_weight else replace(p.graph, width_outlier_ratio=None)
    p = replace(p, association=AssociationParams(mode="known"), graph=g,
                stream=replace(p.stream, initial_pose=(0, 0, 0)))
    b = make_backend("gtsam", p)
    for k in range(61):
        x = 0.2 * k
        if k:
            b.predict(np.array([0.2, 0.0, 0.0]))
        obs = []
        for j, t in enumerate(TREES):
            d = t - np.array([x, 0.0])
            r = float(np.hypot(*d))
            if d[0] < 1.0 or r > 20.0:
                continue
            bearing = math.atan2(d[1], d[0]) + rng.normal(0.0, SIGMA_B)
            rr = r * (1.0 + rng.normal(0.0, 0.03))
            if j == 0 and k % 3 == 0:
                bearing, rr = bearing + 3 * SIGMA_B, 1.7 * r
            alpha = 2 * math.asin(DIAMETER_M / 2 / (r + DIAMETER_M / 2))
            obs.append(Observation(bearing, SIGMA_B, rr, 0.1 * rr, j, alpha))
        b.update(obs)
    b.finalize()
    xy = b.estimate().landmarks[0][0]
    return float(np.hypot(*(np.asarray(xy) - TREES[0]))), b.width_outliers


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_tree_with_a_third_of_its_sightings_off_stays_near_it(seed):
    off, _ = _drive(seed, False)
    on, widened = _drive(seed, True)
    print(f"seed {seed}: landmark 0 off its tree by {on:.3f} m with the width weight ({widened} sightings "
          f"widened), {off:.3f} m without")
    assert widened >= 5, f"expected the lifted sightings widened, got {widened}"
    assert on <= 0.2, f"landmark 0 {on:.3f} m from its tree, expected <= 0.2 m"
    assert on < off, f"landmark 0 {on:.3f} m from its tree with the width weight, expected below {off:.3f} m"


def test_width_outlier_parameters_are_checked():
    with pytest.raises(ValueError, match="width_outlier_ratio"):
        GraphParams(width_outlier_ratio=0.9)
    with pytest.raises(ValueError, match="width_outlier_sigma_scale"):
        GraphParams(width_outlier_sigma_scale=0.5)
    with pytest.raises(ValueError, match="angular_width"):
        Observation(0.1, 0.01, 5.0, 0.5, None, 4.0)
