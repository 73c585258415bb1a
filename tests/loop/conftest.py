import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

# A small park with noisy odometry, in the format of the built-in specs (scenes/specs/*.toml).
NOISY_PARK = """
name = "testpark"
description = "small park with noisy odometry, for the closed-loop tests"
seed = 3

[area]
size_m = [30.0, 30.0]

[trees]
count = 22
placement = "poisson"
min_spacing_m = 3.5
radius_m = [0.18, 0.35]
height_m = [5.0, 8.0]
taper = [0.6, 0.75]
max_lean_deg = 4.0
clear_path_m = 2.0
species = { oak = 0.4, beech = 0.3, plane = 0.3 }

[canopy]
start_fraction = [0.5, 0.6]
radius_m = [1.5, 2.5]
branches = [2.0, 3.0]

[ground]
kind = "grass"
trunk_colour_share = 0.05

[sky]
kind = "clear"
fog = false
fog_start_m = 40.0
fog_end_m = 160.0

[lighting]
sun_elevation_deg = 50.0
sun_azimuth_deg = 150.0
sun_intensity = 0.7
ambient = 0.4
shadows = false

[camera]
width = 320
height = 240
fovy_deg = 55.0
height_m = 1.0
pitch_deg = 5.0

[traversal]
path = "loop"
size_m = [16.0, 12.0]
speed_m_s = 1.2
frame_dt_s = 0.3
frames = 120

[odometry]
xy_sigma_per_sqrt_m = 0.03
theta_sigma_per_sqrt_m = 0.03
theta_sigma_per_sqrt_rad = 0.03
"""


@pytest.fixture(scope="session")
def noisy_park_spec(tmp_path_factory):
    p = tmp_path_factory.mktemp("spec") / "testpark.toml"
    p.write_text(NOISY_PARK)
    return p


@pytest.fixture(scope="session")
def small_run(tmp_path_factory, noisy_park_spec):
    """A 40-frame 160x120 render of the test park (about 10 s)."""
    from sim import read_run, simulate

    d = tmp_path_factory.mktemp("runs") / "small"
    simulate(noisy_park_spec, d, frames=40, size=(160, 120), progress=False)
    return read_run(d)
