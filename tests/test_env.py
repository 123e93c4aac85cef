import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import AutoReset, Cause
from jaxnav.policies import follower, make_pd_policy, random_policy
from jaxnav.wrappers import Batch


def test_brax_env_interface(env):
    assert env.observation_size == 6 and env.action_size == 2 and env.backend == "jax"
    state = jax.jit(env.reset)(jax.random.key(0))
    assert state.obs.shape == (6,) and state.reward.shape == () and float(state.done) == 0.0
    v, w, x_box, d_ped, d_obs, theta_obs = np.asarray(state.obs)
    assert v == 0.0 and w == 0.0 and 0 <= x_box <= 346 and 1.0 < d_ped < 3.0
    assert 0.02 <= d_obs <= 5.6 and abs(theta_obs) <= np.radians(120) + 1e-6


def test_step_compiles_once(env):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, action):
        return env.step(state, action)

    state = jax.jit(env.reset)(jax.random.key(1))
    for a in ([0.5, 0.0], [1.0, -1.0], [jnp.nan, 0.3]):
        state = step(state, jnp.array(a))
    chex.clear_trace_counter()


def test_1000_random_steps_on_256_envs_stay_finite(env):
    traj = jaxnav.rollout(env, random_policy, jax.random.key(0), num_envs=256, num_steps=1000)
    for name in ("obs", "reward", "pose", "ped_xy", "final_obs"):
        assert bool(jnp.isfinite(getattr(traj, name)).all()), name
    causes = np.bincount(np.asarray(traj.cause[traj.done]), minlength=len(Cause))
    assert causes.sum() > 5000 and causes[Cause.RUNNING] == 0  # 6920 episodes end (2026-12-24)
    obs = np.asarray(traj.obs).reshape(-1, 6)
    assert obs[:, 0].min() >= 0 and obs[:, 0].max() <= 1 and np.abs(obs[:, 1]).max() <= 0.5


def test_same_key_same_rollout_other_key_other_rollout(env):
    a = jaxnav.rollout(env, random_policy, jax.random.key(7), num_envs=8, num_steps=300)
    b = jaxnav.rollout(env, random_policy, jax.random.key(7), num_envs=8, num_steps=300)
    c = jaxnav.rollout(env, random_policy, jax.random.key(8), num_envs=8, num_steps=300)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.pose, c.pose)


def test_follower_tracks_the_pedestrian_to_the_end_of_the_path(env):
    traj = jaxnav.rollout(env, follower, jax.random.key(0), num_envs=16, num_steps=1500)
    first = [Cause(int(traj.cause[np.flatnonzero(traj.done[:, i])[0], i])) for i in range(16)]
    assert first.count(Cause.PATH_END) >= 12, first


def test_auto_reset_draws_fresh_starts_and_keeps_the_final_observation():
    # Truncate after 10 steps; standing still, the pedestrian stays within 3 m for that long.
    env = jaxnav.make_env(time_limit=1.0, start_fraction=(0.0, 0.8), start_distance=(1.5, 2.0))
    batched = AutoReset(env, num_envs=16, pool_size=16)
    batch = jax.jit(batched.reset)(jax.random.key(0))
    step = jax.jit(batched.step)
    starts = [np.asarray(batch.state.pipeline_state.pose)]
    for k in range(30):
        batch = step(batch, jnp.zeros((16, 2)))
        if k % 10 == 9:
            assert bool(batch.truncated.all()) and not bool(batch.terminated.any())
            assert (np.asarray(batch.cause) == Cause.TIME_LIMIT).all()
            assert (np.asarray(batch.state.pipeline_state.steps) == 0).all()
            assert not np.allclose(batch.final.obs, batch.state.obs)
            assert (np.asarray(batch.final.pipeline_state.steps) == 10).all()
            starts.append(np.asarray(batch.state.pipeline_state.pose))
        else:
            assert not bool(batch.done.any())
    starts = np.concatenate(starts)
    assert len(np.unique(starts.round(5), axis=0)) == len(starts)  # 64 different starts


