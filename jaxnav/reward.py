"""Reward and termination (paper Sec. 4.6 and 4.8; docs/world.md: Reward, Termination)."""

import enum

import jax.numpy as jnp
from flax import struct

from jaxnav import checks


@struct.dataclass
class TaskParams:
    """The task's targets, reward and termination (paper Sec. 4.6, 4.8); `Params.task`."""

    x_target: float = 173.0  # px
    d_target: float = 2.0  # m
    d_ped_min: float = 1.0  # m
    d_ped_max: float = 3.0  # m
    d_col_min: float = 0.5  # m
    success_px: float = 1.0  # px, |e_x| below this and |e_d| below success_m pay r_success
    success_m: float = 0.1  # m
    r_success: float = 500.0
    r_fail: float = -500.0  # collision, d_ped out of [d_ped_min, d_ped_max]
    r_lost: float = -500.0  # pedestrian lost for more than lost_time
    k_dist: float = 10.0  # per m^2: |e_d| = 0.3 m costs 0.9 per step
    k_x: float = 1e-3  # per px^2: |e_x| = 30 px costs 0.9 per step
    alpha: float = 4.0  # per m^2: the centring weight halves at |e_d| = 0.5 m
    lost_time: float = 4.0  # s
    time_limit: float = 120.0  # s, truncation

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, positive=("d_ped_min", "d_ped_max", "success_px", "success_m", "lost_time", "time_limit"),
                      non_negative=("d_col_min", "k_dist", "k_x", "alpha"))
        checks.need(self, "d_ped_max", self.d_ped_max > self.d_ped_min, "more than d_ped_min")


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
    e_x = x_box - params.task.x_target
    e_d = d_ped - params.task.d_target
    r_eq = -params.task.k_dist * e_d**2 - params.task.k_x / (1 + params.task.alpha * e_d**2) * e_x**2
    centred = detected & (jnp.abs(e_x) < params.task.success_px) & (jnp.abs(e_d) < params.task.success_m)
    return jnp.where(centred, params.task.r_success, r_eq)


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
    collision = (d_obs <= params.task.d_col_min) | (clearance < params.robot.robot_radius)
    if d_band is not None:
        d_ped = jnp.clip(d_ped, params.task.d_ped_min, params.task.d_ped_max)
    else:
        d_band = d_ped
    too_far = d_band > params.task.d_ped_max
    too_close = d_band < params.task.d_ped_min
    lost = lost_steps * params.robot.dt > params.task.lost_time + 1e-6
    timeout = steps * params.robot.dt >= params.task.time_limit - 1e-6
    cause = jnp.select(
        [collision, too_close, too_far, lost, at_end, timeout],
        [int(c) for c in (Cause.COLLISION, Cause.TOO_CLOSE, Cause.TOO_FAR, Cause.LOST,
                          Cause.PATH_END, Cause.TIME_LIMIT)],
        int(Cause.RUNNING),
    ).astype(jnp.int32)
    reward = jnp.where(
        collision | too_far | too_close,
        params.task.r_fail,
        jnp.where(lost, params.task.r_lost, tracking_reward(params, x_box, d_ped, detected)),
    )
    return reward, cause
