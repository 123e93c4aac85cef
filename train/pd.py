"""The PD expert (paper Sec. 4.5): velocities from the box centre and the distance, plus LIDAR
obstacle avoidance, written as a policy of the 6-D observation (normalised action out).

A policy sees one observation, not the error's history, so the derivative terms use what the
observation gives about the errors' rates for a still target: turning at w moves the box by
fx * w px/s (image speed), and driving at v closes the distance at v m/s. The controller sets
target velocities and the action is the increment towards them, within the env's limits.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PDGains:
    """Gains of the PD expert. Defaults: `python -m train.pd` (coordinate search over TUNE_GRID on
    256 paper-scenario episodes, seed 1, starting from the previous grid's best). With the ideal
    detector the best kp_d and kp_x sit on the grid's upper edge: the increment limits, not the
    gains, bound the response. Retune once the distilled detector's misses and latency are in."""

    kp_d: float = 4.0  # (m/s) per m of distance error
    kd_d: float = 0.0  # (m/s) per (m/s) of closing speed (v - v_ff for a target walking at v_ff)
    v_ff: float = 0.6  # m/s, feed-forward cruise speed (the pedestrian walks at 0.7)
    kp_x: float = 0.024  # (rad/s) per px of centring error
    kd_x: float = 0.0  # (rad/s) per (px/s) of box motion (fx * w for a still target)
    d_safe: float = 1.0  # m, obstacles closer than this inside +-90 deg push the robot away
    k_avoid: float = 1.0  # (rad/s) per m inside d_safe
    x_target: float = 173.0  # px
    d_target: float = 2.0  # m
    fx: float = 293.0  # px, the event camera's focal length
    dv_max: float = 0.2  # m/s per step: the env's increment scale
    dw_max: float = 0.5  # rad/s per step


def pd_action(gains: PDGains, obs: jnp.ndarray) -> jnp.ndarray:
    """Normalised action (2,) in [-1, 1] from one observation (6,)."""
    v, w, x_box, d_ped, d_obs, theta_obs = (obs[i] for i in range(6))
    e_d = d_ped - gains.d_target
    e_x = x_box - gains.x_target
    v_target = gains.v_ff + gains.kp_d * e_d - gains.kd_d * (v - gains.v_ff)
    w_target = -gains.kp_x * e_x - gains.kd_x * gains.fx * w
    ahead = jnp.abs(theta_obs) < jnp.pi / 2
    push = jnp.where(ahead & (d_obs < gains.d_safe), gains.d_safe - d_obs, 0.0)
    w_target = w_target - gains.k_avoid * push * jnp.sign(theta_obs)
    v_target = v_target * (1.0 - jnp.clip(push / gains.d_safe, 0.0, 1.0))
    action = jnp.stack([(v_target - v) / gains.dv_max, (w_target - w) / gains.dw_max])
    return jnp.clip(action, -1.0, 1.0)


def make_pd_policy(gains: PDGains | None = None):
    """The PD expert as a `jaxnav.rollout` policy: (obs (6,), key) -> action (2,)."""
    gains = gains or PDGains()

    def policy(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
        return pd_action(gains, obs)

    return policy


def score(metrics: dict) -> float:
    """Lower is better: RMS centring error in 30 px units plus RMS distance error in 0.3 m units
    (each costs about 1 reward per step at that size), plus 10 per failed episode fraction."""
    return metrics["rms_e_x_px"] / 30.0 + metrics["rms_e_d_m"] / 0.3 + 10.0 * (1.0 - metrics["success_rate"])


def tune(env, grid: dict[str, tuple[float, ...]], num_episodes: int = 256, seed: int = 1):
    """Coordinate search over `grid` (field -> candidate values), one field at a time, twice.

    Episodes use `seed`, not the evaluation seed 0, so the tuned gains are not fitted to the
    evaluation episodes. Returns (best gains, best score, [(gains, score), ...] tried).
    """
    from train.evaluate import evaluate

    best = PDGains()
    best_score = score(evaluate(env, make_pd_policy(best), num_episodes, seed))
    tried = [(best, best_score)]
    for _ in range(2):
        for name, values in grid.items():
            for value in values:
                gains = best.replace(**{name: value})
                s = score(evaluate(env, make_pd_policy(gains), num_episodes, seed))
                tried.append((gains, s))
                if s < best_score:
                    best, best_score = gains, s
    return best, best_score, tried


TUNE_GRID = {
    "kp_x": (0.002, 0.004, 0.008, 0.012, 0.016, 0.024),
    "kd_x": (0.0, 2.5e-4, 5e-4, 1e-3, 2e-3),
    "kp_d": (0.6, 1.2, 2.2, 3.0, 4.0),
    "kd_d": (0.0, 0.15, 0.3, 0.6),
    "v_ff": (0.3, 0.5, 0.6, 0.7),
}


def main(argv=None) -> None:
    import argparse
    import dataclasses

    from jaxnav.env import make_env

    parser = argparse.ArgumentParser(prog="python -m train.pd", description="Tune the PD expert's gains.")
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--episodes", type=int, default=256, help="episodes per candidate")
    args = parser.parse_args(argv)
    best, best_score, tried = tune(make_env(args.scenario), TUNE_GRID, args.episodes)
    print(f"tried {len(tried)} gain sets; default score {tried[0][1]:.4f}, best {best_score:.4f}")
    print({k: v for k, v in dataclasses.asdict(best).items() if k in TUNE_GRID})


if __name__ == "__main__":
    main()
