"""A replay buffer kept on device: a ring of fixed capacity (paper Table 1: 1,000,000).

Inserting a batch writes its rows at the ring's cursor (a scatter of the batch, O(batch)), so a
full buffer costs the same per insert as an empty one; brax's replay buffer instead shifts its
whole storage on each insert once full. Sampling is uniform over the rows written so far.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """Rows of experience; leading axis = rows."""

    obs: jnp.ndarray  # (..., 6) observation the action was chosen from (a privileged critic's readings after it)
    action: jnp.ndarray  # (..., 2) normalised action
    reward: jnp.ndarray  # (...,)
    next_obs: jnp.ndarray  # (..., 6) observation after the step (before any reset)
    terminal: jnp.ndarray  # (...,) bool: no bootstrap (time-limit truncations are not terminal)


@struct.dataclass
class Replay:
    data: Transition  # (capacity, ...) storage
    cursor: jnp.ndarray  # () int32, the next row to write
    size: jnp.ndarray  # () int32, rows written so far (at most capacity)

    @property
    def capacity(self) -> int:
        return self.data.reward.shape[0]


def init(capacity: int, obs_size: int = 6, action_size: int = 2) -> Replay:
    """An empty buffer of `capacity` rows."""
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity: expected a positive integer, got {capacity!r}")
    data = Transition(
        obs=jnp.zeros((capacity, obs_size)), action=jnp.zeros((capacity, action_size)),
        reward=jnp.zeros(capacity), next_obs=jnp.zeros((capacity, obs_size)),
        terminal=jnp.zeros(capacity, bool),
    )
    zero = jnp.zeros((), jnp.int32)
    return Replay(data, zero, zero)


def add(replay: Replay, batch: Transition) -> Replay:
    """Writes `batch` (B rows, B <= capacity) at the cursor, wrapping around; O(B)."""
    n = batch.reward.shape[0]
    if n > replay.capacity:
        raise ValueError(f"add: a batch of {n} rows does not fit a buffer of {replay.capacity}")
    rows = (replay.cursor + jnp.arange(n)) % replay.capacity
    data = jax.tree.map(lambda store, new: store.at[rows].set(new.astype(store.dtype)), replay.data, batch)
    return Replay(data, (replay.cursor + n) % replay.capacity, jnp.minimum(replay.size + n, replay.capacity))


def sample(replay: Replay, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` rows drawn uniformly, with replacement, from those written (buffer non-empty)."""
    return take(replay, jax.random.uniform(key, (batch_size,)))


def take(replay: Replay, u: jnp.ndarray) -> Transition:
    """The rows that uniforms `u` (n,) in [0, 1) pick among those written: `sample` with its
    random numbers drawn by the caller (a learner draws a whole call's at once: fewer RNG calls)."""
    rows = jnp.minimum((u * replay.size).astype(jnp.int32), jnp.maximum(replay.size - 1, 0))
    return jax.tree.map(lambda store: store[rows], replay.data)
