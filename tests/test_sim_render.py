"""The renderer: ground, sky, people, occluders, sensor effects, and per-frame truth."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from sim.camera import PinholeCamera, camera_pose
from sim.people import Appearance, Leg, Person, Stop, WalkPath
from sim.render import Renderer, RenderError, RenderParams, angular_rate_between
from sim.world import GroundParams, Lighting, Post, Tree, Wall, World, make_ground

CAM = PinholeCamera.from_fov_deg(320, 240, 80.0)
QUIET = RenderParams(noise_std_dn=0.0, shadows=False)
GROUND = make_ground(5, GroundParams(size_m=40.0, m_per_px=0.1))


def _standing(pid, ne, heading=0.0, app=None):
    path = WalkPath(ne, [Stop(100.0)], start_heading_rad=heading)
    return Person(pid, app or Appearance(), path)


def _world(people=(), occluders=(), lighting=None):
    return World(GROUND, tuple(people), people[0].person_id if people else 1, tuple(occluders),
                 lighting or Lighting())


def _behind_pose(target_ne=(0.0, 0.0), back_m=8.0, up_m=6.0):
    pitch = -math.atan2(up_m - 1.0, back_m)
    return camera_pose([target_ne[0] - back_m, target_ne[1], -up_m], 0, 0, 0, pitch)


def _digest(img):
    return hashlib.sha256(img.tobytes()).hexdigest()


def test_frames_are_uint8_bgr_of_the_camera_size():
    fr = Renderer(CAM, _world([_standing(1, (0, 0))])).render(_behind_pose(), 0.0)
    assert fr.image.dtype == np.uint8 and fr.image.shape == (240, 320, 3)


def _changed_box(with_p, empty, thr):
    diff = np.abs(with_p.image.astype(int) - empty.image.astype(int)).max(axis=2) > thr
    ys, xs = np.nonzero(diff)
    return np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)


@pytest.mark.parametrize("back_m, up_m", [(8.0, 6.0), (4.0, 2.5)])
@pytest.mark.parametrize("antialias", [False, True])
def test_box_matches_the_rendered_figure(antialias, back_m, up_m):
    pose = _behind_pose(back_m=back_m, up_m=up_m)
    params = RenderParams(noise_std_dn=0.0, shadows=False, antialias=antialias)
    for heading in (0.0, 1.0, 2.5):
        person = _standing(1, (0, 0), heading, Appearance(shirt_bgr=(255, 0, 255)))
        with_p = Renderer(CAM, _world([person]), params).render(pose, 1.0)
        empty = Renderer(CAM, World(GROUND), params).render(pose, 1.0)
        b = with_p.truth.target.box
        truth = np.array([b.x, b.y, b.x + b.w, b.y + b.h])
        if antialias:
            # anti-aliased edges add partial-coverage fringes: edges agree within 1.5 px
            mask = _changed_box(with_p, empty, 40)
            assert np.abs(mask - truth).max() <= 1.5, (heading, truth, mask)
        else:
            mask = _changed_box(with_p, empty, 0)
            np.testing.assert_array_equal(mask, truth)
        assert with_p.truth.target.visible_fraction == pytest.approx(1.0)


def test_person_nearer_the_camera_looks_bigger():
    # the same viewing angle from twice as far: half the size
    world = _world([_standing(1, (0, 0))])
    near = Renderer(CAM, world, QUIET).render(_behind_pose(back_m=6, up_m=4.5), 0)
    far = Renderer(CAM, world, QUIET).render(_behind_pose(back_m=12, up_m=9.0), 0)
    assert near.truth.target.box.h / far.truth.target.box.h == pytest.approx(2.0, rel=0.1)


def test_a_wall_between_camera_and_person_hides_it_and_a_low_wall_hides_part():
    person = _standing(1, (0, 0))
    pose = _behind_pose(back_m=8, up_m=3)
    tall = Wall((-0.8, -3.0), (-0.8, 3.0), height_m=4.0)
    low = Wall((-0.8, -3.0), (-0.8, 3.0), height_m=1.0)
    hidden = Renderer(CAM, _world([person], [tall]), QUIET).render(pose, 0).truth.target
    partly = Renderer(CAM, _world([person], [low]), QUIET).render(pose, 0).truth.target
    clear = Renderer(CAM, _world([person], []), QUIET).render(pose, 0).truth.target
    assert hidden.visible_fraction < 0.02 and hidden.box is not None
    assert 0.2 < partly.visible_fraction < 0.8
    assert clear.visible_fraction == pytest.approx(1.0)
    # the same wall behind the person hides nothing
    behind = Wall((1.5, -3.0), (1.5, 3.0), height_m=4.0)
    assert Renderer(CAM, _world([person], [behind]), QUIET).render(
        pose, 0).truth.target.visible_fraction == pytest.approx(1.0)


def test_a_tree_crown_and_a_post_occlude_what_is_behind_them():
    person = _standing(1, (0, 0))
    pose = _behind_pose(back_m=8, up_m=6)
    # a crown on the line of sight, 2 m in front of the person at about 2.2 m height
    tree = Tree((-2.7, 0.0), trunk_radius_m=0.1, trunk_height_m=0.8, crown_radius_m=1.5, seed=1)
    vis = Renderer(CAM, _world([person], [tree]), QUIET).render(pose, 0).truth.target
    assert vis.visible_fraction < 0.3
    post = Post((-0.5, 0.0), radius_m=0.1, height_m=3.0)
    vis_post = Renderer(CAM, _world([person], [post]), QUIET).render(pose, 0).truth.target
    assert 0.1 < vis_post.visible_fraction < 0.9  # a 0.2 m post hides a part, not all


def test_nearer_person_occludes_farther_and_distractor_boxes_are_reported():
    target = _standing(1, (0, 0))
    other = _standing(2, (-0.7, 0.0), app=Appearance(shirt_bgr=(200, 200, 0)))
    fr = Renderer(CAM, _world([target, other]), QUIET).render(_behind_pose(back_m=8, up_m=3), 0)
    assert fr.truth.target.visible_fraction < 0.6
    (d,) = fr.truth.distractors
    assert d.person_id == 2 and d.visible_fraction == pytest.approx(1.0) and d.box is not None


def test_person_out_of_view_or_behind_the_camera_has_no_box():
    person = _standing(1, (0, 0))
    away = camera_pose([-8, 0, -6], 0, 0, math.pi, -0.3)  # looking south, person is north
    t = Renderer(CAM, _world([person]), QUIET).render(away, 0).truth.target
    assert t.box is None and t.visible_fraction == 0.0
    assert t.position_cam_m[2] < 0


def test_person_at_the_image_edge_gets_a_clipped_box_and_a_partial_visible_fraction():
    person = _standing(1, (0, 0))
    pose = camera_pose([-8, 0, -6], 0, 0, math.radians(49), -0.55)  # person at the left edge
    t = Renderer(CAM, _world([person]), QUIET).render(pose, 0).truth.target
    assert t.box is not None and t.box.x == 0.0
    assert 0.05 < t.visible_fraction < 0.95


def test_looking_up_shows_sky_above_the_horizon_and_ground_below():
    pose = camera_pose([0, 0, -6], 0, 0, 0, math.radians(5))
    img = Renderer(CAM, World(GROUND), QUIET).render(pose, 0).image
    sky = np.array(QUIET.sky_bgr)
    assert np.abs(img[:20].reshape(-1, 3).astype(int) - sky).max() <= 1
    assert np.abs(img[-20:].reshape(-1, 3).astype(int) - sky).max() > 40
    up = Renderer(CAM, World(GROUND), QUIET).render(camera_pose([0, 0, -6], 0, 0, 0, 1.2), 0)
    assert np.abs(up.image.reshape(-1, 3).astype(int) - sky).max() <= 1  # all sky


def test_straight_down_view_is_all_ground_with_no_mirror_image():
    pose = camera_pose([0, 0, -10], 0, 0, 0, -math.pi / 2)
    img = Renderer(CAM, World(GROUND), QUIET).render(pose, 0).image
    centre = GROUND.sample(0.0, 0.0).astype(int)
    assert np.abs(img[120, 160].astype(int) - centre).max() < 25
    assert not np.any(np.all(img == np.array(QUIET.sky_bgr, np.uint8), axis=2))


def test_same_inputs_give_identical_frames_and_another_noise_seed_differs():
    world = _world([Person(1, Appearance(), WalkPath((0, 0), [Leg((20, 0))]))],
                   [Tree((3, 2), seed=3), Wall((4, -2), (4, -6))])
    hashes = []
    for _ in range(2):
        r = Renderer(CAM, world, RenderParams(noise_seed=7))
        hashes.append([_digest(r.render(_behind_pose((t, 0)), t).image) for t in (0.0, 1.0, 2.5)])
    assert hashes[0] == hashes[1]
    assert len(set(hashes[0])) == 3
    # order does not matter: a frame depends on its own inputs only
    r = Renderer(CAM, world, RenderParams(noise_seed=7))
    backwards = [_digest(r.render(_behind_pose((t, 0)), t).image) for t in (2.5, 1.0, 0.0)]
    assert backwards[::-1] == hashes[0]
    other = Renderer(CAM, world, RenderParams(noise_seed=8)).render(_behind_pose(), 0.0).image
    assert _digest(other) != hashes[0][0]


def test_overlapping_the_ground_with_the_primitives_gives_the_same_frames_and_truth():
    world = _world([Person(1, Appearance(), WalkPath((0, 0), [Leg((20, 0))])),
                    _standing(2, (2, 1.5))],
                   [Tree((3, 2), seed=3), Wall((4, -2), (4, -6)), Post((2, -1))])
    poses = [(_behind_pose((t, 0)), t) for t in (0.0, 1.0, 2.5)]
    poses += [(camera_pose([0, 0, -6], 0, 0, 0, math.radians(5)), 0.5),  # ground and sky
              (camera_pose([0, 0, -6], 0, 0, 0, 1.2), 0.5),  # all sky
              (camera_pose([0, 0, -10], 0, 0, 0, -math.pi / 2), 0.5)]  # all ground
    plain = Renderer(CAM, world, RenderParams(noise_seed=7))
    overlapped = Renderer(CAM, world, RenderParams(noise_seed=7, overlap_ground=True))
    for pose, t in poses:
        a = plain.render(pose, t, (0.0, 0.3, 0.1))
        b = overlapped.render(pose, t, (0.0, 0.3, 0.1))
        assert _digest(a.image) == _digest(b.image)
        ta, tb = a.truth.target, b.truth.target
        assert (ta is None) == (tb is None)
        if ta is not None:
            assert ta.box == tb.box and ta.visible_fraction == tb.visible_fraction
    assert overlapped.__dict__.get("_pool") is not None and plain.__dict__.get("_pool") is None


def test_angular_rate_blurs_the_image():
    world = World(GROUND)
    pose = _behind_pose()
    r = Renderer(CAM, world, QUIET)
    sharp = r.render(pose, 0, (0, 0, 0)).image.astype(float)
    blurred = r.render(pose, 0, (0, 6.0, 0)).image.astype(float)  # 6 rad/s pan: ≈ 10 px
    hgrad = lambda im: np.abs(np.diff(im, axis=1)).mean()  # noqa: E731
    vgrad = lambda im: np.abs(np.diff(im, axis=0)).mean()  # noqa: E731
    assert hgrad(blurred) < 0.7 * hgrad(sharp)
    assert vgrad(blurred) > 0.7 * vgrad(sharp)  # horizontal pan blurs horizontally


def test_angular_rate_between_poses_recovers_a_constant_pan():
    a = camera_pose([0, 0, -6], 0, 0, 0.0, -0.5)
    b = camera_pose([0, 0, -6], 0, 0, 0.1, -0.5)
    w = angular_rate_between(a, b, 0.1)
    # yawing about NED down, seen from a camera pitched 0.5 rad down
    np.testing.assert_allclose(np.linalg.norm(w), 1.0, rtol=1e-6)
    assert w[1] > 0.8  # mostly about the camera's y (down) axis


def test_exposure_gain_and_cloud_shadows_change_brightness():
    base = Renderer(CAM, World(GROUND), QUIET).render(_behind_pose(), 5.0).image.mean()
    half = World(GROUND, lighting=Lighting(exposure_keys=((0.0, 1.0), (10.0, 0.5))))
    # at t = 5 s the gain is 0.75, at 10 s 0.5
    m5 = Renderer(CAM, half, QUIET).render(_behind_pose(), 5.0).image.mean()
    m10 = Renderer(CAM, half, QUIET).render(_behind_pose(), 10.0).image.mean()
    assert m5 == pytest.approx(0.75 * base, rel=0.03)
    assert m10 == pytest.approx(0.5 * base, rel=0.03)
    from sim.world import CloudShadows

    cloudy = World(GROUND, lighting=Lighting(clouds=CloudShadows(seed=1, cover=0.5, scale_m=10)))
    a = Renderer(CAM, cloudy, QUIET).render(_behind_pose(), 0.0).image.mean()
    b = Renderer(CAM, cloudy, QUIET).render(_behind_pose(), 6.0).image.mean()
    assert a < base and a != b  # shadows darken and drift


def test_jpeg_option_keeps_shape_and_changes_pixels_a_little():
    pose = _behind_pose()
    raw = Renderer(CAM, World(GROUND), QUIET).render(pose, 0).image
    jpg = Renderer(CAM, World(GROUND), RenderParams(noise_std_dn=0, shadows=False,
                                                    jpeg_quality=50)).render(pose, 0).image
    assert jpg.shape == raw.shape and jpg.dtype == np.uint8
    assert 0 < np.abs(jpg.astype(int) - raw.astype(int)).mean() < 10


def test_truth_gives_target_position_and_velocity_relative_to_the_camera():
    walker = Person(1, Appearance(), WalkPath((0, 0), [Leg((30, 0), 1.4)]))
    pose = _behind_pose()
    fr = Renderer(CAM, _world([walker]), QUIET).render(pose, 5.0, camera_velocity_ned_mps=(1, 0, 0))
    st = walker.state_at(5.0)
    np.testing.assert_allclose(fr.truth.rel_position_ned_m, st.position_ned_m - pose.position_ned_m)
    np.testing.assert_allclose(fr.truth.rel_velocity_ned_mps, [0.4, 0, 0], atol=1e-9)


def test_bad_render_inputs_raise_clear_errors():
    r = Renderer(CAM, World(GROUND), QUIET)
    with pytest.raises(RenderError, match="t_s"):
        r.render(_behind_pose(), float("nan"))
    with pytest.raises(RenderError, match="angular_rate"):
        r.render(_behind_pose(), 0.0, (1.0, 2.0))
    with pytest.raises(TypeError, match="PinholeCamera"):
        Renderer((320, 240), World(GROUND))
    with pytest.raises(RenderError, match="jpeg_quality"):
        RenderParams(jpeg_quality=5)


def test_bad_world_contents_raise_world_errors():
    from sim.world import WorldError

    with pytest.raises(WorldError, match="Tree, Post or Wall"):
        World(GROUND, occluders=("a tree",))
    with pytest.raises(WorldError, match="target id 3"):
        World(GROUND, (_standing(1, (0, 0)),), target_id=3)
    with pytest.raises(WorldError, match="unique"):
        World(GROUND, (_standing(1, (0, 0)), _standing(1, (1, 0))))


def test_tree_shadow_darkens_the_ground_and_a_person_in_it_adds_no_second_shadow():
    """Tree shadows are baked into the texture; a person's shadow is drawn per frame, except
    where it falls in a tree's shadow (no ground is darkened twice)."""
    down = camera_pose([0.0, 0.0, -14.0], 0, 0, 0, -math.pi / 2)
    tree = Tree((0.0, 0.0), trunk_radius_m=0.2, trunk_height_m=2.0, crown_radius_m=2.0)
    params = RenderParams(noise_std_dn=0.0)
    bare = Renderer(CAM, _world([_standing(1, (30.0, 30.0))]), params)  # person far away
    sun = bare._shadow_dir  # ground offset of a shadow per metre of height (north, east)
    tree_shadow = np.array(tree.ne_m) + (2.0 + 0.8 * 2.0) * sun  # centre of the crown's shadow
    in_shade = tuple(tree_shadow - 0.5 * 1.75 * sun)  # feet whose own shadow centre is there
    lit = (in_shade[0], in_shade[1] + 4.0)  # same, 4 m east: out of the tree's shadow

    def ground_px(ne):
        c = down.world_to_cam(np.array([[ne[0], ne[1], 0.0]]))
        return tuple(int(round(v)) for v in CAM.project(c)[0])

    def patch(img, ne):
        u, v = ground_px(ne)
        return img[v - 1 : v + 2, u - 1 : u + 2].astype(float).mean()

    no_tree = Renderer(CAM, _world([_standing(1, (30.0, 30.0))]), params).render(down, 0.0).image
    with_tree = Renderer(CAM, _world([_standing(1, (30.0, 30.0))], [tree]), params).render(down, 0.0).image
    assert patch(with_tree, tree_shadow) < 0.7 * patch(no_tree, tree_shadow)  # baked shadow
    for feet, darkens in ((lit, True), (in_shade, False)):
        shadow_at = tuple(np.array(feet) + 0.5 * 1.75 * sun)
        alone = Renderer(CAM, _world([_standing(1, (30.0, 30.0))], [tree]), params)
        person = Renderer(CAM, _world([_standing(1, feet)], [tree]), params)
        a, b = patch(alone.render(down, 0.0).image, shadow_at), patch(person.render(down, 0.0).image, shadow_at)
        if darkens:
            assert b < 0.75 * a, (a, b)
        else:
            assert abs(b - a) <= 2.0, (a, b)
