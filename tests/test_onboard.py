"""train.onboard: the robot builds the observation the env builds (track, sectors, history) and
runs the exported actor as JAX does; it imports NumPy alone."""

import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxnav.env import associate, make_env
from jaxnav.policies import make_pd_policy
from train import export
from train.checkpoint import save_actor
from train.networks import Actor
from train.onboard import Follower, actor_forward
from train.onboard import associate as robot_associate

OBSERVATION = {"track": True, "sectors": 8, "stack": 3}
# The env's sectors are exact cones; the robot's, the closest of the scan's beams in each: the same
# to SECTOR_TOL_M, except where an obstacle ends between a sector's edge and its first beam (0.35
# deg apart): the robot's sector then reads farther, in at most SECTOR_MISSES of the readings.
SECTOR_TOL_M = 0.05
SECTOR_MISSES = 0.01


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A random actor reading OBSERVATION, exported as ONNX and NumPy."""
    out = tmp_path_factory.mktemp("onboard")
    env = make_env("paper", **OBSERVATION)
    actor = Actor((30, 30), env.obs_names)
    params = actor.init(jax.random.key(3), np.zeros(len(env.obs_names), np.float32))
    save_actor(out / "actor", params, (30, 30), {"trained_by": "test"}, env.observation)
    export.main([str(out / "actor"), "--onnx", str(out / "actor.onnx"), "--numpy", str(out / "actor.npz")])
    with np.load(out / "actor.npz") as f:
        weights = dict(f)
    return out, actor, params, weights


def _episode(steps: int = 300):
    """An episode of the PD on a generated map with the scan computed (noise-free: the sectors
    compare beams with exact cones): each period's env observation, detection and scan."""
    env = make_env("procedural:5", lidar_mode="scan", lidar_noise=0.0, **OBSERVATION)
    pd, step = make_pd_policy(env.params), jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.key(11))
    rows = []
    for _ in range(steps):
        rows.append((np.asarray(state.obs), bool(state.pipeline_state.detected), np.asarray(state.info["scan"])))
        if bool(state.done):
            break
        state = step(state, pd(state.obs))
    return env, rows


def test_the_robot_builds_the_envs_observation_along_an_episode(exported):
    _, actor, params, weights = exported
    env, rows = _episode()
    assert len(rows) > 100
    follower = Follower(weights)
    sectors = np.array([name.split("@")[0].startswith("sector_") for name in env.obs_names])
    taken_by_track, sector_gaps = 0, []
    for t, (obs, detected, scan) in enumerate(rows):
        boxes = [(obs[2], obs[3])] if detected or t == 0 else []
        mine = follower.observe(float(obs[0]), float(obs[1]), boxes, scan)
        assert mine.shape == obs.shape
        np.testing.assert_allclose(mine[~sectors], obs[~sectors], rtol=1e-4, atol=1e-4, err_msg=f"period {t}")
        sector_gaps.append(mine[sectors] - obs[sectors])
        np.testing.assert_allclose(follower.act(mine), np.asarray(actor.apply(params, mine)), atol=1e-5)
        taken_by_track += not detected
    assert taken_by_track > 0  # the track coasted somewhere: the episode tests more than taking boxes
    gaps = np.concatenate(sector_gaps)
    assert gaps.min() > -1e-4  # beams never see nearer than the exact cone
    assert np.mean(gaps > SECTOR_TOL_M) <= SECTOR_MISSES, np.sort(gaps)[-10:]
    follower.reset()
    with pytest.raises(ValueError, match="first period of an episode needs a box"):
        follower.observe(0.0, 0.0, [], rows[0][2])


def test_the_onnx_and_numpy_actors_read_the_whole_observation(exported):
    import onnxruntime

    out, actor, params, weights = exported
    obs = np.stack([row[0] for row in _episode(120)[1]])
    expected = np.asarray(jax.vmap(lambda o: actor.apply(params, o))(obs))
    session = onnxruntime.InferenceSession(str(out / "actor.onnx"), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(["action"], {"obs": obs})[0], expected, atol=1e-5)
    np.testing.assert_allclose(actor_forward(weights, obs), expected, atol=1e-5)
    with pytest.raises(ValueError, match=r"obs: expected \(\.\.\., 57\) readings v_r, w_r"):
        actor_forward(weights, obs[:, :6])


