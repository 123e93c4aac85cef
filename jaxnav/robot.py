"""Pioneer 3-AT differential-drive kinematics (paper Sec. 3.3, Table 1)."""

import jax.numpy as jnp
from flax import struct

from jaxnav import checks


@struct.dataclass
class RobotParams:
    """The Pioneer 3-AT and its controller (paper Table 1); `Params.robot`."""

    dt: float = 0.1  # s, control period
    dv_max: float = 0.2  # m/s per step (2 m/s^2)
    dw_max: float = 0.5  # rad/s per step (5.24 rad/s^2, rounded as in the paper)
    v_min: float = 0.0  # m/s
    v_max: float = 1.0  # m/s
    w_max: float = 0.5  # rad/s
    robot_radius: float = 0.30  # m, collision radius for geometry checks

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, positive=("dt", "dv_max", "dw_max", "v_max", "w_max", "robot_radius"),
                      non_negative=("v_min",))
        checks.need(self, "v_max", self.v_max >= self.v_min, f"a number >= v_min ({self.v_min})")


def apply_action(vel: jnp.ndarray, action: jnp.ndarray, params: RobotParams) -> jnp.ndarray:
    """New (v, w) from the normalised action: increments (0.2 a1, 0.5 a2), then clipped.

    Args:
      vel: (2,) current v [m/s], w [rad/s].
      action: (2,) in [-1, 1]; values outside are clipped and NaN counts as 0.
      params: the robot's increment and speed limits.
    Returns:
      (2,) new v [m/s], w [rad/s] within the speed limits.
    """
    a = jnp.clip(jnp.where(jnp.isnan(action), 0.0, action), -1.0, 1.0)
    v = jnp.clip(vel[0] + params.dv_max * a[0], params.v_min, params.v_max)
    w = jnp.clip(vel[1] + params.dw_max * a[1], -params.w_max, params.w_max)
    return jnp.stack([v, w])


def integrate(pose: jnp.ndarray, vel: jnp.ndarray, dt: float) -> jnp.ndarray:
    """Exact unicycle motion over dt at constant (v, w): an arc of radius v/w (a line if w = 0).

    Args:
      pose: (3,) x [m], y [m], theta [rad].
      vel: (2,) v [m/s], w [rad/s].
    Returns:
      (3,) the pose after dt, theta wrapped to [-pi, pi).
    """
    v, w = vel[0], vel[1]
    dtheta = w * dt
    # Chord of the arc: length v dt sinc(dtheta/2), direction theta + dtheta/2 (exact, no 0/0).
    chord = v * dt * jnp.sinc(dtheta / (2 * jnp.pi))
    mid = pose[2] + 0.5 * dtheta
    theta = wrap_angle(pose[2] + dtheta)
    return jnp.stack([pose[0] + chord * jnp.cos(mid), pose[1] + chord * jnp.sin(mid), theta])


def wrap_angle(a: jnp.ndarray) -> jnp.ndarray:
    """Angle wrapped to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi
