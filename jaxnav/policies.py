"""Policies of the 6-D observation: the PD expert (paper Sec. 4.5), the PD that eases off in turns,
and two demo policies.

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

    @classmethod
    def load_or_default(cls, path: str) -> PDGains:
        """`load(path)`, or the built-in gains for '' (the commands' `--pd-gains` default)."""
        return cls.load(path) if path else cls()


def pd_action(gains: PDGains, params, obs: jnp.ndarray) -> jnp.ndarray:
    """Normalised action (2,) in [-1, 1] from one observation (6,), for the env with `params`."""
    v_target, w_target = _pd_targets(gains, params, obs)
    return toward(params, obs[:2], _avoiding(gains, obs[4], obs[5], v_target, w_target))


def _pd_targets(gains: PDGains, params, obs: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The PD's target speeds v, w from the distance and centring errors, before its obstacle rule."""
    v, w, x_box, d_ped = (obs[i] for i in range(4))
    e_d = d_ped - params.task.d_target
    e_x = x_box - params.task.x_target
    return (gains.v_ff + gains.kp_d * e_d - gains.kd_d * (v - gains.v_ff),
            -gains.kp_x * e_x - gains.kd_x * params.camera.davis.fx * w)


def _avoiding(gains: PDGains, d_obs, theta_obs, v_target, w_target) -> jnp.ndarray:
    """Target speeds (2,) after the PD's obstacle rule: the LIDAR's nearest return within
    +-90 deg and closer than d_safe turns the robot away from it and slows it."""
    ahead = jnp.abs(theta_obs) < jnp.pi / 2
    push = jnp.where(ahead & (d_obs < gains.d_safe), gains.d_safe - d_obs, 0.0)
    return jnp.stack([v_target * (1.0 - jnp.clip(push / gains.d_safe, 0.0, 1.0)),
                      w_target - gains.k_avoid * push * jnp.sign(theta_obs)])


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


@struct.dataclass
class EasedGains:
    """The PD that eases off in turns (`eased_action`): the PD's gains and, while the robot
    turns, a gentler speed law and a bound on the turn rate. Chosen on the training maps' tuning
    stream (docs/training.md: A follower that eases off in turns)."""

    pd: PDGains = PDGains()
    v_turning: float = 0.7  # m/s, cruise speed while turning (the pedestrian's nominal pace)
    kp_turning: float = 1.5  # (m/s) per m of distance error while turning
    w_dead: float = 0.1  # rad/s, below this turn rate the PD's speed law holds whole
    w_ease: float = 0.3  # rad/s beyond w_dead over which the speed law goes over to the turning one
    w_cap: float = 0.3  # rad/s: the PD's turn rate is held within w_cap + k_turn |bearing of the box|
    k_turn: float = 2.0  # (rad/s) per rad


def eased_action(gains: EasedGains, params, obs: jnp.ndarray) -> jnp.ndarray:
    """Normalised action (2,) from an observation's first six numbers (the paper's): the PD's
    targets, except that the turn rate is bounded by the box's bearing and that, the faster the
    robot turns, the more its speed follows the turning law (a lag behind the person that keeps
    the robot on their trail through a bend instead of inside it)."""
    w, x_box, d_ped, d_obs, theta_obs = (obs[i] for i in range(1, 6))
    v_pd, w_pd = _pd_targets(gains.pd, params, obs)
    bound = gains.w_cap + gains.k_turn * jnp.abs(jnp.arctan2(params.camera.davis.cx - x_box, params.camera.davis.fx))
    w_target = jnp.clip(w_pd, -bound, bound)
    straight = jnp.clip(1.0 - (jnp.abs(w) - gains.w_dead) / gains.w_ease, 0.0, 1.0)
    v_turning = gains.v_turning + gains.kp_turning * (d_ped - params.task.d_target)
    v_target = v_turning + (v_pd - v_turning) * straight
    return toward(params, obs[:2], _avoiding(gains.pd, d_obs, theta_obs, v_target, w_target))


def make_eased_policy(params, gains: EasedGains | None = None):
    """The eased PD for the env with `params`: (obs, key) -> action (2,); reads the first six numbers."""
    gains = gains or EasedGains()

    def policy(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        return eased_action(gains, params, obs)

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