def test_terminal_states_are_not_truncations():
    env = jaxnav.make_env(d_col_min=10.0)  # everything counts as a collision
    batched = AutoReset(env, num_envs=4)
    batch = jax.jit(batched.step)(jax.jit(batched.reset)(jax.random.key(0)), jnp.zeros((4, 2)))
    assert bool(batch.terminated.all()) and not bool(batch.truncated.any())
    assert (np.asarray(batch.final.reward) == -500.0).all()


def test_an_overflowing_pool_still_gives_each_env_its_own_stream():
    env = jaxnav.make_env(time_limit=0.5, detector=jaxnav.GaussianDetector())  # always detected: fresh depth
    batched = AutoReset(env, num_envs=8, pool_size=1)
    batch: Batch = jax.jit(batched.reset)(jax.random.key(0))
    step = jax.jit(batched.step)
    for _ in range(5):
        batch = step(batch, jnp.zeros((8, 2)))
    keys = np.asarray(jax.random.key_data(batch.state.pipeline_state.key))
    assert len(np.unique(keys, axis=0)) == 8
    batch = step(batch, jnp.zeros((8, 2)))
    assert len(np.unique(np.asarray(batch.state.obs[:, 3]))) == 8  # depth noise differs


def test_brax_wrappers_run_unchanged(env):
    from brax.envs.wrappers import training

    wrapped = training.wrap(env, episode_length=20)
    # brax's wrappers take raw uint32 keys (legacy PRNGKey), one row per env.
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    step = jax.jit(wrapped.step)
    for _ in range(25):
        state = step(state, jnp.zeros((4, 2)))
    assert state.obs.shape == (4, 6) and bool(jnp.isfinite(state.obs).all())
    assert float(state.info["steps"].max()) <= 20


@pytest.mark.slow
def test_brax_sac_runs_its_training_loop_on_the_env(env):
    from brax.training.agents.sac import train as sac

    progress = []
    _, _, metrics = sac.train(
        environment=env, num_timesteps=512, episode_length=100, num_envs=8, num_eval_envs=4,
        batch_size=32, min_replay_size=64, max_replay_size=2048, num_evals=2, seed=0,
        progress_fn=lambda step, m: progress.append(step),
    )
    assert progress[-1] >= 512 and np.isfinite(float(metrics["eval/episode_reward"]))


def _still(obs, key):
    return jnp.zeros(2)


def test_a_blind_detector_holds_the_first_reading_and_loses_the_pedestrian_after_4_s():
    # band "measured": the held d_ped stays in the band, so only the lost rule can end the episode
    env = jaxnav.make_env(detector=jaxnav.GaussianDetector(p_detect=0.0), band="measured")
    run = jaxnav.episodes(env, _still, jax.random.key(0), 8, 60)
    assert not np.asarray(run.detected).any()
    # Lost for more than lost_time = 4 s: the 41st step without a detection ends the episode.
    assert (np.asarray(run.length) == 41).all() and (np.asarray(run.cause) == Cause.LOST).all()
    assert (np.asarray(run.reward)[40] == -500.0).all()
    held = np.broadcast_to(np.asarray(run.start_obs)[None, :, 2:4], run.obs[..., 2:4].shape)
    np.testing.assert_array_equal(np.asarray(run.obs)[..., 2:4], held)
    # band "true" (the default): the person walks away from the still robot at 0.7 m/s, and the
    # true distance leaves the band before 4 s are up, whatever the held reading says
    run = jaxnav.episodes(jaxnav.make_env(detector=jaxnav.GaussianDetector(p_detect=0.0)), _still,
                          jax.random.key(0), 8, 60)
    assert (np.asarray(run.cause) == Cause.TOO_FAR).all() and (np.asarray(run.length) < 41).all()
    assert (np.asarray(run.obs)[..., 3] < 3.0).all()  # the held reading never left the band


def test_a_detector_that_misses_half_the_time_holds_x_box_and_d_ped_and_counts_lost_steps():
    env = jaxnav.make_env(detector=jaxnav.GaussianDetector(p_detect=0.5))
    pd = make_pd_policy(env.params)
    step = jax.jit(lambda state: env.step(state, pd(state.obs)))
    state = jax.jit(env.reset)(jax.random.key(1))
    misses, found = 0, 0
    for _ in range(100):
        before = np.asarray(state.obs)
        state = step(state)
        sim = state.pipeline_state
        if bool(sim.detected):
            misses, found = 0, found + 1
            assert not np.array_equal(np.asarray(state.obs)[2:4], before[2:4])  # a fresh, noisy reading
        else:
            misses += 1
            np.testing.assert_array_equal(np.asarray(state.obs)[2:4], before[2:4])
        assert int(sim.lost_steps) == misses
        if int(sim.cause) != Cause.RUNNING:
            break
    assert 30 <= found <= 70


