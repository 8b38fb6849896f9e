"""Pinhole projection and camera-pose conventions (sim.camera)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.camera import (
    CameraConfigError,
    CameraMount,
    PinholeCamera,
    camera_pose,
    pose_from_states,
)

CAM = PinholeCamera(640, 480, math.radians(90.0))  # f = 320 px exactly


def test_intrinsics_follow_from_resolution_and_horizontal_fov():
    assert CAM.focal_px == pytest.approx(320.0)
    assert (CAM.K[0, 2], CAM.K[1, 2]) == (319.5, 239.5)
    assert math.degrees(CAM.vfov_rad) == pytest.approx(2 * math.degrees(math.atan(240 / 320)))


def test_known_point_lands_on_known_pixel():
    uv = CAM.project(np.array([[1.0, 0.5, 4.0]]))
    np.testing.assert_allclose(uv, [[320 * 0.25 + 319.5, 320 * 0.125 + 239.5]])


def test_points_behind_the_camera_project_to_nan():
    assert np.all(np.isnan(CAM.project(np.array([[0.0, 0.0, -1.0], [1.0, 1.0, 0.0]]))))


@settings(max_examples=60, deadline=None)
@given(u=st.floats(-100, 740), v=st.floats(-100, 580), z=st.floats(0.1, 500))
def test_unproject_then_project_returns_the_pixel(u, v, z):
    p = CAM.unproject(np.array([[u, v]]), z)
    assert p[0, 2] == pytest.approx(z)
    np.testing.assert_allclose(CAM.project(p), [[u, v]], atol=1e-6)


def test_level_camera_at_yaw_zero_looks_north_with_x_east_and_y_down():
    pose = camera_pose([0, 0, -5], 0.0, 0.0, 0.0, 0.0)
    R = pose.R_world_cam
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)  # optical axis north
    np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-12)  # image right = east
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-12)  # image down = down
    np.testing.assert_allclose(pose.position_ned_m, [0, 0, -5])


def test_gimbal_pitch_minus_90_degrees_looks_straight_down_with_image_top_forward():
    pose = camera_pose([0, 0, -10], 0.0, 0.0, 0.0, -math.pi / 2)
    np.testing.assert_allclose(pose.optical_axis_ned, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(-pose.R_world_cam[:, 1], [1, 0, 0], atol=1e-12)  # up = north
    # a point 2 m north on the ground appears above the image centre
    u, v = CAM.project_world(pose, np.array([[2.0, 0.0, 0.0]]))[0]
    assert u == pytest.approx(319.5) and v == pytest.approx(239.5 - 320 * 0.2)


def test_vehicle_yaw_rotates_the_view_and_gimbal_yaw_adds_to_it():
    east = camera_pose([0, 0, 0], 0.0, 0.0, math.pi / 2, 0.0).optical_axis_ned
    np.testing.assert_allclose(east, [0, 1, 0], atol=1e-12)
    both = camera_pose([0, 0, 0], 0.0, 0.0, math.radians(30), 0.0, math.radians(60))
    np.testing.assert_allclose(both.optical_axis_ned, [0, 1, 0], atol=1e-12)


def test_negative_gimbal_pitch_looks_down():
    axis = camera_pose([0, 0, -6], 0.0, 0.0, 0.0, math.radians(-30)).optical_axis_ned
    np.testing.assert_allclose(axis, [math.cos(math.radians(30)), 0, 0.5], atol=1e-12)


def test_stabilised_gimbal_ignores_body_tilt_but_a_fixed_mount_tilts_with_the_body():
    tilt = dict(roll_rad=math.radians(8), pitch_rad=math.radians(10), yaw_rad=0.0)
    g = camera_pose([0, 0, -6], gimbal_pitch_rad=math.radians(-30), **tilt,
                    mount=CameraMount.gimbal())
    np.testing.assert_allclose(g.optical_axis_ned,
                               camera_pose([0, 0, -6], 0, 0, 0, math.radians(-30)).optical_axis_ned,
                               atol=1e-12)
    fixed = camera_pose([0, 0, -6], 0.0, math.radians(10), 0.0, 0.0,
                        mount=CameraMount.fixed(math.radians(-30)))
    # body nose-up 10° and mount −30° → camera −20°
    np.testing.assert_allclose(fixed.optical_axis_ned,
                               [math.cos(math.radians(20)), 0, math.sin(math.radians(20))],
                               atol=1e-12)


def test_mount_lever_arm_moves_the_optical_centre_in_body_axes():
    pose = camera_pose([1, 2, -6], 0.0, 0.0, math.pi / 2, 0.0,
                       mount=CameraMount(offset_body_m=(0.2, 0.0, 0.1)))
    np.testing.assert_allclose(pose.position_ned_m, [1.0, 2.2, -5.9], atol=1e-12)


def test_ground_point_on_the_optical_axis_is_at_the_image_centre_and_homography_agrees():
    pose = camera_pose([0, 0, -10], 0.0, 0.0, 0.3, -math.pi / 4)
    ahead = np.array([[10 * math.cos(0.3), 10 * math.sin(0.3), 0.0]])
    np.testing.assert_allclose(CAM.project_world(pose, ahead), [[319.5, 239.5]], atol=1e-9)
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(5, 30, 20), rng.uniform(-10, 10, 20), np.zeros(20)))
    Hg = CAM.ground_homography(pose)
    q = np.column_stack((pts[:, :2], np.ones(20))) @ Hg.T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:3], CAM.project_world(pose, pts), atol=1e-9)


def test_horizon_of_a_level_camera_is_the_centre_row():
    pose = camera_pose([0, 0, -10], 0.0, 0.0, 0.0, 0.0)
    a, b, c = CAM.horizon_line(pose)
    assert a == pytest.approx(0.0, abs=1e-12)
    assert -c / b == pytest.approx(239.5)
    assert b * 400 + c > 0  # below the centre row the rays point down


@pytest.mark.parametrize(
    "args, match",
    [
        ((0, 480, 1.2), "width_px"),
        ((640.0, 480, 1.2), "width_px"),
        ((640, 10_000, 1.2), "height_px"),
        ((640, 480, 90.0), "degrees"),
        ((640, 480, 0.0), "field of view"),
        ((640, 480, float("nan")), "field of view"),
        ((640, 480, "wide"), "hfov_rad"),
    ],
)
def test_bad_resolution_or_fov_raises_a_clear_error(args, match):
    with pytest.raises(CameraConfigError, match=match):
        PinholeCamera(*args)


def test_bad_pose_inputs_raise_camera_config_errors():
    with pytest.raises(CameraConfigError, match="position_ned_m"):
        camera_pose([0, 0], 0, 0, 0, 0)
    with pytest.raises(CameraConfigError, match="finite"):
        camera_pose([0, 0, 0], float("nan"), 0, 0, 0)
    with pytest.raises(CameraConfigError, match="mount pitch"):
        CameraMount(pitch_rad=3.0)


def test_pose_from_vehicle_and_gimbal_states_matches_camera_pose():
    vehicle = SimpleNamespace(position_ned_m=np.array([1.0, 2.0, -6.0]), roll_rad=0.05,
                              pitch_rad=-0.1, yaw_rad=0.7)
    gimbal = SimpleNamespace(pitch_rad=-0.5, yaw_rad=0.2)
    a = pose_from_states(vehicle, gimbal)
    b = camera_pose([1, 2, -6], 0.05, -0.1, 0.7, -0.5, 0.2, CameraMount.gimbal())
    np.testing.assert_allclose(a.R_world_cam, b.R_world_cam)
    fixed = pose_from_states(vehicle, None, CameraMount.fixed(-0.4))
    np.testing.assert_allclose(fixed.R_world_cam, camera_pose(
        [1, 2, -6], 0.05, -0.1, 0.7, 0.0, 0.0, CameraMount.fixed(-0.4)).R_world_cam)
    with pytest.raises(CameraConfigError, match="yaw_rad"):
        pose_from_states(SimpleNamespace(position_ned_m=[0, 0, 0], roll_rad=0, pitch_rad=0))
