"""Batched rollouts for notebooks and evaluation: `lax.scan` over time, `AutoReset` over envs."""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxnav.wrappers import AutoReset


class Trajectory(NamedTuple):
    """Time-major arrays, (num_steps, num_envs, ...)."""

    obs: jnp.ndarray  # (T, B, 6) observation the action was chosen from
    action: jnp.ndarray  # (T, B, 2) normalised action in [-1, 1]
    reward: jnp.ndarray  # (T, B)
    done: jnp.ndarray  # (T, B) bool, the episode ended at this step (then restarted)
    truncated: jnp.ndarray  # (T, B) bool, it ended by the time limit
    cause: jnp.ndarray  # (T, B) int32, jaxnav.Cause at this step
    pose: jnp.ndarray  # (T, B, 3) robot x [m], y [m], theta [rad] after the step
    ped_xy: jnp.ndarray  # (T, B, 2) m, pedestrian after the step
    final_obs: jnp.ndarray  # (T, B, 6) observation after the step (before a restart)


Policy = Callable[[jnp.ndarray, jax.Array], jnp.ndarray]


def rollout(env, policy: Policy, key: jax.Array, num_envs: int, num_steps: int) -> Trajectory:
    """Runs `policy` on `num_envs` auto-resetting episodes for `num_steps` steps, jitted.

    Args:
      env: a `FollowEnv` (one episode; batched here).
      policy: (obs (6,), key) -> action (2,) for one env; vmapped over the batch.
      key: PRNG key.
      num_envs, num_steps: batch size and number of steps.
    """
    return Trajectory(*_compiled(env, policy, num_envs, num_steps)(key))


@functools.lru_cache(maxsize=16)
def _compiled(env, policy: Policy, num_envs: int, num_steps: int):
    """The jitted rollout, kept so that a second call with the same arguments does not retrace."""
    batched = AutoReset(env, num_envs)
    vpolicy = jax.vmap(policy)

    def one(batch, key):
        obs = batch.state.obs
        action = vpolicy(obs, jax.random.split(key, num_envs))
        batch = batched.step(batch, action)
        final = batch.final
        sim = final.pipeline_state
        return batch, (obs, action, final.reward, batch.done, batch.truncated, sim.cause,
                       sim.pose, sim.ped_xy, final.obs)

    @jax.jit
    def run(key):
        key_reset, key_steps = jax.random.split(key)
        steps = jax.random.split(key_steps, num_steps)
        return jax.lax.scan(one, batched.reset(key_reset), steps)[1]

    return run
