"""The parameter groups of `jaxnav.Params`: each checks its own fields and names the field; every
field has one name, which `make_env` takes flat, and a group can be passed whole."""

import dataclasses

import pytest

import jaxnav
from jaxnav import camera, crowd, lidar, pedestrian, reward, robot, start
from jaxnav.env import FIELD_GROUP, GROUPS


@pytest.mark.parametrize("group, field, value, match", [
    (robot.RobotParams, "dt", 0.0, r"^dt: expected a positive number, got 0.0$"),
    (robot.RobotParams, "v_min", 2.0, r"^v_max: expected a number >= v_min \(2.0\), got 1.0$"),
    (robot.RobotParams, "w_max", True, r"^w_max: expected a finite number, got True$"),
    (pedestrian.PersonParams, "ped_speed", 5.0, r"^ped_speed: expected a walking speed in \[0, 3\] m/s, got 5.0$"),
    (pedestrian.PersonParams, "ped_pause_s", (2.0, 1.0), r"^ped_pause_s: expected a \(low, high\) pair of numbers"),
    (pedestrian.PersonParams, "ped_swing", 1.5, r"^ped_swing: expected a number in \[0, 1\], got 1.5$"),
    (camera.CameraParams, "min_visible", -0.1, r"^min_visible: expected a number in \[0, 1\]"),
    (camera.CameraParams, "davis", 3, r"^davis: expected jaxnav.camera.Intrinsics, got 3$"),
    (camera.CameraParams, "realsense", camera.REALSENSE.replace(fx=0.0), r"^realsense.fx: expected a positive number"),
    (lidar.LidarParams, "lidar_range_max", 0.01, r"^lidar_range_max: expected more than lidar_range_min, got 0.01$"),
    (lidar.LidarParams, "lidar_fov", 7.0, r"^lidar_fov: expected at most 2 pi rad, got 7.0$"),
    (reward.TaskParams, "d_ped_max", 0.5, r"^d_ped_max: expected more than d_ped_min, got 0.5$"),
    (reward.TaskParams, "k_x", float("nan"), r"^k_x: expected a finite number, got nan$"),
    (start.StartParams, "start_fraction", (0.5, 2.0), r"^start_fraction: expected fractions within \[0, 1\]"),
    (start.StartParams, "start_heading", (-4.0, 0.0), r"^start_heading: expected angles within \[-pi, pi\] rad"),
    (crowd.CrowdParams, "sf_behind", 2.0, r"^sf_behind: expected a number in \[0, 1\], got 2.0$"),
    (crowd.CrowdParams, "crowd_speed_range", (0.0, 1.0), r"^crowd_speed_range: expected speeds in \(0, 3\] m/s"),
])
def test_each_group_checks_its_own_fields_and_names_the_field(group, field, value, match):
    group().check()  # the defaults pass
    with pytest.raises(ValueError, match=match):
        group(**{field: value}).check()


def test_every_field_has_one_name_across_the_groups():
    names = [f.name for g in GROUPS.values() for f in dataclasses.fields(g)]
    assert len(names) == len(set(names)) == len(FIELD_GROUP)
    assert set(GROUPS) == {"robot", "person", "camera", "lidar", "task", "start", "others", "tracking"}


def test_a_field_by_its_name_finds_its_group_and_a_group_passes_whole():
    env = jaxnav.make_env("paper", lidar_noise=0.0, v_max=0.8)
    assert env.params.lidar.lidar_noise == 0.0 and env.params.robot.v_max == 0.8
    assert env.params.lidar.lidar_fov == lidar.LidarParams().lidar_fov
    whole = jaxnav.make_env("paper", lidar=lidar.LidarParams(lidar_noise=0.02, lidar_range_max=4.0), lidar_range_min=0.1)
    assert whole.params.lidar == lidar.LidarParams(lidar_noise=0.02, lidar_range_max=4.0, lidar_range_min=0.1)
    scenario = jaxnav.load_scenario("paper")
    assert jaxnav.make_env("paper").params.person.ped_speed == scenario.speed  # the scenario's speed fills the group
    assert jaxnav.make_env("paper", person=pedestrian.PersonParams(ped_speed=0.5)).params.person.ped_speed == 0.5
    assert jaxnav.make_env("paper").params.start.start_distance == tuple(scenario.start.distance)


def test_a_group_of_the_wrong_kind_or_out_of_range_is_named_before_any_work():
    with pytest.raises(ValueError, match=r"^lidar: expected a jaxnav.lidar.LidarParams, got 3$"):
        jaxnav.make_env("paper", lidar=3)
    with pytest.raises(ValueError, match=r"^v_max: expected a positive number, got -1.0$"):
        jaxnav.make_env("paper", robot=robot.RobotParams(v_max=-1.0))
    with pytest.raises(ValueError, match=r"^sf_tau: expected a positive number, got 0$"):
        jaxnav.make_env("paper", sf_tau=0)
    with pytest.raises(TypeError, match=r"make_env: unknown parameter 'lidar_nois'"):
        jaxnav.make_env("paper", lidar_nois=0.0)
