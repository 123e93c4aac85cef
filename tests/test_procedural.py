"""Procedural maps, route validation, walking profiles and pools of maps under one jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import lidar, pedestrian
from jaxnav.env import make_env
from jaxnav.procedural import LAYOUTS, MARGIN, generate
from jaxnav.maps import load_scenario
from jaxnav.scenario import ROBOT_RADIUS, ScenarioError, clearance, paper_scenario, scenario_from_dict, smooth_path
from jaxnav.world import build_world, pick, stack_worlds
from jaxnav.wrappers import OneEpisode


def test_generated_maps_are_valid_and_keep_clear_of_obstacles():
    for seed in range(40):
        layout = LAYOUTS[seed % 3] if seed % 2 else None  # each layout, and drawn ones
        s = generate(seed, layout)
        scenario_from_dict(s.to_json())  # passes the scenario validation, route included
        xy, _, ds = smooth_path(np.asarray(s.path), s.corner_radius, 0.05)
        assert clearance(s, xy).min() >= ROBOT_RADIUS + MARGIN - 1e-6
        assert ds * (len(xy) - 1) >= 25.0
        if layout:
            assert len(s.walls) == (6 if layout == "two rooms" else 4)  # a doorway's wall is two segments
    assert generate(1) != generate(2)
    assert load_scenario("procedural:3") == generate(3)


def test_a_seed_gives_the_same_map_in_a_fresh_process():
    """No hidden state (a global random generator, a cache): another interpreter draws the same map."""
    import json
    import subprocess
    import sys

    code = "import json; from jaxnav.procedural import generate; print(json.dumps(generate(7).to_json()))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    generate(8)  # this process has drawn others first
    assert json.loads(run.stdout) == generate(7).to_json()


def test_parameters_that_cannot_give_a_map_fail_with_a_clear_error():
    with pytest.raises(ScenarioError, match=r"procedural:0: no valid map in 5 draws .* most: too close to a wall"):
        generate(0, clearance_m=10.0, attempts=5)
    with pytest.raises(ScenarioError, match="layout: expected one of"):
        generate(0, layout="maze")
    with pytest.raises(ScenarioError, match="procedural:SEED with a non-negative integer seed"):
        load_scenario("procedural:x")


@pytest.mark.parametrize("path, match", [
    ([[2, 2], [2, 2]], r"field 'path\[1\]': waypoint \(2, 2\) repeats path\[0\]"),
    ([[100, 100], [200, 200]], r"field 'path\[0\]': waypoint \(100, 100\) is outside the 21 x 12 m map"),
    ([[1.5, 6], [20, 6]], r"field 'path\[0\]': the route from waypoint 0 \(1.5, 6\) to 1 passes through an obstacle"),
    ([[2, 2], [2, 3]], r"field 'path': the route is 1.00 m long, not longer than the start distance 2.5 m"),
    ([[0.45, 1.0], [0.45, 4.5]], r"field 'path\[0\]': the robot may start at .* it needs 0.60 m"),
])
def test_the_route_is_checked_against_the_map(path, match):
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict({**paper_scenario().to_json(), "path": path})


def test_walking_profiles_are_reproducible_and_within_bounds():
    key = jax.random.key(0)
    keys = jax.random.split(key, 64)
    walks = jax.vmap(lambda k: pedestrian.sample_walk(k, (0.3, 1.4), 0.3, 0.5, (1.0, 4.0), 120.0))(keys)
    alone = pedestrian.sample_walk(keys[5], (0.3, 1.4), 0.3, 0.5, (1.0, 4.0), 120.0)  # one key, unbatched
    for got, want in zip(jax.tree.leaves(jax.tree.map(lambda x: x[5], walks)), jax.tree.leaves(alone)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-6)
    t = jnp.arange(0.0, 120.0, 0.1)
    v = np.asarray(jax.vmap(lambda w: jax.vmap(lambda s: pedestrian.walk_speed(w, s))(t))(walks))
    assert np.all((walks.base >= 0.3) & (walks.base <= 1.4))
    assert v.min() >= 0.0 and v.max() <= 1.4 * 1.3 + 1e-6
    capped = jax.vmap(lambda k: pedestrian.sample_walk(k, (0.3, 1.4), 0.3, 0.5, (1.0, 4.0), 120.0, 0.9))(keys)
    v_capped = np.asarray(jax.vmap(lambda w: jax.vmap(lambda s: pedestrian.walk_speed(w, s))(t))(capped))
    assert v_capped.max() <= 0.9 + 1e-6 and v_capped.max() > 0.85  # the cap binds, and is reached
    slow = np.asarray(walks.base) * (1 + np.asarray(walks.swing)) <= 0.9  # walks under the cap are unchanged
    np.testing.assert_allclose(v_capped[slow], v[slow], rtol=1e-6)
    assert (v == 0).any(axis=1).mean() > 0.5  # most episodes pause at least once
    # Each used pause stops the walk for its whole length: zero speed from pause_at to its end.
    i, j = np.argwhere(np.asarray(walks.pause_at) < 100.0)[0]
    start, length = float(walks.pause_at[i, j]), float(walks.pause_len[i, j])
    inside = (np.asarray(t) >= start) & (np.asarray(t) <= start + length)
    assert np.all(v[i][inside] == 0.0)
    const = pedestrian.constant_walk(0.7)
    np.testing.assert_allclose(jax.vmap(lambda s: pedestrian.walk_speed(const, s))(t), 0.7, rtol=1e-6)


def test_the_paper_env_keeps_its_constant_walk():
    env = make_env("paper")
    state = jax.jit(env.reset)(jax.random.key(0))
    after = jax.jit(env.step)(state, jnp.zeros(2))
    assert float(after.pipeline_state.ped_s - state.pipeline_state.ped_s) == pytest.approx(0.07, abs=1e-6)


def test_a_pool_of_maps_steps_under_one_jit_with_each_lidar_on_its_own_map():
    seeds = range(4)
    env = make_env("procedural:0-4", lidar_noise=0.0)
    assert env.config.motion == "varied"
    batch = OneEpisode(env, 32)
    state = jax.jit(batch.reset)(jax.random.key(0))
    state = jax.jit(batch.step)(state, jnp.zeros((32, 2)))
    sim = state.pipeline_state
    ids = np.asarray(sim.world_id)
    assert set(ids) == set(seeds)  # every map is drawn
    singles = {seed: make_env(f"procedural:{seed}").params.world for seed in seeds}
    for i in range(32):
        own = singles[int(ids[i])]
        local = lidar.local_obstacles(own, sim.pose[i], sim.ped_xy[i], env.params.person.ped_radius)
        near = lidar.nearest(local, env.params.lidar.lidar_fov)
        expected = min(float(near.distance), env.params.lidar.lidar_range_max)
        assert float(state.obs[i, 4]) == pytest.approx(max(expected, env.params.lidar.lidar_range_min), abs=1e-4)
    speeds = np.asarray(sim.ped_v)
    assert len(set(np.round(speeds, 4))) > 10  # each episode its own walk


def test_stacked_worlds_read_as_the_originals():
    worlds = [build_world(generate(seed), sensor_radius=6.1) for seed in (5, 6)]
    pool = stack_worlds(worlds)
    pose = jnp.asarray(np.asarray(generate(6).path[0]).tolist() + [0.3], jnp.float32)
    for i, world in enumerate(worlds):
        a = lidar.nearest(lidar.local_obstacles(world, pose, jnp.array([50.0, 50.0]), 0.25), 4.0)
        b = lidar.nearest(lidar.local_obstacles(pick(pool, i), pose, jnp.array([50.0, 50.0]), 0.25), 4.0)
        assert float(a.distance) == pytest.approx(float(b.distance), abs=1e-6)
        assert float(pick(pool, i).path_length) == pytest.approx(world.path_length)


def test_the_matrix_command_checks_its_policies_before_work(capsys, tmp_path):
    from train import matrix

    with pytest.raises(SystemExit):
        matrix.main(["--policy", "pd-only"])
    assert "policy: expected NAME=pd or NAME=CHECKPOINT_DIR, got 'pd-only'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        matrix.main(["--policy", f"rl={tmp_path / 'nowhere'}"])
    assert "--policy rl:" in str(exit_info.value.code) and "not a checkpoint" in str(exit_info.value.code)
    results = matrix.run(matrix.parse_policies(["pd=pd"]), {"procedural:0-2": {(): make_env("procedural:0-2")}}, 8, 0,
                         log=lambda line: None)
    assert results["pd"]["procedural:0-2"]["episodes"] == 8


def test_a_generated_map_saves_as_json_and_draws(tmp_path):
    from jaxnav import plot
    from jaxnav.scenario import save_scenario

    s = generate(11)
    save_scenario(s, tmp_path / "room.json")
    assert load_scenario(tmp_path / "room.json") == s
    plot.main(["--scenario", "procedural:11", "--out", str(tmp_path / "room.png"), "--steps", "30"])
    assert (tmp_path / "room.png").read_bytes()[:4] == b"\x89PNG"
