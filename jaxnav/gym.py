"""Gymnasium doors into the env: `FollowVectorEnv` (a `gymnasium.vector.VectorEnv` over
`jaxnav.AutoReset`, one jitted call per step for the whole batch) and `FollowGymEnv` (one episode,
a `gymnasium.Env`), with NumPy observations and actions.

Observation (6,) float32: v_r [0, 1] m/s, w_r [-0.5, 0.5] rad/s, x_box [0, 346] px, d_ped [0, inf)
m, d_obs [0.02, 5.6] m, theta_obs [-2.09, 2.09] rad (the bounds come from the env's `Params`).
Action (2,) float32 in [-1, 1]: the normalised increments of v (x 0.2 m/s) and w (x 0.5 rad/s).

The vector env follows Gymnasium 1.x's default auto-reset (`AutoresetMode.NEXT_STEP`): the step
that ends an episode returns its last observation with `terminated` (a failure or the path's end)
or `truncated` (the time limit); the next step returns the new episode's first observation with
reward 0 and both flags False, and ignores that env's action.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import extras

try:
    import gymnasium
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector.utils import batch_space
except ImportError as e:
    raise extras.missing(e, __name__) from None

from jaxnav import checks, flags
from jaxnav.env import FollowEnv, make_env
from jaxnav.flags import integer
from jaxnav.reward import Cause
from jaxnav.wrappers import AutoReset


def spaces(params) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
    """(observation, action) spaces of one env with `params`."""
    robot, lidar = params.robot, params.lidar
    half = lidar.lidar_fov / 2
    low = np.array([robot.v_min, -robot.w_max, 0.0, 0.0, lidar.lidar_range_min, -half], np.float32)
    high = np.array([robot.v_max, robot.w_max, params.camera.davis.width, np.inf, lidar.lidar_range_max, half], np.float32)
    return (gymnasium.spaces.Box(low, high, dtype=np.float32),
            gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32))


def _key(seed) -> jax.Array:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    return jax.random.key(int(seed))


def _action(action, shape) -> jnp.ndarray:
    a = np.asarray(action, np.float32)
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"action: expected finite values of shape {shape}, got {a.shape} {a!r}"[:200])
    return jnp.asarray(a)


class FollowVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` auto-resetting episodes of `make_env(scenario, **overrides)` (or of `env`)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, scenario="paper", env: FollowEnv | None = None, **overrides):
        (num_envs,) = checks.counts(num_envs=num_envs)
        self.env = env or make_env(scenario, **overrides)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = spaces(self.env.params)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._batched = AutoReset(self.env, num_envs)
        self._reset = jax.jit(self._batched.reset)
        self._step = jax.jit(self._step_fn)
        self._batch, self._pending, self._next_seed = None, None, 0

    def _step_fn(self, batch, pending, action):
        new = self._batched.step(batch, action)

        def keep(old, fresh):  # an env that ended last step only shows its new episode's start
            return jnp.where(pending.reshape(pending.shape + (1,) * (old.ndim - 1)), old, fresh)

        state = jax.tree.map(keep, batch.state, new.state)
        final = new.final
        obs = jnp.where(pending[:, None], batch.state.obs, final.obs)
        reward = jnp.where(pending, 0.0, final.reward)
        terminated = ~pending & new.terminated
        truncated = ~pending & new.truncated
        cause = jnp.where(pending, int(Cause.RUNNING), final.pipeline_state.cause)
        return new.replace(state=state), terminated | truncated, obs, reward, terminated, truncated, cause

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed, self._next_seed = self._next_seed, self._next_seed + 1
        self._batch = self._reset(_key(seed))
        self._pending = jnp.zeros(self.num_envs, bool)
        return np.asarray(self._batch.state.obs), {}

    def step(self, actions):
        if self._batch is None:
            raise RuntimeError("FollowVectorEnv.step: call reset() first")
        action = _action(actions, (self.num_envs, 2))
        self._batch, self._pending, obs, reward, terminated, truncated, cause = self._step(
            self._batch, self._pending, action)
        return (np.asarray(obs), np.asarray(reward, np.float64), np.asarray(terminated), np.asarray(truncated),
                {"cause": np.asarray(cause)})


class FollowGymEnv(gymnasium.Env):
    """One episode of `make_env(scenario, **overrides)` (or of `env`) as a `gymnasium.Env`."""

    metadata = {"render_modes": []}

    def __init__(self, scenario="paper", env: FollowEnv | None = None, **overrides):
        self.env = env or make_env(scenario, **overrides)
        self.observation_space, self.action_space = spaces(self.env.params)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._state, self._next_seed = None, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self._state = self._reset(_key(seed))
        return np.asarray(self._state.obs), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("FollowGymEnv.step: call reset() first")
        ended = Cause(int(self._state.pipeline_state.cause))
        if ended != Cause.RUNNING:
            raise RuntimeError(f"FollowGymEnv.step: the episode has ended ({ended.name.lower()}); call reset() first")
        self._state = self._step(self._state, _action(action, (2,)))
        cause = int(self._state.pipeline_state.cause)
        truncated = cause == Cause.TIME_LIMIT
        terminated = cause != Cause.RUNNING and not truncated
        reward = float(self._state.reward)
        if not math.isfinite(reward):
            raise FloatingPointError(f"FollowGymEnv.step: reward {reward} (action {action!r})")
        return np.asarray(self._state.obs), reward, terminated, truncated, {"cause": Cause(cause).name.lower()}


@dataclasses.dataclass(frozen=True)
class GymBenchConfig:
    """Settings of `python -m jaxnav.gym` (each is a flag of the same name, `_` written `-`)."""

    envs: int = 256
    """Envs in the vector env and in the native rollout it is compared with."""
    steps: int = 1000
    """Timed steps of random actions."""

    def __post_init__(self):
        integer("envs", self.envs, 1)
        integer("steps", self.steps, 2)


def main(argv=None) -> None:
    """`python -m jaxnav.gym`: the vector adapter's throughput beside the native jitted path."""
    import time

    from jaxnav.rollout import rollout

    args = flags.parse(GymBenchConfig, argv, "python -m jaxnav.gym", main.__doc__)
    vec = FollowVectorEnv(args.envs)
    rng = np.random.default_rng(0)
    vec.reset(seed=0)
    vec.step(rng.uniform(-1, 1, (args.envs, 2)).astype(np.float32))  # compile
    t0 = time.perf_counter()
    for _ in range(args.steps):
        vec.step(rng.uniform(-1, 1, (args.envs, 2)).astype(np.float32))
    adapter = args.envs * args.steps / (time.perf_counter() - t0)
    policy = lambda obs, key: jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)  # noqa: E731
    jax.block_until_ready(rollout(vec.env, policy, jax.random.key(0), args.envs, args.steps))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(rollout(vec.env, policy, jax.random.key(1), args.envs, args.steps))
    native = args.envs * args.steps / (time.perf_counter() - t0)
    print(f"{args.envs} envs, {args.steps} steps, random actions: gymnasium vector adapter {adapter:,.0f} env-steps/s "
          f"(NumPy actions in, NumPy out, one jitted call per step); native jaxnav.rollout {native:,.0f} env-steps/s")


if __name__ == "__main__":
    main()
