"""The crowd (jaxnav.crowd): the social force model against hand-worked cases, no overlap over a
long rollout, the crowd in the sensors (line of sight, LIDAR), the association on scripted
crossings, collisions with people, compile-once, bad crowd settings."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import ExternalDetector, GaussianDetector, camera, crowd, lidar, make_env
from jaxnav.env import _sense_target, associate, observe
from jaxnav.pedestrian import locate
from jaxnav.policies import follower
from jaxnav.reward import Cause
from jaxnav.scenario import Scenario, ScenarioError, read_scenario, save_scenario
from jaxnav.wrappers import AutoReset

# An open 20 x 10 m room, the route straight along y = 5, a wall 1 m above it from x = 3 to 17.
ROOM = Scenario(name="room", size=(20.0, 10.0), walls=((0, 0, 20, 0), (20, 0, 20, 10), (20, 10, 0, 10), (0, 10, 0, 0),
                                                        (3, 6, 17, 6)),
                boxes=(), circles=(), path=((1.0, 5.0), (19.0, 5.0)))
FAR = jnp.array([[1.0, 1.0], [1.0, 2.0]])  # the followed person and the robot, out of the way


def _people(env, xy, s, direction, lane, speed):
    n = len(xy)
    return crowd.Crowd(jnp.asarray(xy, jnp.float32), jnp.zeros((n, 2)), jnp.asarray(s, jnp.float32),
                       jnp.asarray(direction, jnp.float32), jnp.asarray(lane, jnp.float32),
                       jnp.asarray(speed, jnp.float32), jnp.zeros(n))


def _walk(env, people, steps):
    step = jax.jit(lambda c: crowd.step(env.params.world, c, env.params, FAR))
    out = [people]
    for _ in range(steps):
        out.append(step(out[-1]))
    return out


def test_two_people_walking_head_on_pass_each_other_without_overlap():
    env = make_env(ROOM)
    # Face to face on nearly the same lane (5 cm apart: an exact mirror image never breaks).
    path = _walk(env, _people(env, [[5.0, 5.02], [13.0, 4.98]], [4.0, 12.0], [1, -1], [0.02, -0.02], [1.0, 1.0]), 150)
    xy = np.stack([np.asarray(c.xy) for c in path])  # (T, 2, 2)
    gap = np.linalg.norm(xy[:, 0] - xy[:, 1], axis=-1)
    assert gap.min() >= 0.5 - 1e-4  # two bodies of 0.25 m never overlap
    assert xy[-1, 0, 0] > 13.0 and xy[-1, 1, 0] < 5.0  # each walked past the other's start
    level = int(np.argmax(xy[:, 0, 0] > xy[:, 1, 0]))  # the step at which they are side by side
    assert abs(xy[level, 0, 1] - xy[level, 1, 1]) > 0.45  # each stepped aside to pass


def test_one_walking_at_a_wall_slides_along_it_without_going_through():
    env = make_env(ROOM)
    # Its lane (1.5 m left of the route) lies beyond the wall at y = 6: it steers into the wall.
    path = _walk(env, _people(env, [[5.0, 5.5]], [4.0], [1], [1.5], [1.0]), 100)
    xy = np.stack([np.asarray(c.xy[0]) for c in path])
    assert xy[:, 1].max() <= 6.0 - 0.25 + 1e-3  # the body stays on its side of the wall
    assert xy[-1, 0] - xy[0, 0] > 4.0  # and walks on along it, 10 s later more than 4 m on


def test_no_two_people_overlap_over_a_long_random_rollout():
    env = make_env("paper", crowd=16)
    batch = AutoReset(env, 4)
    params = env.params

    def one(b, _):
        b = batch.step(b, jax.vmap(follower)(b.state.obs))
        c, sim = b.state.pipeline_state.crowd, b.state.pipeline_state
        d = jnp.linalg.norm(c.xy[:, :, None] - c.xy[:, None], axis=-1) + 9 * jnp.eye(16)
        to_ped = jnp.linalg.norm(c.xy - sim.ped_xy[:, None], axis=-1)
        to_robot = jnp.linalg.norm(c.xy - sim.pose[:, None, :2], axis=-1)
        radius = params.others.crowd_radius
        wall = jax.vmap(lambda xy: crowd._nearest_obstacle(params.world, xy[:, 0], xy[:, 1], radius)[0])(c.xy)
        return b, (d.min(), to_ped.min(), to_robot.min(), wall.min())

    b = jax.jit(batch.reset)(jax.random.key(3))
    _, (people, ped, robot, wall) = jax.jit(lambda b: jax.lax.scan(one, b, None, length=1000))(b)
    assert float(people.min()) >= 2 * params.others.crowd_radius - 0.01  # within 1 cm over 4000 crowd-steps
    assert float(ped.min()) >= params.others.crowd_radius + params.person.ped_radius - 0.01
    assert float(robot.min()) >= params.others.crowd_radius + params.robot.robot_radius - 0.01
    assert float(wall.min()) >= -0.01


def test_a_person_between_the_robot_and_the_target_hides_it_and_the_lidar_sees_them():
    env = make_env("paper", crowd=1, lidar_noise=0.0)
    state = jax.jit(env.reset)(jax.random.key(0))
    sim = state.pipeline_state
    ped = locate(env.params.world, sim.ped_s, sim.ped_v, env.params.person.ped_stride)
    between = 0.5 * (sim.pose[:2] + ped.xy)
    people = sim.crowd._replace(xy=between[None])
    _, seen, _ = _sense_target(env.params, sim.pose, sim.vel, ped, None)
    local, hidden, _ = _sense_target(env.params, sim.pose, sim.vel, ped, people)
    assert bool(seen.visible) and not bool(hidden.visible)
    near = lidar.nearest(local, env.params.lidar.lidar_fov)
    gap = float(jnp.linalg.norm(between - sim.pose[:2])) - env.params.others.crowd_radius
    assert float(near.distance) == pytest.approx(gap, abs=1e-4)  # the closest return is the person's body
    aside = sim.crowd._replace(xy=(between + 3.0 * jnp.array([jnp.cos(sim.pose[2] + 1.5), jnp.sin(sim.pose[2] + 1.5)]))[None])
    assert bool(_sense_target(env.params, sim.pose, sim.vel, ped, aside)[1].visible)  # off the line: seen again


def test_step_with_a_crowd_compiles_once():
    env = make_env("paper", crowd=4)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, action):
        return env.step(state, action)

    state = jax.jit(env.reset)(jax.random.key(1))
    for a in ([0.5, 0.0], [1.0, -1.0], [0.0, 0.3]):
        state = step(state, jnp.array(a))
    chex.clear_trace_counter()
    assert bool(jnp.all(jnp.isfinite(state.pipeline_state.crowd.xy)))


@pytest.mark.parametrize("overrides, match", [
    (dict(crowd=-1), r"crowd: expected an integer in \[0, 64\]"),
    (dict(crowd=65), r"crowd: expected an integer in \[0, 64\]"),
    (dict(crowd=True), "crowd: expected an integer"),
    (dict(crowd_speed_range=(0.0, 1.0)), r"crowd_speed_range: expected speeds in \(0, 3\]"),
    (dict(sf_tau=0.0), "sf_tau: expected a positive number"),
    (dict(sf_behind=2.0), r"sf_behind: expected a number in \[0, 1\]"),
    (dict(crowd=2, detector=ExternalDetector()), r"detector: with a crowd, expected ExternalDetector\(boxes=M\)"),
    (dict(crowd=2, assoc_gate_px=-1.0), "assoc_gate_px: expected a number >= 0"),
    (dict(crowd=2, assoc_gate_sigmas=-1.0), "assoc_gate_sigmas: expected a number >= 0"),
])
def test_bad_crowd_settings_name_the_field(overrides, match):
    with pytest.raises(ValueError, match=match):
        make_env("paper", **overrides)


def test_a_crowd_the_route_cannot_hold_is_named_in_the_file_and_as_an_override(tmp_path):
    import dataclasses
    import json

    path = tmp_path / "room.json"
    save_scenario(dataclasses.replace(ROOM, crowd=4), path)
    assert make_env(str(path)).config.crowd == 4  # the file's crowd, unless overridden
    assert make_env(str(path), crowd=0).config.crowd == 0
    data = json.loads(path.read_text())
    for value, match in ((30, r"field 'crowd': 30 other pedestrians do not fit the 18.0 m route of 'room' \(at most 18"),
                         (-1, "field 'crowd': expected a number of other pedestrians"),
                         (2.5, "field 'crowd': expected a number of other pedestrians")):
        path.write_text(json.dumps({**data, "crowd": value}))
        with pytest.raises(ScenarioError, match=match):
            read_scenario(path)
    with pytest.raises(ScenarioError, match="field 'crowd': 19 other pedestrians do not fit the 18.0 m route"):
        make_env(ROOM, crowd=19)


OPEN = Scenario(name="open", size=(20.0, 10.0), walls=ROOM.walls[:4], boxes=(), circles=(), path=ROOM.path)


def _crossing(ahead_m: float) -> np.ndarray:
    """Whom the robot's box is on, step by step, while another walks across its view `ahead_m`
    in front of it at 1 m/s; the followed person stands 2.5 m ahead. Ideal detector, no noise."""
    env = make_env(OPEN, crowd=1, detector=GaussianDetector(p_detect=1.0, sigma_px=0.0), lidar_noise=0.0,
                   depth_noise_2m=0.0)
    params, config = env.params, env.config
    pose, vel = jnp.array([4.0, 5.0, 0.0]), jnp.zeros(2)
    ped = locate(params.world, jnp.asarray(5.5), jnp.asarray(0.0), params.person.ped_stride)  # at (6.5, 5)
    sense = jax.jit(lambda held, unassociated, other: observe(params, config, pose, vel, ped, held, (),
                                                              jax.random.key(0), other, unassociated))
    held, unassociated, on = None, jnp.zeros((), jnp.int32), []
    for y in np.arange(2.0, 8.0, 0.1):
        other = _people(env, [[4.0 + ahead_m, y]], [0.0], [1], [0.0], [1.0])._replace(velocity=jnp.array([[0.0, 1.0]]))
        sensed = sense(held, unassociated, other) if held is not None else jax.jit(
            lambda o: observe(params, config, pose, vel, ped, None, (), jax.random.key(0), o))(other)
        held = jnp.stack([sensed.x_box, sensed.d_ped])
        unassociated = jnp.where(sensed.detected, 0, unassociated + 1)
        on.append(int(sensed.box_on))
    return np.array(on)


def test_the_association_keeps_the_target_through_a_crossing_behind_it():
    on = _crossing(4.0)  # 1.5 m behind the followed person: its box crosses the target's
    assert (on == 0).all()


def test_the_association_switches_to_someone_crossing_in_front_and_comes_back_later():
    on = _crossing(1.5)  # between the robot and the followed person: it hides them
    first = int(np.argmax(on == 1))
    assert on[first] == 1 and (on[:first] == 0).all()  # the box jumps to the one in front
    back = first + int(np.argmax(on[first:] != 1))
    assert back - first >= 8  # and stays on them after they have passed (0.8 s and more)
    assert on[-1] == 0  # once they leave the image the gate opens and the box is the target's again


def test_with_the_track_the_gate_is_spreads_of_its_predicted_column():
    params = make_env("paper", crowd=2).params
    sigmas = params.others.assoc_gate_sigmas
    candidates = lambda *x: (jnp.ones(len(x), bool), jnp.asarray(x, jnp.float32), jnp.arange(len(x)))  # noqa: E731
    for spread in (3.0, 9.0):
        inside, outside = 173.0 + 0.99 * sigmas * spread, 173.0 - 1.01 * sigmas * spread
        taken, x, on = associate(params, 173.0, 0, *candidates(outside, inside), spread)
        assert bool(taken) and float(x) == pytest.approx(inside) and int(on) == 1
        assert not bool(associate(params, 173.0, 0, *candidates(outside), spread)[0])
    # 0 spreads: the growing gate of the boxes alone (50 px, 25 px more per step without a box).
    no_sigmas = params.replace(others=params.others.replace(assoc_gate_sigmas=0.0))
    assert bool(associate(no_sigmas, 173.0, 0, *candidates(222.0), 1.0)[0])
    assert not bool(associate(no_sigmas, 173.0, 0, *candidates(224.0), 1.0)[0])
    assert bool(associate(no_sigmas, 173.0, 1, *candidates(247.0), 1.0)[0])


def test_walking_into_a_person_is_a_person_collision():
    env = make_env(OPEN, crowd=1, lidar_noise=0.0)
    state = jax.jit(env.reset)(jax.random.key(0))
    sim = state.pipeline_state
    front = sim.pose[:2] + 0.65 * jnp.array([jnp.cos(sim.pose[2]), jnp.sin(sim.pose[2])])
    state = state.replace(pipeline_state=sim.replace(crowd=sim.crowd._replace(xy=front[None], speed=jnp.zeros(1))))
    after = jax.jit(env.step)(state, jnp.array([1.0, 0.0]))
    assert int(after.pipeline_state.cause) == Cause.PERSON_COLLISION
    assert float(after.reward) == env.params.task.r_fail


def test_the_crowd_as_the_camera_sees_it_matches_one_person_at_a_time():
    env = make_env("paper", crowd=8)
    params = env.params
    state = jax.jit(env.reset)(jax.random.key(5))
    sim = state.pipeline_state
    ped = locate(params.world, sim.ped_s, sim.ped_v, params.person.ped_stride)
    key = jax.random.key(1)
    heading = jnp.array([jnp.cos(sim.pose[2]), jnp.sin(sim.pose[2])])
    sense = jax.jit(lambda people: _sense_target(params, sim.pose, sim.vel, ped, people)[0])
    observe_crowd = jax.jit(lambda local, v: camera.observe_crowd(params, local, 8, sim.vel, v))
    observe_target = jax.jit(lambda local, v: camera.observe_target(params, local, sim.vel, v))
    for k in range(4):  # people scattered in front of the robot, so that they hide each other
        key, key_xy, key_v = jax.random.split(key, 3)
        spread = jax.random.uniform(key_xy, (8, 2), minval=jnp.array([0.5, -1.5]), maxval=jnp.array([5.0, 1.5]))
        xy = sim.pose[:2] + spread[:, :1] * heading + spread[:, 1:] * jnp.array([-heading[1], heading[0]])
        local = sense(sim.crowd._replace(xy=xy, velocity=jax.random.normal(key_v, (8, 2))))
        v = jax.random.normal(key_v, (8, 2))
        views = observe_crowd(local, v)
        first = local.cx.shape[0] - 9
        for i in range(8):  # the reference: other i swapped into the pedestrian's place
            swap = lambda a: a.at[first + i].set(a[-1]).at[-1].set(a[first + i])  # noqa: E731
            one = observe_target(local._replace(cx=swap(local.cx), cy=swap(local.cy), cr=swap(local.cr)), v[i])
            for name, a, b in zip(one._fields, one, views):
                np.testing.assert_allclose(np.asarray(b[i]), np.asarray(a), rtol=1e-5, atol=1e-4, err_msg=name)
        assert 0 < int(views.visible.sum()) < 8  # some hide others


def test_a_scenario_says_where_the_first_others_start_and_which_way_they_walk():
    import dataclasses

    scenario = dataclasses.replace(OPEN, crowd=2, crowd_starts=((16.5, 5.3, -1.0), (18.0, 4.6, 1.0)))
    reset = jax.jit(make_env(scenario).reset)
    third = jax.jit(make_env(scenario, crowd=3).reset)(jax.random.key(0)).pipeline_state.crowd  # one more, at random
    assert third.xy.shape == (3, 2) and float(jnp.min(jnp.linalg.norm(third.xy[2] - third.xy[:2], axis=-1))) >= 0.5
    for seed in range(3):
        people = reset(jax.random.key(seed)).pipeline_state.crowd
        np.testing.assert_allclose(np.asarray(people.xy[:2]), [[16.5, 5.3], [18.0, 4.6]], atol=1e-5)
        np.testing.assert_allclose(np.asarray(people.direction[:2]), [-1.0, 1.0])
        np.testing.assert_allclose(np.asarray(people.lane[:2]), [0.3, -0.4], atol=1e-4)  # beside the route y = 5
        np.testing.assert_allclose(np.asarray(people.s[:2]), [15.5, 17.0], atol=0.05)
    from jaxnav.world import build_world, stack_worlds

    pool = stack_worlds([build_world(scenario, 6.0), build_world(OPEN, 6.0)])  # the second map: at random
    assert pool.crowd_starts.shape == (2, 2, 5) and not np.asarray(pool.crowd_starts[1]).any()


@pytest.mark.parametrize("starts, crowd, match", [
    ([[9.0, 8.0, 1]], 2, r"field 'crowd_starts\[0\]': \(9, 8\) is inside an obstacle"),
    ([[4.0, 4.0, 1], [10.0, 5.9, 1]], 2, r"field 'crowd_starts\[1\]': \(10, 5.9\) is 0.10 m from a wall or obstacle"),
    ([[4.0, 4.0, 0.5]], 2, r"field 'crowd_starts\[0\]': \(4, 4\): expected a direction of 1 .* or -1"),
    ([[25.0, 4.0, 1]], 2, r"field 'crowd_starts\[0\]': \(25, 4\) is outside the 20 x 10 m map"),
    ([[4.0, 4.0, 1], [5.0, 4.0, 1]], 1, r"field 'crowd_starts': 2 starts for a crowd of 1"),
])
def test_a_bad_crowd_start_names_the_field(tmp_path, starts, crowd, match):
    import dataclasses
    import json

    path = tmp_path / "room.json"
    save_scenario(dataclasses.replace(ROOM, boxes=((8.0, 7.0, 10.0, 9.0),)), path)
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "crowd": crowd, "crowd_starts": starts}))
    with pytest.raises(ScenarioError, match=match):
        read_scenario(str(path))


def test_a_mixture_of_crowd_sizes_draws_each_count_and_hides_those_absent():
    """crowd=4, crowd_min=1: each episode draws 1 to 4 others (all four counts over 256 starts);
    those absent stand still off the map, are never boxed nor hit, and leave person_gap to those
    present."""
    from jaxnav.env import person_gap

    env = make_env("procedural:2", crowd=4, crowd_min=1, detector=GaussianDetector())
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(4), 256))
    present = np.asarray(state.pipeline_state.crowd.present)
    assert np.array_equal(present, np.sort(present, axis=1)[:, ::-1])  # the first `count` walk
    assert set(present.sum(1)) == {1, 2, 3, 4}

    def body(st, _):
        st = jax.vmap(env.step)(st, jax.vmap(follower)(st.obs))
        gap = jax.vmap(lambda s: person_gap(env.params, s))(st.pipeline_state)
        return st, (st.pipeline_state.crowd.xy, st.pipeline_state.pose, st.pipeline_state.box_on, gap)

    _, out = jax.jit(lambda s: jax.lax.scan(body, s, None, 60))(state)
    xy, pose, box_on, gap = (np.asarray(x) for x in out)
    parked = np.asarray(state.pipeline_state.crowd.xy)[~present]
    assert np.all(parked < -crowd.PARK_M + 1) and np.all(xy[:, ~present] == parked)
    on = box_on > 0  # boxed someone else: always one who walks
    assert on.any() and present[np.broadcast_to(np.arange(256), box_on.shape)[on], box_on[on] - 1].all()
    d = np.linalg.norm(xy - pose[:, :, None, :2], axis=-1) + np.where(present, 0.0, np.inf)[None]
    radii = env.params.others.crowd_radius + env.params.robot.robot_radius
    np.testing.assert_allclose(gap, d.min(-1) - radii, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("crowd_min, match", [(5, r"crowd_min: expected None or an integer in \[0, crowd = 4\]"),
                                              (-1, "crowd_min: expected None"), (True, "crowd_min: expected None")])
def test_a_bad_crowd_mixture_names_the_field(crowd_min, match):
    with pytest.raises(ValueError, match=match):
        make_env("paper", crowd=4, crowd_min=crowd_min)


def test_with_config_is_make_envs_env_on_the_same_maps():
    """`jaxnav.env.with_config` changes the crowd or the observation without building the maps
    again: the same config and parameters as `make_env` with those fields, the same checks."""
    from jaxnav.env import with_config

    base = make_env("procedural:0-3", track=True, sectors=8)
    other = with_config(base, crowd=4, crowd_min=1, stack=2)
    fresh = make_env("procedural:0-3", crowd=4, crowd_min=1, track=True, sectors=8, stack=2)
    assert other.config == fresh.config and other.params.world is base.params.world
    for a, b in zip(jax.tree.leaves(other.params), jax.tree.leaves(fresh.params), strict=True):
        np.testing.assert_array_equal(a, b)
    room = make_env(ROOM)
    with pytest.raises(ScenarioError, match="30 other pedestrians do not fit the 18.0 m route of 'room'"):
        with_config(room, crowd=30)
    with pytest.raises(ValueError, match=r"detector: with a crowd, expected ExternalDetector\(boxes=M\)"):
        with_config(make_env(ROOM, detector=ExternalDetector()), crowd=2)
    with pytest.raises(TypeError, match="with_config: unknown EnvConfig field 'lidar_noise'"):
        with_config(room, lidar_noise=0.0)
