"""Actor and critic MLPs (paper Sec. 4.7, Table 1). Inputs are normalised inside the network with
fixed scales, so every policy takes the env's physical-unit observation."""

from __future__ import annotations

import functools
import re
from typing import Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp

from jaxnav.env import OBS_NAMES
from jaxnav.policies import PDGains, pd_action

# (obs - offset) / scale maps each reading to about [-1, 1]: v_r [0, 1] m/s, w_r [-0.5, 0.5] rad/s,
# x_box [0, 346] px, d_ped [1, 3] m, d_obs and each sector [0, 5.6] m, theta_obs [-2.1, 2.1] rad;
# the track's range [0.5, 3.5] m, bearing [-0.5, 0.5] rad, range rate [-1, 1] m/s, sigma [0, 2] m,
# time since a box [0, 2.5] s. A stacked reading (`name@-k`) is scaled as its newest.
SCALES = {"v_r": (0.5, 0.5), "w_r": (0.0, 0.5), "x_box": (173.0, 173.0), "d_ped": (2.0, 1.0), "d_obs": (2.8, 2.8),
          "theta_obs": (0.0, 2.1), "track_range": (2.0, 1.5), "track_bearing": (0.0, 0.5),
          "track_range_rate": (0.0, 1.0), "track_sigma": (1.0, 1.0), "track_since": (1.25, 1.25), "sector": (2.8, 2.8),
          # a critic's privileged readings (jaxnav.privileged), robot frame: m and m/s; an other's as the nearest's
          "true_person_x": (2.0, 2.5), "true_person_y": (0.0, 2.5), "true_person_vx": (0.0, 1.0),
          "true_person_vy": (0.0, 1.0), "true_ahead_x": (2.0, 2.5), "true_ahead_y": (0.0, 2.5),
          "true_other_x": (2.0, 4.0), "true_other_y": (0.0, 4.0), "true_other_vx": (0.0, 1.0),
          "true_other_vy": (0.0, 1.0), "true_lost_s": (2.0, 2.0), "true_on_person": (0.5, 0.5)}


def scales(names) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(offsets, scales) of the readings `names` (`jaxnav.env.obs_names`)."""
    pairs = []
    for name in names:
        base = re.sub(r"^true_other\d+_", "true_other_", name.split("@")[0])
        pairs.append(SCALES["sector" if base.startswith("sector_") else base])
    return tuple(o for o, _ in pairs), tuple(s for _, s in pairs)


def normalise(obs: jnp.ndarray, names=OBS_NAMES) -> jnp.ndarray:
    offset, scale = scales(names)
    if obs.shape[-1] != len(names):
        raise ValueError(f"obs: expected (..., {len(names)}) readings {', '.join(names)}, got shape {obs.shape}")
    return (obs - jnp.asarray(offset)) / jnp.asarray(scale)


class Actor(nn.Module):
    """obs (..., len(obs_names)) -> normalised action (..., 2) in [-1, 1]: ReLU hidden layers, tanh
    output (the env scales it to the increments (0.2, 0.5): the paper's "modified tanh").
    `obs_names`: what the observation holds (`env.obs_names`; by default the paper's six).

    With `base` (a controller of one observation, `pd_base`), a residual actor: the base's action
    plus the last layer's output, clipped to [-1, 1]; that layer starts at zero, so a new actor is
    the base controller exactly and learning adds a correction (residual policy learning, Silver
    et al. 2018; Johannink et al. 2019)."""

    hidden: Sequence[int] = (30, 30)
    obs_names: tuple[str, ...] = OBS_NAMES
    base: Callable | None = None

    @nn.compact
    def __call__(self, obs: jnp.ndarray) -> jnp.ndarray:
        x = normalise(obs, self.obs_names)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        if self.base is None:
            return jnp.tanh(nn.Dense(2)(x))
        correction = nn.Dense(2, kernel_init=nn.initializers.zeros)(x)
        return jnp.clip(jnp.vectorize(self.base, signature="(n)->(2)")(obs) + correction, -1.0, 1.0)


def pd_base(gains: PDGains, params) -> Callable:
    """The PD expert (`jaxnav.policies.pd_action`) for the env with `params` as an `Actor` base:
    obs (n,) -> normalised action (2,), from the observation's first six numbers."""
    return functools.partial(pd_action, gains, params)


class Critic(nn.Module):
    """(obs (..., len(obs_names)), action (..., 2)) -> Q (...,): with the paper's six, the
    (6+2)-30-30-1 critic of paper Table 1 (the paper's "2-D Q(s, a)" is a typo for this 1-D
    output). The action is the normalised one."""

    hidden: Sequence[int] = (30, 30)
    obs_names: tuple[str, ...] = OBS_NAMES

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = jnp.concatenate([normalise(obs, self.obs_names), action], -1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]
