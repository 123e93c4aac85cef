"""Batching: the one place where the single-episode env is vmapped.

`AutoReset` runs episodes back to back (training, `jaxnav.rollout`); `OneEpisode` runs one
episode per env and freezes it when it ends (evaluation, `jaxnav.rollout.episodes`).

brax's AutoResetWrapper restores the first state it cached, so every env would replay one start
for the whole run. `AutoReset` instead resets a finished episode from a pool of fresh random
starts, computed `pool_size` at a time each step (num_envs / 32 by default) and written into the
finished rows (a scatter, O(pool_size)): a reset costs a small fraction of a step rather than a
second step. If more episodes end in one step than the pool holds, some of them share a start
pose (each keeps its own random stream, so they part at once). The finished episode's last
state stays in `Batch.final`, with `terminated` and `truncated`, so learners bootstrap from its
observation on time-limit truncations only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.reward import Cause


@struct.dataclass
class Batch:
    """A batch of running episodes; brax `State`s with a leading (num_envs,) axis."""

    state: object  # brax State: after a reset, the new episode's first state
    final: object  # brax State at the end of this step, before any reset (obs, reward, cause...)
    pool: object  # brax State (pool_size, ...): fresh starts for the next step's resets
    key: jax.Array  # for the pool

    @property
    def cause(self) -> jnp.ndarray:
        """(num_envs,) int32: why the episode ended this step (Cause.RUNNING if it goes on)."""
        return self.final.pipeline_state.cause

    @property
    def done(self) -> jnp.ndarray:
        return self.cause != Cause.RUNNING

    @property
    def truncated(self) -> jnp.ndarray:
        """(num_envs,) bool: ended by the time limit (learners bootstrap from `final.obs`)."""
        return self.cause == Cause.TIME_LIMIT

    @property
    def terminated(self) -> jnp.ndarray:
        """(num_envs,) bool: ended in a terminal state (no bootstrap)."""
        return self.done & ~self.truncated


class AutoReset:
    """A batch of `num_envs` episodes of `env` that restart on their own."""

    def __init__(self, env, num_envs: int, pool_size: int | None = None):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        pool_size = max(1, num_envs // 32) if pool_size is None else pool_size
        if not isinstance(pool_size, int) or pool_size < 1:
            raise ValueError(f"pool_size: expected a positive integer, got {pool_size!r}")
        self.env = env
        self.num_envs = num_envs
        self.pool_size = min(pool_size, num_envs)

    def reset(self, key: jax.Array) -> Batch:
        key_envs, key_pool, key = jax.random.split(key, 3)
        state = jax.vmap(self.env.reset)(jax.random.split(key_envs, self.num_envs))
        pool = jax.vmap(self.env.reset)(jax.random.split(key_pool, self.pool_size))
        return Batch(state, state, pool, key)

    def step(self, batch: Batch, action: jnp.ndarray) -> Batch:
        """Steps every episode with `action` (num_envs, 2); finished ones restart from the pool."""
        state = jax.vmap(self.env.step)(batch.state, action)
        done = state.pipeline_state.cause != Cause.RUNNING
        keys = state.pipeline_state.key

        def with_keys(fresh, rows):
            # A new episode keeps its env's own random stream: unique even when starts are shared.
            return fresh.replace(pipeline_state=fresh.pipeline_state.replace(key=keys[rows]))

        def scatter(_):  # the usual case: write the pool into the finished rows, O(pool_size)
            rows = jnp.nonzero(done, size=self.pool_size, fill_value=self.num_envs)[0]
            fresh = with_keys(batch.pool, jnp.minimum(rows, self.num_envs - 1))
            return jax.tree.map(lambda old, new: old.at[rows].set(new, mode="drop"), state, fresh)

        def gather(_):  # more episodes ended than the pool holds: some share a start, O(num_envs)
            slot = (jnp.cumsum(done) - 1) % self.pool_size
            fresh = with_keys(jax.tree.map(lambda p: p[slot], batch.pool), jnp.arange(self.num_envs))

            def pick(new, old):
                return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), new, old)

            return jax.tree.map(pick, fresh, state)

        restarted = jax.lax.cond(jnp.sum(done) > self.pool_size, gather, scatter, None)
        restarted = restarted.replace(reward=state.reward, done=state.done)
        key_pool, key = jax.random.split(batch.key)
        pool = jax.vmap(self.env.reset)(jax.random.split(key_pool, self.pool_size))
        return Batch(restarted, state, pool, key)


class OneEpisode:
    """A batch of `num_envs` episodes that run once: a finished episode stays frozen at its last
    state (its cause, reward and observation repeat), so a fixed number of steps covers all."""

    def __init__(self, env, num_envs: int):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        self.env = env
        self.num_envs = num_envs

    def reset(self, key: jax.Array):
        """brax States (num_envs, ...) of fresh episodes, one per key of `split(key, num_envs)`."""
        return jax.vmap(self.env.reset)(jax.random.split(key, self.num_envs))

    def step(self, state, action: jnp.ndarray):
        """Steps the running episodes with `action` (num_envs, 2); ended ones keep their state."""
        running = state.pipeline_state.cause == Cause.RUNNING
        new = jax.vmap(self.env.step)(state, action)
        return jax.tree.map(lambda n, o: jnp.where(running.reshape(running.shape + (1,) * (n.ndim - 1)), n, o),
                            new, state)
