"""follow.geometry: camera model round trips, frames, ground/size estimates, fusion, attitude look-up."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from follow.config import GeometryParams
from follow.geometry import (
    AngleHistory,
    Attitude,
    CameraIntrinsics,
    FixedMount,
    GeometryError,
    GimbalMount,
    PositionEstimate,
    TimedHistory,
    bearing_elevation,
    box_from_normalised_point,
    box_from_normalised_rect,
    camera_to_ned,
    fuse_estimates,
    ground_intersection,
    image_errors,
    interpolate_angles,
    locate_target,
    mount_from_params,
    pixel_to_ray,
    range_from_box_height,
    ray_to_pixel,
    rot_zyx,
    wrap_angle,
)
from tracker.base import Box

INTR = CameraIntrinsics.from_fov(640, 480, math.radians(70.0))
DISTORTED = CameraIntrinsics(640, 480, 500.0, 505.0, 321.0, 242.0, (-0.25, 0.08, 0.001, -0.0005, -0.01))
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def project_world_point(intr, r_ned_cam, cam_ned, point_ned):
    """Test oracle: world point → pixel through the same camera (independent of locate_target)."""
    vec_cam = r_ned_cam.T @ (np.asarray(point_ned) - np.asarray(cam_ned))
    return ray_to_pixel(intr, vec_cam)


def person_box(intr, r_ned_cam, cam_ned, feet_ne, height_m, width_px=20.0):
    feet = np.array([feet_ne[0], feet_ne[1], 0.0])
    head = feet - np.array([0.0, 0.0, height_m])
    u_f, v_f = project_world_point(intr, r_ned_cam, cam_ned, feet)
    u_h, v_h = project_world_point(intr, r_ned_cam, cam_ned, head)
    # pixel edges: top edge = y - 0.5, bottom edge = y + h - 0.5 (Box convention)
    return Box.from_center(0.5 * (u_f + u_h), 0.5 * (v_h + v_f), width_px, v_f - v_h)


def test_intrinsics_from_fov_put_the_image_edge_at_half_the_fov():
    ray = pixel_to_ray(INTR, -0.5, INTR.cy)
    assert math.degrees(math.atan2(-ray[0], ray[2])) == pytest.approx(35.0, abs=1e-9)
    assert np.allclose(pixel_to_ray(INTR, INTR.cx, INTR.cy), [0.0, 0.0, 1.0])


@given(st.floats(0, 639), st.floats(0, 479))
@settings(max_examples=60, deadline=None, derandomize=True)
def test_pixel_ray_pixel_round_trip_with_and_without_distortion(u, v):
    for intr in (INTR, DISTORTED):
        ray = pixel_to_ray(intr, u, v)
        assert ray.shape == (3,) and np.linalg.norm(ray) == pytest.approx(1.0)
        assert np.allclose(ray_to_pixel(intr, ray), [u, v], atol=1e-3)


def test_distortion_moves_corner_pixels_but_not_the_principal_point():
    straight = CameraIntrinsics(640, 480, 500.0, 505.0, 321.0, 242.0)
    assert np.allclose(pixel_to_ray(DISTORTED, 321.0, 242.0), [0, 0, 1])
    assert not np.allclose(pixel_to_ray(DISTORTED, 5.0, 5.0), pixel_to_ray(straight, 5.0, 5.0), atol=1e-3)


def test_vectorised_rays_have_shape_n_by_3():
    rays = pixel_to_ray(INTR, np.array([0.0, 100.0, 639.0]), np.array([0.0, 240.0, 479.0]))
    assert rays.shape == (3, 3)
    with pytest.raises(GeometryError):
        pixel_to_ray(INTR, np.array([1.0, 2.0]), np.array([1.0]))
    with pytest.raises(GeometryError, match="finite"):
        pixel_to_ray(INTR, math.nan, 1.0)


def test_calibration_file_toml_and_json_are_read_and_scaled(tmp_path):
    toml = tmp_path / "cam.toml"
    toml.write_text("fx = 800.0\nfy = 810.0\ncx = 639.5\ncy = 359.5\nk1 = -0.1\nwidth = 1280\nheight = 720\n")
    half = CameraIntrinsics.from_file(toml, 640, 360)
    assert (half.fx, half.fy) == (400.0, 405.0)
    assert (half.cx, half.cy) == pytest.approx((319.5, 179.5))
    assert half.dist[0] == -0.1 and half.has_distortion
    js = tmp_path / "cam.json"
    js.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240}))
    assert CameraIntrinsics.from_file(js, 640, 480).matrix[0, 2] == 320


@pytest.mark.parametrize(
    "content, message",
    [
        ("fx = 1\nfy = 1\ncx = 1\n", "lacks"),
        ("fx = 1\nfy = 1\ncx = 1\ncy = 1\nfoo = 2\n", "unknown"),
        ("fx = 'a'\nfy = 1\ncx = 1\ncy = 1\n", "number"),
        ("fx = -5\nfy = 1\ncx = 1\ncy = 1\n", "positive"),
        ("fx = = 1", "parse"),
    ],
)
def test_bad_calibration_files_raise_geometry_error(tmp_path, content, message):
    path = tmp_path / "cam.toml"
    path.write_text(content)
    with pytest.raises(GeometryError, match=message):
        CameraIntrinsics.from_file(path, 640, 480)


def test_missing_calibration_file_names_it(tmp_path):
    with pytest.raises(GeometryError, match="nope.toml"):
        CameraIntrinsics.from_file(tmp_path / "nope.toml", 640, 480)


@given(angle, st.floats(-1.5, 1.5), angle)
@settings(max_examples=50, deadline=None, derandomize=True)
def test_rot_zyx_is_a_rotation(roll, pitch, yaw):
    r = rot_zyx(roll, pitch, yaw)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_known_rotations():
    assert np.allclose(rot_zyx(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0])  # yaw 90°: nose east
    assert np.allclose(rot_zyx(0, math.radians(-30), 0) @ [1, 0, 0],
                       [math.cos(math.radians(30)), 0, math.sin(math.radians(30))])  # nose down
    assert np.allclose(rot_zyx(math.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1])  # roll right: right wing down


def test_level_camera_looks_north_with_image_right_east_and_image_down_down():
    r = camera_to_ned(Attitude(0, 0, 0), GimbalMount(0.0))
    assert np.allclose(r @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(r @ [0, 1, 0], [0, 0, 1])


def test_gimbal_pitch_minus_90_looks_straight_down_whatever_the_vehicle_tilt():
    r = camera_to_ned(Attitude(0.2, -0.15, 1.0), GimbalMount(-math.pi / 2))
    assert np.allclose(r @ [0, 0, 1], [0, 0, 1])


def test_body_relative_gimbal_and_fixed_mount_add_vehicle_pitch():
    att = Attitude(0.0, math.radians(-10), 0.0)  # nose 10° down
    for mount in (GimbalMount(math.radians(-20), stabilised=False), FixedMount(math.radians(-20))):
        _, el = bearing_elevation(camera_to_ned(att, mount) @ [0, 0, 1])
        assert math.degrees(el) == pytest.approx(-30.0)
    _, el = bearing_elevation(camera_to_ned(att, GimbalMount(math.radians(-20))) @ [0, 0, 1])
    assert math.degrees(el) == pytest.approx(-20.0)


def test_gimbal_yaw_is_relative_to_vehicle_heading():
    r = camera_to_ned(Attitude(0, 0, math.radians(30)), GimbalMount(0.0, yaw_rad=math.radians(15)))
    az, _ = bearing_elevation(r @ [0, 0, 1])
    assert math.degrees(az) == pytest.approx(45.0)


def test_non_finite_angles_are_refused():
    with pytest.raises(GeometryError, match="finite"):
        camera_to_ned(Attitude(0, math.nan, 0), GimbalMount(0.0))


@given(
    st.floats(-40, 40), st.floats(-40, 40), st.floats(3, 40), angle,
    st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.booleans(),
)
@settings(max_examples=80, deadline=None, derandomize=True)
def test_ground_intersection_inverts_the_projection_of_the_feet(dn, de, h, yaw, roll, pitch, stab):
    """Given a camera aimed at a person on flat ground, when the feet are projected and located
    again, then the ground estimate lands on the feet (exactly) and the size estimate nearby."""
    if math.hypot(dn, de) < 2.0:
        dn, de = dn + 5.0, de
    az = math.atan2(de, dn)
    # a rolled camera shows the person slanted (feet not at the box's bottom centre): keep the
    # camera unrolled here so that the ground estimate is exact; see the next test for roll
    # (with a body-relative mount the gimbal yaw must then be 0: yawing inside a pitched body rolls)
    att = Attitude(roll, pitch, yaw) if stab else Attitude(0.0, pitch, az)
    # aim the gimbal at the person's mid-height
    dep = math.atan2(h - 0.875, math.hypot(dn, de))
    mount_yaw = float(wrap_angle(az - yaw)) if stab else 0.0
    mount_pitch = -dep if stab else -dep - pitch  # (small roll: approximate aim is fine)
    r = camera_to_ned(att, GimbalMount(mount_pitch, mount_yaw, stabilised=stab))
    cam = np.array([10.0, -5.0, -h])
    box = person_box(INTR, r, cam, (10.0 + dn, -5.0 + de), 1.75)
    if box.y < 2 or box.y + box.h > 478 or box.h < 8:
        return  # not a usable view of the person
    # the oracle's person is a line standing on one point: no feet in front of it
    params = GeometryParams(height_agl_std_m=0.0, feet_offset_m=0.0)
    fix = locate_target(box, INTR, r, cam[:2], h, params)
    feet_depression = math.atan2(h, math.hypot(dn, de))
    if feet_depression < params.min_depression_rad - 1e-3:
        assert not fix.ground.valid  # too near the horizon to trust the ground
        return
    if feet_depression < params.min_depression_rad + 1e-3:
        return  # on the threshold: either answer is right
    assert fix.ground.valid
    assert np.allclose(fix.ground.offset_ne_m, [dn, de], atol=1e-6 * max(1.0, math.hypot(dn, de)))
    if fix.size.valid:
        # exact for a person on the centre column; off it the box's centre column is not the
        # person's (a vertical line leans in a pitched image): well under a per cent here
        assert fix.size.range_m == pytest.approx(math.hypot(dn, de), rel=0.01)
    assert fix.valid and fix.method in ("fused", "ground")
    assert np.allclose(fix.pos_ne_m, [10.0 + dn, -5.0 + de], rtol=0.05, atol=0.3)


def test_rolled_body_fixed_camera_still_locates_the_person_within_a_few_per_cent():
    att = Attitude(math.radians(8), math.radians(-5), 0.3)
    r = camera_to_ned(att, FixedMount(math.radians(-35)))
    axis = r @ [0, 0, 1]
    cam = np.array([0.0, 0.0, -10.0])
    feet = cam + axis * (10.0 / axis[2])  # where the optical axis meets the ground
    box = person_box(INTR, r, cam, feet[:2], 1.75)
    fix = locate_target(box, INTR, r, cam[:2], 10.0, GeometryParams(feet_offset_m=0.0))
    assert fix.method == "fused"
    assert np.linalg.norm(fix.pos_ne_m - feet[:2]) < 0.03 * np.linalg.norm(feet[:2])


def test_ground_estimate_is_invalid_near_the_horizon_and_looking_up():
    kw = dict(angle_std_rad=0.003, height_std_m=0.3, min_depression_rad=math.radians(4), max_range_m=150)
    assert not ground_intersection(np.array([1.0, 0.0, 0.0]), 10.0, **kw).valid
    assert not ground_intersection(np.array([1.0, 0.0, -0.2]), 10.0, **kw).valid
    assert not ground_intersection(np.array([1.0, 0.0, math.tan(math.radians(3))]), 10.0, **kw).valid
    assert ground_intersection(np.array([1.0, 0.0, math.tan(math.radians(6))]), 10.0, **kw).valid
    assert not ground_intersection(np.array([1.0, 0.0, 1.0]), -1.0, **kw).valid


def test_ground_estimate_uncertainty_grows_toward_the_horizon():
    kw = dict(angle_std_rad=0.003, height_std_m=0.3, min_depression_rad=math.radians(2), max_range_m=1000)
    steep = ground_intersection(np.array([1.0, 0.0, 1.0]), 10.0, **kw)
    shallow = ground_intersection(np.array([1.0, 0.0, 0.1]), 10.0, **kw)
    assert steep.range_m == pytest.approx(10.0) and shallow.range_m == pytest.approx(100.0)
    assert shallow.cov_ne_m2[0, 0] > 50 * steep.cov_ne_m2[0, 0]


def test_level_camera_far_person_uses_the_size_estimate_only():
    r = camera_to_ned(Attitude(0, 0, 0), GimbalMount(0.0))
    cam = np.array([0.0, 0.0, -1.0])  # 1 m above ground, looking at the horizon
    box = person_box(INTR, r, cam, (60.0, 0.0), 1.75)
    fix = locate_target(box, INTR, r, cam[:2], 1.0, GeometryParams())
    assert fix.method == "size" and not fix.ground.valid
    assert fix.range_m == pytest.approx(60.0, rel=0.02)


def test_box_cut_by_the_bottom_edge_gives_no_estimate_of_either_kind():
    r = camera_to_ned(Attitude(0, 0, 0), GimbalMount(math.radians(-40)))
    fix = locate_target(Box(300, 400, 30, 80), INTR, r, (0.0, 0.0), 8.0, GeometryParams())
    assert not fix.valid and fix.method == "none"
    assert "bottom edge" in fix.ground.why


def test_range_from_box_height_is_exact_for_an_upright_person():
    # camera 10 m up, person 6 m away: feet 59.04° and head 53.97° below the horizon
    dep_b, dep_t = math.atan2(10.0, 6.0), math.atan2(10.0 - 1.75, 6.0)
    assert range_from_box_height(dep_t, dep_b, 1.75) == pytest.approx(6.0)
    with pytest.raises(GeometryError, match="below"):
        range_from_box_height(dep_b, dep_t, 1.75)
    with pytest.raises(GeometryError, match="vertical"):
        range_from_box_height(0.1, math.pi / 2, 1.75)


def test_fusion_is_inverse_variance_weighting():
    a = PositionEstimate(True, np.array([10.0, 0.0]), np.diag([4.0, 0.01]), 10.0)
    b = PositionEstimate(True, np.array([12.0, 0.0]), np.diag([1.0, 0.01]), 12.0)
    f = fuse_estimates([a, b])
    assert f.offset_ne_m[0] == pytest.approx((10 / 4 + 12 / 1) / (1 / 4 + 1 / 1))
    assert f.cov_ne_m2[0, 0] == pytest.approx(1 / (1 / 4 + 1))
    assert f.cov_ne_m2[1, 1] == pytest.approx(0.005)
    assert fuse_estimates([a, PositionEstimate(False, np.full(2, np.nan), np.full((2, 2), np.nan), math.nan, "x")]) is a
    assert not fuse_estimates([]).valid


def test_image_errors_are_zero_at_the_centre_and_atan_of_the_offset_when_level():
    r = camera_to_ned(Attitude(0, 0, 0.7), GimbalMount(0.0))
    assert image_errors(INTR, r, INTR.cx, INTR.cy) == pytest.approx((0.0, 0.0), abs=1e-12)
    b, e = image_errors(INTR, r, INTR.cx + 100.0, INTR.cy)
    assert b == pytest.approx(math.atan(100.0 / INTR.fx)) and e == pytest.approx(0.0, abs=1e-12)
    b, e = image_errors(INTR, r, INTR.cx, INTR.cy - 50.0)  # above centre → positive elevation error
    assert e == pytest.approx(math.atan(50.0 / INTR.fy)) and b == pytest.approx(0.0, abs=1e-12)


def test_locate_target_reports_bearing_error_of_the_box_centre():
    r = camera_to_ned(Attitude(0, 0, 0), GimbalMount(math.radians(-30)))
    fix = locate_target(Box.from_center(INTR.cx + 80, INTR.cy, 20, 60), INTR, r, (0, 0), 10.0, GeometryParams())
    assert fix.bearing_err_rad > 0
    assert fix.bearing_err_rad == pytest.approx(image_errors(INTR, r, INTR.cx + 80, INTR.cy)[0])


def test_bad_boxes_raise_geometry_error():
    r = np.eye(3)
    for box in (Box(0, 0, 0, 10), Box(math.nan, 0, 5, 5)):
        with pytest.raises(GeometryError):
            locate_target(box, INTR, r, (0, 0), 10.0, GeometryParams())
    with pytest.raises(GeometryError, match="3×3"):
        locate_target(Box(0, 0, 5, 5), INTR, np.eye(2), (0, 0), 10.0, GeometryParams())


def test_angle_interpolation_takes_the_short_way_across_pi():
    t = np.array([0.0, 1.0])
    yaw = np.array([[math.radians(179)], [math.radians(-179)]])
    assert abs(interpolate_angles(t, yaw, 0.5)[0]) == pytest.approx(math.pi)
    assert math.degrees(interpolate_angles(t, yaw, 0.25)[0]) == pytest.approx(179.5)
    assert math.degrees(interpolate_angles(t, yaw, 5.0)[0]) == pytest.approx(-179.0)  # held, no extrapolation


def test_angle_history_interpolates_and_reports_the_gap():
    hist = AngleHistory(k=3, max_samples=4)
    for i in range(6):
        hist.append(float(i), (0.0, 0.1 * i, 3.0 + 0.1 * i))
    hist.append(5.0, (9.0, 9.0, 9.0))  # repeated timestamp: ignored
    assert len(hist) == 4
    angles, gap = hist.at(4.5)
    assert gap == 0.0
    assert angles[1] == pytest.approx(0.45)
    assert angles[2] == pytest.approx(float(wrap_angle(3.45)))
    _, gap = hist.at(7.0)
    assert gap == pytest.approx(2.0)
    with pytest.raises(GeometryError):
        AngleHistory().at(0.0)
    with pytest.raises(GeometryError):
        interpolate_angles(np.array([1.0, 0.0]), np.zeros((2, 1)), 0.5)


def test_timed_history_interpolates_positions_linearly_and_angles_across_pi():
    hist = TimedHistory(k=2, wrap=(False, True))
    hist.append(0.0, (10.0, math.radians(179)))
    hist.append(1.0, (20.0, math.radians(-179)))
    values, gap = hist.at(0.5)
    assert values[0] == pytest.approx(15.0) and abs(values[1]) == pytest.approx(math.pi)
    assert gap == 0.0 and hist.latest_s == 1.0
    with pytest.raises(GeometryError):
        TimedHistory(k=2, wrap=(True,))
    with pytest.raises(GeometryError, match="finite"):
        hist.append(2.0, (math.nan, 0.0))


def test_ground_station_rectangle_becomes_a_pixel_box():
    box = box_from_normalised_rect(0.25, 0.5, 0.75, 1.0, 640, 480)
    assert box.as_tuple() == (160.0, 240.0, 320.0, 240.0)
    full = box_from_normalised_rect(0.0, 0.0, 1.0, 1.0, 640, 480)
    assert (full.cx, full.cy) == (INTR.cx, INTR.cy)
    for bad in ((0.5, 0.5, 0.4, 0.9), (0.0, 0.0, 1.2, 1.0), (math.nan, 0.0, 1.0, 1.0)):
        with pytest.raises(GeometryError):
            box_from_normalised_rect(*bad, 640, 480)


def test_ground_station_point_becomes_a_person_shaped_box_around_it():
    box = box_from_normalised_point(0.5, 0.5, 0.1, 640, 480)
    assert (box.cx, box.cy) == pytest.approx((INTR.cx, INTR.cy))
    assert box.h == pytest.approx(128.0) and box.w == pytest.approx(0.4 * 128.0)
    tiny = box_from_normalised_point(0.5, 0.5, 0.0, 640, 480)
    assert tiny.h == 24.0
    with pytest.raises(GeometryError):
        box_from_normalised_point(0.5, 1.5, 0.1, 640, 480)


def test_intrinsics_and_mount_from_the_configuration(tmp_path):
    assert CameraIntrinsics.from_params(GeometryParams(), 640, 480) == INTR
    cal = tmp_path / "cam.json"
    cal.write_text(json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240}))
    assert CameraIntrinsics.from_params(GeometryParams(calibration_file=str(cal)), 640, 480).fx == 500
    fixed = mount_from_params(GeometryParams(mount="fixed", fixed_pitch_rad=-0.3))
    assert isinstance(fixed, FixedMount) and fixed.pitch_rad == -0.3
    gimbal = mount_from_params(GeometryParams(gimbal_stabilised=False), -0.5, 0.1)
    assert gimbal == GimbalMount(-0.5, 0.1, stabilised=False)
    with pytest.raises(GeometryError, match="unknown"):
        mount_from_params(GeometryParams())


@given(st.floats(-30, 30), st.floats(-30, 30), st.floats(4, 30), angle)
@settings(max_examples=40, deadline=None, derandomize=True)
def test_person_box_is_the_projection_locate_target_inverts(dn, de, h, yaw):
    """Given the predicted position of a person, when ``geometry.person_box`` draws the box
    such a person has in the image, then its height is the projected head-to-feet span (the
    oracle above) and locating that box gives the position back."""
    from follow.geometry import person_box as project_person_box

    if math.hypot(dn, de) < 3.0:
        dn += 6.0
    az = math.atan2(de, dn)
    dep = math.atan2(h - 0.875, math.hypot(dn, de))
    r = camera_to_ned(Attitude(0.0, 0.0, az), GimbalMount(-dep, 0.0, stabilised=True))
    cam = np.array([3.0, -4.0, -h])
    target = (3.0 + dn, -4.0 + de)
    got = project_person_box(INTR, r, cam[:2], h, target, 1.75, 0.4)
    want = person_box(INTR, r, cam, target, 1.75)
    assert got is not None
    x, y, w, bh = got
    assert bh == pytest.approx(want.h, rel=1e-9) and w == pytest.approx(0.4 * bh)
    assert y == pytest.approx(want.y, abs=1e-6)
    assert x + (w - 1.0) / 2.0 == pytest.approx(want.x + (want.w - 1.0) / 2.0, abs=1e-6)
    if y < 2 or y + bh > 478 or bh < 8:
        return
    fix = locate_target(Box(x, y, w, bh), INTR, r, cam[:2], h, GeometryParams(feet_offset_m=0.0))
    assert fix.valid
    assert np.allclose(fix.pos_ne_m, target, atol=1e-6 * max(1.0, math.hypot(dn, de)))
    # with feet in front of the person's centre, both sides agree on the same offset
    got = project_person_box(INTR, r, cam[:2], h, target, 1.75, 0.4, 0.3)
    if got is None or got[1] < 2 or got[1] + got[3] > 478:
        return
    fix = locate_target(Box(*got), INTR, r, cam[:2], h, GeometryParams(feet_offset_m=0.3))
    assert fix.ground.valid
    assert np.allclose(np.asarray(cam[:2]) + fix.ground.offset_ne_m, target,
                       atol=1e-6 * max(1.0, math.hypot(dn, de)))


def test_feet_offset_moves_the_ground_estimate_along_the_line_of_sight():
    """Given a box whose bottom edge is the near edge of a person's feet, when the feet offset
    is set, then the ground estimate lies that much farther along the line of sight, across it
    nothing moves, and its covariance is that of the plain intersection."""
    r = camera_to_ned(Attitude(0.0, 0.0, 0.7), GimbalMount(math.radians(-35), 0.0))
    box = Box.from_center(INTR.cx + 40, INTR.cy + 30, 20, 60)
    plain = locate_target(box, INTR, r, (2.0, 3.0), 10.0, GeometryParams(feet_offset_m=0.0)).ground
    moved = locate_target(box, INTR, r, (2.0, 3.0), 10.0, GeometryParams(feet_offset_m=0.4)).ground
    assert plain.valid and moved.valid
    assert moved.range_m == pytest.approx(plain.range_m + 0.4)
    los = plain.offset_ne_m / np.linalg.norm(plain.offset_ne_m)
    assert np.allclose(moved.offset_ne_m - plain.offset_ne_m, 0.4 * los, atol=1e-12)
    assert np.array_equal(moved.cov_ne_m2, plain.cov_ne_m2)


def test_person_box_behind_the_camera_or_not_finite_is_none():
    from follow.geometry import person_box as project_person_box

    r = camera_to_ned(Attitude(0.0, 0.0, 0.0), GimbalMount(math.radians(-20), 0.0, stabilised=True))
    assert project_person_box(INTR, r, (0.0, 0.0), 10.0, (12.0, 0.0), 1.75, 0.4) is not None
    assert project_person_box(INTR, r, (0.0, 0.0), 10.0, (-12.0, 0.0), 1.75, 0.4) is None  # behind
    assert project_person_box(INTR, r, (0.0, 0.0), math.nan, (12.0, 0.0), 1.75, 0.4) is None
    assert project_person_box(INTR, r, (0.0, 0.0), 10.0, (12.0, 0.0), 0.0, 0.4) is None
