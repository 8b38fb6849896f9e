"""Two implementations that must agree: follow.geometry's camera model and the simulator's
(sim.camera, written independently). Skipped where the simulator's camera is not present."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.geometry import (
    Attitude,
    CameraIntrinsics,
    FixedMount,
    GimbalMount,
    camera_to_ned,
    ray_to_pixel,
)

sim_camera = pytest.importorskip("sim.camera")
angle = st.floats(-math.pi, math.pi)
tilt = st.floats(-0.4, 0.4)


@given(tilt, tilt, angle, st.floats(-1.5, 0.3), st.floats(-1.0, 1.0), st.booleans())
@settings(max_examples=100, deadline=None, derandomize=True)
def test_camera_rotation_agrees_with_the_simulator(roll, pitch, yaw, g_pitch, g_yaw, stabilised):
    ours = camera_to_ned(Attitude(roll, pitch, yaw), GimbalMount(g_pitch, g_yaw, stabilised=stabilised))
    mount = sim_camera.CameraMount(pitch_rad=0.0, stabilised=stabilised)
    theirs = sim_camera.camera_pose((0.0, 0.0, -10.0), roll, pitch, yaw, g_pitch, g_yaw, mount).R_world_cam
    assert np.allclose(ours, theirs, atol=1e-12)


@given(tilt, tilt, angle, st.floats(-1.5, 0.3))
@settings(max_examples=50, deadline=None, derandomize=True)
def test_fixed_mount_agrees_with_the_simulator(roll, pitch, yaw, m_pitch):
    ours = camera_to_ned(Attitude(roll, pitch, yaw), FixedMount(m_pitch))
    theirs = sim_camera.camera_pose((0.0, 0.0, -10.0), roll, pitch, yaw, 0.0, 0.0,
                                    sim_camera.CameraMount.fixed(m_pitch)).R_world_cam
    assert np.allclose(ours, theirs, atol=1e-12)


def test_intrinsics_and_projection_agree_with_the_simulator():
    ours = CameraIntrinsics.from_fov(640, 480, math.radians(70))
    theirs = sim_camera.PinholeCamera(640, 480, math.radians(70))
    pts = np.array([[0.3, -0.2, 5.0], [-1.0, 0.5, 3.0], [0.0, 0.0, 1.0]])
    assert np.allclose(ray_to_pixel(ours, pts), theirs.project(pts), atol=1e-9)
