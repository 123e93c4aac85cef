"""Reward and termination (paper Sec. 4.6 and 4.8; docs/world.md: Reward, Termination)."""

import enum

import jax.numpy as jnp


class Cause(enum.IntEnum):
    """Why an episode ended; RUNNING while it goes on. Recorded in the env state."""

    RUNNING = 0
    PATH_END = 1  # the pedestrian reached the end of the path (success)
    LOST = 2  # the pedestrian was not detected for more than `lost_time`
    TOO_FAR = 3  # d_ped > d_ped_max
    TOO_CLOSE = 4  # d_ped < d_ped_min
    COLLISION = 5  # d_obs <= d_col_min, or an obstacle inside the robot's collision radius
    TIME_LIMIT = 6  # truncation at `time_limit`: not a terminal state, learners bootstrap
    PERSON_COLLISION = 7  # a COLLISION where the nearest body is one of the others (a crowd; jaxnav.env.step)


def tracking_reward(params, x_box, d_ped, detected) -> jnp.ndarray:
    """r_eq = -k_dist e_d^2 - k_x / (1 + alpha e_d^2) e_x^2 (paper Eq. 6), or +r_success when
    |e_x| < success_px and |e_d| < success_m (paper Eq. 5, first case) on a step where the
    pedestrian is detected: held (stale) values never earn it (docs/world.md: Reward)."""
    e_x = x_box - params.x_target
    e_d = d_ped - params.d_target
    r_eq = -params.k_dist * e_d**2 - params.k_x / (1 + params.alpha * e_d**2) * e_x**2
    centred = detected & (jnp.abs(e_x) < params.success_px) & (jnp.abs(e_d) < params.success_m)
    return jnp.where(centred, params.r_success, r_eq)


def evaluate(params, x_box, d_ped, detected, d_obs, clearance, lost_steps, steps, at_end, d_band=None):
    """Reward and termination cause of one step, from what the robot observes.

    The paper's cases overlap only when the robot is centred and at 2 m while an obstacle is
    within d_col_min; here penalties win, so a terminal collision never pays +500.

    Args:
      params: env `Params`.
      x_box: () px, observed (held) box centre; d_ped: () m, observed (held) distance.
      detected: () bool, the pedestrian was detected at this step (x_box and d_ped are fresh).
      d_obs: () m, LIDAR's closest return; clearance: () m, closest obstacle in any direction.
      lost_steps: () steps since the last detection; steps: () steps since the episode began.
      at_end: () bool, the pedestrian reached the end of its path.
      d_band: () m, the true distance, or None (the default) to read the paper literally: the
        measured d_ped outside [d_ped_min, d_ped_max] pays r_fail and ends the episode. Given
        (the env's default, `EnvConfig.band`), the true distance decides both, and the tracking
        term sees the measured d_ped clipped to the band: a depth read that misses the body
        (a sensor glitch, while the person is in the band) costs at most k_dist (d_ped_max -
        d_target)^2, never more than failing.
    Returns:
      reward (), cause () int32 (a `Cause`).
    """
    collision = (d_obs <= params.d_col_min) | (clearance < params.robot_radius)
    if d_band is not None:
        d_ped = jnp.clip(d_ped, params.d_ped_min, params.d_ped_max)
    else:
        d_band = d_ped
    too_far = d_band > params.d_ped_max
    too_close = d_band < params.d_ped_min
    lost = lost_steps * params.dt > params.lost_time + 1e-6
    timeout = steps * params.dt >= params.time_limit - 1e-6
    cause = jnp.select(
        [collision, too_close, too_far, lost, at_end, timeout],
        [int(c) for c in (Cause.COLLISION, Cause.TOO_CLOSE, Cause.TOO_FAR, Cause.LOST,
                          Cause.PATH_END, Cause.TIME_LIMIT)],
        int(Cause.RUNNING),
    ).astype(jnp.int32)
    reward = jnp.where(
        collision | too_far | too_close,
        params.r_fail,
        jnp.where(lost, params.r_lost, tracking_reward(params, x_box, d_ped, detected)),
    )
    return reward, cause
