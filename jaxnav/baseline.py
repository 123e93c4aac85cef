"""The follower a roboticist would write with the track and the LIDAR's sectors: the PD on the
person's track, slowing and stopping for anyone close ahead, turning toward where the track
puts the person while they are hidden.

It needs the env's observation with the track and the sectors (`make_env(track=True,
sectors=K)`); from the PD expert (`jaxnav.policies.pd_action`) it keeps the gains and the
obstacle push and, while the track takes each period's box, reads the box and its depth as the
PD does; without one it steers for the column and the distance where the track puts the person
(coasting, where the PD holds the last box).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import lidar
from jaxnav.env import OBS_NAMES
from jaxnav.policies import PDGains, toward


OBSERVATION = {"track": True, "sectors": 8}  # the make_env options the baseline is run with (it needs both)


@struct.dataclass
class BaselineGains:
    """The baseline's own numbers; the PD's gains are `pd`."""

    pd: PDGains = PDGains()
    stop_m: float = 0.6  # m, a body this close ahead (sectors within `ahead_rad`) stops the robot
    slow_m: float = 1.0  # m, from this close ahead the robot slows, to a stop at stop_m
    ahead_rad: float = 0.5  # rad either side of straight ahead that counts as ahead


def baseline_action(gains: BaselineGains, params, config, obs: jnp.ndarray) -> jnp.ndarray:
    """Normalised action (2,) from one observation of an env with the track and the sectors."""
    n = len(OBS_NAMES)
    v, w, x_box, d_ped, d_obs, theta_obs = (obs[i] for i in range(6))
    rng, bearing, since = obs[n], obs[n + 1], obs[n + 4]
    sectors = obs[n + 5:n + 5 + config.sectors]
    pd, fx = gains.pd, params.camera.davis.fx
    fresh = since == 0.0  # the track took this period's box: read the box and its depth as the PD does
    column = params.camera.davis.cx - fx * jnp.tan(jnp.clip(bearing, -1.2, 1.2))
    e_x = jnp.where(fresh, x_box, column) - params.task.x_target
    e_d = jnp.where(fresh, d_ped, rng - params.person.ped_radius) - params.task.d_target
    v_target = pd.v_ff + pd.kp_d * e_d
    w_target = -pd.kp_x * e_x - pd.kd_x * fx * w
    ahead = jnp.abs(theta_obs) < math.pi / 2
    push = jnp.where(ahead & (d_obs < pd.d_safe), pd.d_safe - d_obs, 0.0)
    w_target = w_target - pd.k_avoid * push * jnp.sign(theta_obs)
    centres = jnp.asarray(lidar.sector_centres(params.lidar.lidar_fov, config.sectors))
    front = jnp.min(jnp.where(jnp.abs(centres) <= gains.ahead_rad, sectors, jnp.inf))
    slow = jnp.clip((front - gains.stop_m) / (gains.slow_m - gains.stop_m), 0.0, 1.0)
    v_target = jnp.clip(v_target, 0.0, params.robot.v_max) * slow
    return toward(params, obs[:2], jnp.stack([v_target, w_target]))


def make_baseline(env, gains: BaselineGains | None = None):
    """The baseline for `env` (which must observe the track and the sectors): (obs, key) -> action (2,).

    Raises:
      ValueError: an env without the track or the sectors, naming what to pass to `make_env`.
    """
    gains = gains or BaselineGains()
    config = env.config
    if not config.track or not config.sectors:
        raise ValueError(f"baseline: expected an env that observes the track and the LIDAR's sectors "
                         f"(make_env(..., track=True, sectors=8)), got track={config.track}, sectors={config.sectors}")
    centres = lidar.sector_centres(env.params.lidar.lidar_fov, config.sectors)
    if not any(abs(c) <= gains.ahead_rad for c in centres):
        raise ValueError(f"sectors: expected sectors narrow enough that one is straight ahead, got {config.sectors}")
    params = env.params

    def policy(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        return baseline_action(gains, params, config, obs)

    return policy