def test_scan_mode_noise_has_the_stated_spread_and_d_obs_is_the_noisy_minimum():
    noisy = jaxnav.make_env(lidar_mode="scan")  # lidar_noise 0.01 m
    quiet = jaxnav.make_env(lidar_mode="scan", lidar_noise=0.0)
    reset_noisy, reset_quiet = jax.jit(noisy.reset), jax.jit(quiet.reset)
    errors = []
    for k in range(20):
        a, b = reset_noisy(jax.random.key(k)), reset_quiet(jax.random.key(k))
        scan, true = np.asarray(a.info["scan"]), np.asarray(b.info["scan"])
        assert abs(float(a.obs[4]) - scan.min()) < 1e-6
        hit = true < 5.5  # returns away from the clip at the maximum range
        errors.append((scan - true)[hit])
    assert np.corrcoef(errors[0][:300], errors[1][:300])[0, 1] < 0.2  # each step its own noise
    e = np.concatenate(errors)
    assert len(e) > 5000 and abs(e.mean()) < 0.001 and 0.0095 < e.std() < 0.0105


def test_params_vmapped_over_a_batch_give_each_env_its_own_physics():
    """Domain randomisation: a batch of Params (top speed and walking speed per env) stepped
    under one vmap gives each env what an env made with its values alone gives, and the top
    speed each reaches is its own."""
    from jaxnav import env as env_module

    values = [(0.3, 0.4), (0.6, 0.7), (1.0, 0.9)]  # v_max [m/s], ped_speed [m/s]
    envs = [jaxnav.make_env("paper", v_max=v, ped_speed=s) for v, s in values]
    params = envs[0].params
    batch = params.replace(robot=params.robot.replace(v_max=jnp.array([v for v, _ in values])),
                           person=params.person.replace(ped_speed=jnp.array([s for _, s in values])))

    def unbatched(group):
        return group.replace(**{f.name: None for f in dataclasses.fields(group)})

    axes = unbatched(params).replace(robot=unbatched(params.robot).replace(v_max=0),
                                     person=unbatched(params.person).replace(ped_speed=0))
    config = envs[0].config

    def run(params, key):
        def one(state, _):
            state = env_module.step(params, config, state, jnp.array([1.0, 0.0]))
            return state, (state.obs, state.pipeline_state.ped_s)

        return jax.lax.scan(one, env_module.reset(params, config, key), None, 30)[1]

    key = jax.random.key(3)
    obs, ped_s = jax.jit(jax.vmap(run, in_axes=(axes, None)))(batch, key)
    for i, e in enumerate(envs):
        alone, step = jax.jit(e.reset)(key), jax.jit(e.step)
        for t in range(30):
            alone = step(alone, jnp.array([1.0, 0.0]))
            np.testing.assert_allclose(np.asarray(obs[i, t]), np.asarray(alone.obs), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(np.asarray(obs[:, -1, 0]), [0.3, 0.6, 1.0], atol=1e-6)  # full throttle: v_max
    walked = np.asarray(ped_s[:, -1] - ped_s[:, 0])  # 29 steps of 0.1 s at each env's walking speed
    np.testing.assert_allclose(walked, [0.4 * 2.9, 0.7 * 2.9, 0.9 * 2.9], rtol=1e-4)


def test_rollout_and_episodes_compile_once_per_shape(env):
    traces = []

    def policy(obs, key):
        traces.append(1)  # runs only while jax traces the policy
        return jnp.zeros(2)

    for run in (jaxnav.rollout, jaxnav.episodes):
        run(env, policy, jax.random.key(0), 4, 5)
        traced = len(traces)
        assert traced >= 1
        run(env, policy, jax.random.key(1), 4, 5)  # a new key: no new trace
        assert len(traces) == traced, run.__name__

