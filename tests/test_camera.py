import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import camera, lidar
from jaxnav.scenario import Scenario
from jaxnav.world import build_world

ROOM = ((0, 0, 30, 0), (30, 0, 30, 30), (30, 30, 0, 30), (0, 30, 0, 0))


def _target(params, ped_xy, walls=(), circles=(), pose=(10.0, 10.0, 0.0), vel=(0.0, 0.0), ped_vel=(0.0, 0.0)):
    scenario = Scenario("room", (30.0, 30.0), ROOM + tuple(walls), (), tuple(circles), ((1.0, 1.0), (2.0, 1.0)))
    world = build_world(scenario, sensor_radius=100.0)
    local = lidar.local_obstacles(world, jnp.array(pose), jnp.array(ped_xy), params.person.ped_radius)
    return camera.observe_target(params, local, jnp.array(vel), jnp.array(ped_vel))


@pytest.fixture(scope="module")
def params():
    return jaxnav.make_env().params


def test_pedestrian_straight_ahead_is_at_the_principal_point(params):
    t = _target(params, (12.0, 10.0))
    assert bool(t.visible)
    assert abs(float(t.x_box) - 173.0) < 1e-4
    u0, v0, u1, v1 = np.asarray(t.box)
    half_width_px = 293.0 * 0.25 / 2.0
    np.testing.assert_allclose([u0, u1], [173 - half_width_px, 173 + half_width_px], atol=1e-3)
    assert v0 == 0.0 and abs(v1 - (130 + 293 * 0.8 / 2.0)) < 1e-3  # head cut at 2 m, feet in view
    assert abs(float(t.depth) - 1.75) < 1e-5  # the body's front surface
    assert abs(float(t.range) - 2.0) < 1e-6


def test_box_column_follows_the_pinhole_model(params):
    t = _target(params, (13.0, 10.5))  # 3 m ahead, 0.5 m to the left
    assert abs(float(t.x_box) - (173.0 - 293.0 * 0.5 / 3.0)) < 1e-3


@pytest.mark.parametrize("ped", [(12.0, 10.0 + 2.0 * math.tan(math.radians(40))), (8.0, 10.0), (10.0, 12.0)])
def test_outside_the_field_of_view_is_not_visible(params, ped):
    assert not bool(_target(params, ped).visible)


def test_behind_a_wall_or_a_pillar_is_not_visible(params):
    assert not bool(_target(params, (13.0, 10.0), walls=[(11.5, 9.0, 11.5, 11.0)]).visible)
    assert not bool(_target(params, (13.0, 10.0), circles=[(11.5, 10.0, 0.3)]).visible)
    assert bool(_target(params, (13.0, 10.0), walls=[(11.5, 11.0, 11.5, 12.0)]).visible)


def test_image_speed_of_lateral_walk_and_of_turning(params):
    walking = _target(params, (12.0, 10.0), ped_vel=(0.0, 0.7))
    assert abs(float(walking.image_speed) - (-293.0 * 0.7 / 2.0)) < 1e-3
    turning = _target(params, (12.0, 10.0), vel=(0.0, 0.5))
    assert abs(float(turning.image_speed) - 293.0 * 0.5) < 1e-3


def test_homography_maps_davis_pixels_onto_the_same_rays(params):
    h = np.asarray(camera.homography(params))
    for u, v in [(173.0, 130.0), (0.0, 0.0), (346.0, 260.0), (90.0, 200.0)]:
        q = h @ [u, v, 1.0]
        xr, yr = q[:2] / q[2]
        assert abs((xr - 320.0) / 385.0 - (u - 173.0) / 293.0) < 1e-6
        assert abs((yr - 240.0) / 385.0 - (v - 130.0) / 293.0) < 1e-6


def test_a_depth_read_beside_the_body_reads_the_wall_behind(params):
    scenario = Scenario("room", (30.0, 30.0), ROOM + ((14.0, 0.0, 14.0, 30.0),), (), (), ((1.0, 1.0), (2.0, 1.0)))
    world = build_world(scenario, sensor_radius=100.0)
    local = lidar.local_obstacles(world, jnp.array([10.0, 10.0, 0.0]), jnp.array([12.0, 10.0]), params.person.ped_radius)
    on_body, inside = camera.read_depth(params, local, 173.0, 130.0)
    assert bool(inside) and abs(float(on_body) - 1.75) < 1e-5
    # column 60: the ray (1, 113 / 293) passes 0.77 m left of the body's centre and meets the
    # wall 4 m ahead; the depth camera reports z-depth, so 4.0 whatever the ray's slant
    beside, _ = camera.read_depth(params, local, 60.0, 130.0)
    assert abs(float(beside) - 4.0) < 1e-4
    nothing = lidar.local_obstacles(world, jnp.array([10.0, 10.0, math.pi]), jnp.array([12.0, 10.0]), 0.25)
    far, _ = camera.read_depth(params, nothing, 173.0, 130.0)  # 10 m to the wall behind: out of range
    assert float(far) == params.camera.rs_range_max


def test_behind_is_the_distance_from_the_person_to_the_background_on_the_cameras_ray(params):
    # Robot at (10, 10) facing +x, person at (12, 11): the ray through the person's centre goes on
    # to the wall x = 14 at (14, 12), sqrt(5) m beyond the person; a pillar nearer on that ray
    # counts instead; one beside the ray or in front of the person does not.
    wall = ((14.0, 0.0, 14.0, 30.0),)
    assert abs(float(_target(params, (12.0, 11.0), walls=wall).behind) - math.sqrt(5.0)) < 1e-4
    on_ray = _target(params, (12.0, 11.0), walls=wall, circles=[(13.0, 11.5, 0.2)])
    assert abs(float(on_ray.behind) - (math.sqrt(1.25) - 0.2)) < 1e-4
    aside = _target(params, (12.0, 11.0), walls=wall, circles=[(13.0, 10.5, 0.2), (11.0, 10.5, 0.1)])
    assert abs(float(aside.behind) - math.sqrt(5.0)) < 1e-4
    # Nothing within the depth camera's range: as far as rs_range_max from the camera.
    assert abs(float(_target(params, (12.0, 10.0)).behind) - (params.camera.rs_range_max - 2.0)) < 1e-4


def test_both_cameras_share_one_intrinsics_type_and_bad_ones_are_named():
    from jaxnav.camera import DAVIS346, REALSENSE, Intrinsics

    params = jaxnav.make_env(realsense=REALSENSE.replace(fx=400.0)).params
    assert isinstance(params.camera.davis, Intrinsics) and params.camera.davis == DAVIS346
    # K_rs K_davis^-1 maps the DAVIS principal point to the RealSense one, and scales by the focal ratio.
    h = np.asarray(camera.homography(params))
    np.testing.assert_allclose(h @ [173.0, 130.0, 1.0], [320.0, 240.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(h[0, 0], 400.0 / 293.0, rtol=1e-6)
    with pytest.raises(ValueError, match=r"davis.fx: expected a positive number \[px\], got -1.0"):
        jaxnav.make_env(davis=DAVIS346.replace(fx=-1.0))
    with pytest.raises(ValueError, match="realsense: expected jaxnav.camera.Intrinsics, got 385.0"):
        jaxnav.make_env(realsense=385.0)

