"""Batched runs of a policy, jitted: `lax.scan` over time, the wrappers' batching over envs.

- `rollout`: episodes back to back (`AutoReset`), for notebooks, plots and benchmarks;
- `episodes`: one seeded episode per env, frozen when it ends (`OneEpisode`), for the shared
  evaluation, behaviour cloning's expert data and the event camera's drives.

A policy is (obs (6,), key) -> action (2,) for one env, or, when `params` is given,
(params, obs, key) -> action, so that new params reuse the compiled run (a trainer evaluating its
actor every so often compiles once). The last 16 compiled runs are kept, by env, policy and sizes.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxnav import checks
from jaxnav.env import person_gap
from jaxnav.reward import Cause
from jaxnav.wrappers import AutoReset, OneEpisode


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


class Episodes(NamedTuple):
    """One episode per env. Time-major (T, N, ...), each entry after step t; past an episode's
    end the entries repeat its last state and `alive` is False."""

    obs: jnp.ndarray  # (T, N, 6) observation after the step
    action: jnp.ndarray  # (T, N, 2) normalised action of the step
    reward: jnp.ndarray  # (T, N)
    detected: jnp.ndarray  # (T, N) bool, the pedestrian was detected at this step
    alive: jnp.ndarray  # (T, N) bool, the step belongs to the episode
    pose: jnp.ndarray  # (T, N, 3) robot x [m], y [m], theta [rad] after the step
    ped_s: jnp.ndarray  # (T, N) m, the pedestrian's arc length along its path after the step
    box_on: jnp.ndarray  # (T, N) int32, whom the robot's box is on: 0 the followed person, k other k, -1 no one
    person_gap: jnp.ndarray  # (T, N) m, robot's body to the nearest other's (inf without a crowd: jaxnav.env.person_gap)
    start_obs: jnp.ndarray  # (N, 6) observation at the start
    start_pose: jnp.ndarray  # (N, 3) robot pose at the start
    start_ped_s: jnp.ndarray  # (N,) m
    cause: jnp.ndarray  # (N,) int32, how the episode ended (Cause.RUNNING if it ran out of steps)
    length: jnp.ndarray  # (N,) int32 steps

    def select(self, rows) -> Episodes:
        """The episodes `rows` (a slice or an index array; repeats allowed) of the batch."""
        per_step = self._fields.index("start_obs")  # the fields before it are (T, N, ...), the rest (N, ...)
        return Episodes(*(x[:, rows] if i < per_step else x[rows] for i, x in enumerate(self)))


Policy = Callable[[jnp.ndarray, jax.Array], jnp.ndarray]


def rollout(env, policy: Policy, key: jax.Array, num_envs: int, num_steps: int, params=None) -> Trajectory:
    """Runs `policy` on `num_envs` auto-resetting episodes for `num_steps` steps.

    Args:
      env: a `FollowEnv` (one episode; batched here).
      policy: (obs (6,), key) -> action (2,) for one env, or (params, obs, key) with `params`.
      key: PRNG key.
      num_envs, num_steps: batch size and number of steps.
    """
    num_envs, num_steps = checks.counts(num_envs=num_envs, num_steps=num_steps)
    return Trajectory(*_compiled(_rollout, env, policy, params is not None, num_envs, num_steps)(params, key))


def episodes(env, policy: Policy, key: jax.Array, num_episodes: int, num_steps: int, params=None,
             reads: str = "obs") -> Episodes:
    """Runs `policy` on `num_episodes` episodes, one per env, from the starts `key` seeds, for
    `num_steps` steps (an episode that ends earlier is frozen; see `Episodes`). With
    `reads="state"` the policy is (params, sim, key) -> action and reads the episode's true
    state (`jaxnav.env.Sim`) instead of the observation: for oracles (`jaxnav.oracle`)."""
    num_episodes, num_steps = checks.counts(num_episodes=num_episodes, num_steps=num_steps)
    if reads not in ("obs", "state"):
        raise ValueError(f"reads: expected 'obs' or 'state', got {reads!r}")
    if reads == "state":
        if params is None:
            raise ValueError("reads='state': expected the policy's params (a state policy is (params, sim, key))")
        make = _episodes_of_state
    else:
        make = _episodes
    return Episodes(*_compiled(make, env, policy, params is not None, num_episodes, num_steps)(params, key))


@functools.lru_cache(maxsize=16)
def _compiled(make, env, policy, takes_params: bool, num_envs: int, num_steps: int):
    """The jitted run, kept so that a second call with the same arguments does not retrace."""
    if not takes_params:
        policy = functools.partial(_without_params, policy)
    return make(env, functools.partial(_checked, policy), num_envs, num_steps)


def _without_params(policy, params, obs, key):
    return policy(obs, key)


def _checked(policy, params, seen, key):
    """`policy`'s action, refused when it is not (2,) (found when the run is traced)."""
    action = policy(params, seen, key)
    if jnp.shape(action) != (2,):
        raise ValueError(f"policy: expected an action of shape (2,) (normalised v and w) for one observation, "
                         f"got shape {jnp.shape(action)}")
    return action


def _rollout(env, policy, num_envs: int, num_steps: int):
    batched = AutoReset(env, num_envs)
    vpolicy = jax.vmap(policy, in_axes=(None, 0, 0))

    def one(carry, key):
        batch, params = carry
        obs = batch.state.obs
        action = vpolicy(params, obs, jax.random.split(key, num_envs))
        batch = batched.step(batch, action)
        final = batch.final
        sim = final.pipeline_state
        return (batch, params), (obs, action, final.reward, batch.done, batch.truncated, sim.cause,
                                 sim.pose, sim.ped_xy, final.obs)

    @jax.jit
    def run(params, key):
        key_reset, key_steps = jax.random.split(key)
        steps = jax.random.split(key_steps, num_steps)
        return jax.lax.scan(one, (batched.reset(key_reset), params), steps)[1]

    return run


def _episodes(env, policy, num_envs: int, num_steps: int, reads_state: bool = False):
    batched = OneEpisode(env, num_envs)
    vpolicy = jax.vmap(policy, in_axes=(None, 0, 0))
    gap = jax.vmap(functools.partial(person_gap, env.params))

    def one(carry, key):
        state, params = carry
        seen = state.pipeline_state if reads_state else state.obs
        action = vpolicy(params, seen, jax.random.split(key, num_envs))
        alive = state.pipeline_state.cause == Cause.RUNNING
        state = batched.step(state, action)
        sim = state.pipeline_state
        return (state, params), (state.obs, action, state.reward, sim.detected, alive, sim.pose, sim.ped_s,
                                 sim.box_on, gap(sim))

    @jax.jit
    def run(params, key):
        key_reset, key_steps = jax.random.split(key)
        start = batched.reset(key_reset)
        (final, _), per_step = jax.lax.scan(one, (start, params), jax.random.split(key_steps, num_steps))
        sim0, sim = start.pipeline_state, final.pipeline_state
        return (*per_step, start.obs, sim0.pose, sim0.ped_s, sim.cause, sim.steps)

    return run


def _episodes_of_state(env, policy, num_envs: int, num_steps: int):
    return _episodes(env, policy, num_envs, num_steps, reads_state=True)
