"""Policies of the 6-D observation: the PD expert (paper Sec. 4.5) and two demo policies.

A policy maps one observation (6,) and a key to a normalised action (2,) in [-1, 1]; batching is
`jaxnav.rollout`'s. The PD expert reads the task's numbers (x_target, d_target, the focal length,
the increment limits) from the env's `Params`, so an env built with `make_env(davis=jaxnav.camera.DAVIS346.replace(fx=...))` gets an
expert that agrees with it; only the gains are its own (`PDGains`, tuned by `python -m train.pd`).

The PD sees one observation, not the error's history, so its derivative terms use what the
observation gives about the errors' rates for a still target: turning at w moves the box by
fx * w px/s (image speed), and driving at v closes the distance at v m/s. It sets target
velocities and the action is the increment towards them, within the env's limits.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PDGains:
    """Gains of the PD expert. Defaults: `python -m train.pd` (coordinate search over its grid on
    256 paper-scenario episodes of the tuning stream, starting from the previous grid's best).
    With the ideal detector the best kp_d and kp_x sit on the grid's upper edge: the increment
    limits, not the gains, bound the response."""

    kp_d: float = 4.0  # (m/s) per m of distance error
    kd_d: float = 0.0  # (m/s) per (m/s) of closing speed (v - v_ff for a target walking at v_ff)
    v_ff: float = 0.6  # m/s, feed-forward cruise speed (the pedestrian walks at 0.7)
    kp_x: float = 0.024  # (rad/s) per px of centring error
    kd_x: float = 0.0  # (rad/s) per (px/s) of box motion (fx * w for a still target)
    d_safe: float = 1.0  # m, obstacles closer than this inside +-90 deg push the robot away
    k_avoid: float = 1.0  # (rad/s) per m inside d_safe

    def save(self, path: str | pathlib.Path) -> None:
        """Writes the gains as JSON (read back with `PDGains.load`)."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(dataclasses.asdict(self), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | pathlib.Path) -> PDGains:
        """Gains from a JSON file of `save`; ValueError naming the file and the field otherwise."""
        path = pathlib.Path(path)
        try:
            values = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not a readable PD gains JSON file ({e})") from e
        names = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(values, dict):
            raise ValueError(f"{path}: expected a JSON object of gains, got {type(values).__name__}")
        for name, value in values.items():
            if name not in names:
                raise ValueError(f"{path}: unknown gain {name!r}; known: {', '.join(sorted(names))}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{path}: {name}: expected a finite number, got {value!r}")
        return cls(**{k: float(v) for k, v in values.items()})


def pd_action(gains: PDGains, params, obs: jnp.ndarray) -> jnp.ndarray:
    """Normalised action (2,) in [-1, 1] from one observation (6,), for the env with `params`."""
    v, w, x_box, d_ped, d_obs, theta_obs = (obs[i] for i in range(6))
    e_d = d_ped - params.task.d_target
    e_x = x_box - params.task.x_target
    v_target = gains.v_ff + gains.kp_d * e_d - gains.kd_d * (v - gains.v_ff)
    w_target = -gains.kp_x * e_x - gains.kd_x * params.camera.davis.fx * w
    ahead = jnp.abs(theta_obs) < jnp.pi / 2
    push = jnp.where(ahead & (d_obs < gains.d_safe), gains.d_safe - d_obs, 0.0)
    w_target = w_target - gains.k_avoid * push * jnp.sign(theta_obs)
    v_target = v_target * (1.0 - jnp.clip(push / gains.d_safe, 0.0, 1.0))
    return toward(params, obs[:2], jnp.stack([v_target, w_target]))


def toward(params, vel: jnp.ndarray, target: jnp.ndarray) -> jnp.ndarray:
    """The normalised action (2,) that moves the speeds `vel` (2,) v, w toward `target` (2,) as far
    as one control period's increments allow."""
    return jnp.clip((target - vel) / jnp.array([params.robot.dv_max, params.robot.dw_max]), -1.0, 1.0)


def make_pd_policy(params, gains: PDGains | None = None):
    """The PD expert for the env with `params` (`env.params`): (obs (6,), key) -> action (2,)."""
    gains = gains or PDGains()

    def policy(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        return pd_action(gains, params, obs)

    return policy


def follower(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
    """A crude proportional follower for demos and benchmarks; obs (6,) -> normalised action (2,).

    Speeds up when the pedestrian is beyond 2 m, turns towards the image centre (173 px); ignores
    obstacles and the env's own targets (use `make_pd_policy` for a controller of the task).
    """
    dv = 2.0 * (obs[3] - 2.0) - 0.5 * (obs[0] - 0.7)
    dw = -0.02 * (obs[2] - 173.0) - obs[1]
    return jnp.clip(jnp.stack([dv, dw]), -1.0, 1.0)


def random_policy(obs: jnp.ndarray, key: jax.Array) -> jnp.ndarray:
    """Uniform random actions in [-1, 1]^2."""
    return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