def test_a_residual_actor_starts_as_the_pd_and_exports_with_it(tmp_path):
    """A residual actor (train.ddpg --init-actor pd) is the PD exactly until it learns; with a
    correction, its ONNX and NumPy exports (the PD in the graph, `pd_forward`) act as JAX does."""
    import dataclasses

    import onnxruntime

    from jaxnav.policies import PDGains
    from train.checkpoint import load_actor, residual_base

    env, rows = _episode(120)
    obs = np.stack([row[0] for row in rows])
    residual = {"gains": dataclasses.asdict(PDGains(kd_d=0.3, kd_x=5e-4, d_safe=2.5))}
    gains = PDGains(**residual["gains"])
    actor = Actor((30, 30), env.obs_names, residual_base(residual, env.observation))
    params = actor.init(jax.random.key(3), obs[0])
    pd = np.asarray(jax.vmap(make_pd_policy(env.params, gains))(obs))
    np.testing.assert_array_equal(np.asarray(actor.apply(params, obs)), pd)
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(4), len(leaves))
    params = jax.tree.unflatten(tree, [p + 0.2 * jax.random.normal(k, p.shape) for p, k in zip(leaves, keys)])
    save_actor(tmp_path / "actor", params, (30, 30), {"trained_by": "test"}, env.observation, residual)
    export.main([str(tmp_path / "actor"), "--onnx", str(tmp_path / "actor.onnx"), "--numpy", str(tmp_path / "actor.npz")])
    expected = np.asarray(jax.vmap(load_actor(tmp_path / "actor")[0])(obs))
    assert np.abs(expected - pd).max() > 0.1 and np.abs(pd).max() < 1.0 + 1e-6  # a correction, on unclipped actions too
    assert (np.abs(pd) < 1.0).mean() > 0.2 and (obs[:, 4] < gains.d_safe).mean() > 0.2  # the PD's linear part and its obstacle rule
    session = onnxruntime.InferenceSession(str(tmp_path / "actor.onnx"), providers=["CPUExecutionProvider"])
    np.testing.assert_allclose(session.run(["action"], {"obs": obs})[0], expected, atol=1e-5)
    with np.load(tmp_path / "actor.npz") as f:
        np.testing.assert_allclose(actor_forward(dict(f), obs), expected, atol=1e-5)


def test_the_robots_association_is_the_envs():
    rng = np.random.default_rng(0)
    env = make_env("paper", crowd=2)
    for _ in range(200):
        columns = rng.uniform(0, 346, rng.integers(1, 5))
        last, since = float(rng.uniform(0, 346)), int(rng.integers(0, 4))
        spread = None if rng.uniform() < 0.5 else float(rng.uniform(1, 15))  # with the track: its gate
        taken, x, _ = associate(env.params, last, since, np.ones(len(columns), bool), columns.astype(np.float32),
                                np.arange(len(columns)), spread)
        i = robot_associate(columns, last, since, env.params.others.assoc_gate_px,
                            env.params.others.assoc_gate_growth_px, spread, env.params.others.assoc_gate_sigmas)
        assert (i is not None) == bool(taken) and (i is None or np.isclose(columns[i], float(x)))


def test_onboard_imports_numpy_alone(tmp_path):
    """Copied to the robot beside jaxnav/track.py, it runs without jax, flax or the rest."""
    import shutil

    import jaxnav.track
    import train.onboard

    shutil.copy(jaxnav.track.__file__, tmp_path / "track.py")
    shutil.copy(train.onboard.__file__, tmp_path / "onboard.py")
    code = ("import sys; sys.modules.update({m: None for m in ('jax', 'jaxnav', 'flax', 'train')}); "
            "import onboard; print(sorted(m for m in ('jax', 'flax', 'torch') if sys.modules.get(m)))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
