"""Actor and critic MLPs (paper Sec. 4.7, Table 1). Inputs are normalised inside the network with
fixed scales, so every policy takes the env's physical-unit observation."""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp

# (obs - OBS_OFFSET) / OBS_SCALE maps each observation to about [-1, 1]:
# v_r [0, 1] m/s, w_r [-0.5, 0.5] rad/s, x_box [0, 346] px, d_ped [1, 3] m, d_obs [0, 5.6] m,
# theta_obs [-2.1, 2.1] rad.
OBS_OFFSET = (0.5, 0.0, 173.0, 2.0, 2.8, 0.0)
OBS_SCALE = (0.5, 0.5, 173.0, 1.0, 2.8, 2.1)


def normalise(obs: jnp.ndarray) -> jnp.ndarray:
    return (obs - jnp.asarray(OBS_OFFSET)) / jnp.asarray(OBS_SCALE)


class Actor(nn.Module):
    """obs (..., 6) -> normalised action (..., 2) in [-1, 1]: ReLU hidden layers, tanh output (the
    env scales it to the increments (0.2, 0.5): the paper's "modified tanh")."""

    hidden: Sequence[int] = (30, 30)

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = normalise(obs)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return jnp.tanh(nn.Dense(2)(x))


class Critic(nn.Module):
    """(obs (..., 6), action (..., 2)) -> Q (...,): the (6+2)-30-30-1 critic of paper Table 1 (the
    paper's "2-D Q(s, a)" is a typo for this 1-D output). The action is the normalised one."""

    hidden: Sequence[int] = (30, 30)

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = jnp.concatenate([normalise(obs), action], -1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]
