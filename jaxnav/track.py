"""A track of the followed person: a constant-velocity Kalman filter in the robot's frame.

Fed by what the robot reads each control period (its speeds, the taken box's centre column and
the depth there), it carries the person's position and velocity (x forward, y left, m and m/s)
with their covariance. Each period it first moves the track by the robot's own motion and the
person's velocity (coasting while the person is hidden, its uncertainty growing), then takes
the box:

- whole (position from the depth and the column) when it falls inside the track's gate;
- by its bearing only, moving the position and not the velocity, when the depth disagrees with
  the track but the column does not (a depth read off the person's body, the wall behind them),
  `TrackParams.bearing_run` boxes in a row at most (more are someone crossing the line of sight);
- not at all otherwise (another person's box), unless the track has coasted longer than
  `TrackParams.restart_s`: then it starts afresh at the box.

The policy sees its estimate (`features`): range, bearing, range rate, position uncertainty and
time since the last box taken. One code for JAX (the env, under jit) and NumPy (the robot): every
function takes the array module `xp` (`jax.numpy` or `numpy`), and the module imports NumPy
alone, so `train.export` ships it beside the actor as it is.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

FEATURES = ("track_range", "track_bearing", "track_range_rate", "track_sigma", "track_since")  # m, rad, m/s, m, s


@dataclasses.dataclass(frozen=True)
class TrackParams:
    """The filter's noise and gates; `Params.tracking` (a pytree: `jaxnav.env` registers it)."""

    accel_sigma: float = 0.5  # m/s^2, the person's unmodelled acceleration (white, per axis); chosen on
    # the training maps among others (docs/world.md#the-tracks-gate)
    depth_floor: float = 0.05  # m, the depth's error at any range, beside the camera's own (depth_noise_2m)
    box_sigma_px: float = 6.0  # px, the box centre's error
    init_speed_sigma: float = 1.0  # m/s, the velocity's uncertainty when a track starts
    gate: float = 13.8  # chi-square, 2 dof (99.9 %): a box within it is taken whole
    bearing_gate: float = 10.8  # chi-square, 1 dof (99.9 %): a box whose depth is off, by its bearing
    bearing_run: int = 3  # boxes taken by their bearing at most between two taken whole: more are someone else's
    restart_s: float = 2.5  # s coasting after which a box outside the gate starts the track afresh

    def replace(self, **changes) -> TrackParams:
        return dataclasses.replace(self, **changes)

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        from jaxnav import checks

        checks.fields(self, positive=tuple(f.name for f in dataclasses.fields(self) if f.name != "bearing_run"))
        checks.need(self, "bearing_run", isinstance(self.bearing_run, int) and self.bearing_run >= 0,
                    "a non-negative integer (boxes)")


class Geometry(NamedTuple):
    """What the filter needs of the robot and its cameras (`jaxnav.env.track_geometry`)."""

    fx: float  # px, the event camera's focal length
    cx: float  # px, its principal column
    ped_radius: float  # m, the person's body: the depth reads its front
    depth_noise_2m: float  # m, the depth camera's error at 2 m (growing with the square of the range)
    dt: float  # s, the control period


class TrackState(NamedTuple):
    mean: object  # (4,) x, y [m], vx, vy [m/s] of the person in the robot's frame
    cov: object  # (4, 4)
    since: object  # () int, control periods since a box was last taken (0: this one)
    by_bearing: object  # () int, boxes taken by their bearing only since one was last taken whole


def _mm(a, b):
    """a @ b for the filter's small matrices and vectors, as sums of products, which XLA fuses into
    the step; `@` under vmap is a batch of 4 x 4 dots that it does not (the step with the track 3x
    slower)."""
    if b.ndim == 1:
        return (a * b).sum(-1)
    if a.ndim == 1:
        return (a[:, None] * b).sum(0)
    return (a[:, :, None] * b[None, :, :]).sum(1)


def _measured(geo: Geometry, x_box, d_ped):
    """The person's centre (x, y) [m] in the robot's frame from a box column and its depth."""
    x = d_ped + geo.ped_radius
    return x, x * (geo.cx - x_box) / geo.fx


def _meas_cov(tp: TrackParams, geo: Geometry, x, d_ped):
    sd = tp.depth_floor + geo.depth_noise_2m * (d_ped / 2.0) ** 2
    sy = x * tp.box_sigma_px / geo.fx
    return sd * sd, sy * sy


def init(xp, tp: TrackParams, geo: Geometry, x_box, d_ped) -> TrackState:
    """A track starting at the box (`x_box` px, `d_ped` m), standing still as far as it knows."""
    x, y = _measured(geo, x_box, d_ped)
    vx, vy = _meas_cov(tp, geo, x, d_ped)
    s2 = tp.init_speed_sigma ** 2
    zero = 0.0 * x
    cov = xp.stack([xp.stack([vx, zero, zero, zero]), xp.stack([zero, vy, zero, zero]),
                    xp.stack([zero, zero, zero + s2, zero]), xp.stack([zero, zero, zero, zero + s2])])
    return TrackState(xp.stack([x, y, zero, zero]), cov, xp.zeros((), xp.int32), xp.zeros((), xp.int32))


def predict(xp, tp: TrackParams, geo: Geometry, state: TrackState, v, w) -> TrackState:
    """The track one period on: the person walks on at their velocity, the robot drives at
    (v m/s, w rad/s) as `jaxnav.robot.integrate` moves it, and the frame turns with the robot."""
    dt = geo.dt
    dtheta = w * dt
    chord = v * dt * xp.sinc(dtheta / (2 * math.pi))
    dx, dy = chord * xp.cos(0.5 * dtheta), chord * xp.sin(0.5 * dtheta)
    c, s = xp.cos(dtheta), xp.sin(dtheta)  # world-fixed vectors into the turned frame: rotation by -dtheta
    zero = 0.0 * c
    x, y, vx, vy = (state.mean[i] for i in range(4))
    px, py = x + vx * dt - dx, y + vy * dt - dy
    mean = xp.stack([c * px + s * py, -s * px + c * py, c * vx + s * vy, -s * vx + c * vy])
    f = xp.stack([xp.stack([c, s, c * dt, s * dt]), xp.stack([-s, c, -s * dt, c * dt]),
                  xp.stack([zero, zero, c, s]), xp.stack([zero, zero, -s, c])])
    q = tp.accel_sigma ** 2
    qp, qc, qv = q * dt ** 4 / 4, q * dt ** 3 / 2, q * dt ** 2
    noise = xp.asarray([[qp, 0, qc, 0], [0, qp, 0, qc], [qc, 0, qv, 0], [0, qc, 0, qv]], dtype=state.cov.dtype)
    return state._replace(mean=mean, cov=_mm(_mm(f, state.cov), f.T) + noise)


def update(xp, tp: TrackParams, geo: Geometry, state: TrackState, detected, x_box, d_ped) -> tuple[TrackState, object]:
    """The track after the period's box (if `detected`): taken whole, by its bearing, or not
    (see the module docstring). Returns the new state and how the box was taken: 2 whole,
    1 by its bearing, 0 not (or none), 3 a restart."""
    m, p = state.mean, state.cov
    zx, zy = _measured(geo, x_box, d_ped)
    rx, ry = _meas_cov(tp, geo, zx, d_ped)
    # Whole: z = (x, y), H = [I 0].
    s00, s01, s11 = p[0, 0] + rx, p[0, 1], p[1, 1] + ry
    det = s00 * s11 - s01 * s01
    nx, ny = zx - m[0], zy - m[1]
    d2 = (s11 * nx * nx - 2 * s01 * nx * ny + s00 * ny * ny) / det
    sinv = xp.stack([xp.stack([s11, -s01]), xp.stack([-s01, s00])]) / det
    gain = _mm(p[:, :2], sinv)  # (4, 2)
    whole_mean = m + _mm(gain, xp.stack([nx, ny]))
    whole_cov = p - _mm(gain, p[:2, :])
    # By bearing: z = atan2(y, x), linearised at the track.
    r2 = xp.maximum(m[0] * m[0] + m[1] * m[1], 1e-6)
    h = xp.stack([-m[1] / r2, m[0] / r2, 0.0 * r2, 0.0 * r2])
    hph = _mm(_mm(h, p), h)
    sb = hph + (tp.box_sigma_px / geo.fx) ** 2
    nb = xp.arctan2(geo.cx - x_box, geo.fx) - xp.arctan2(m[1], m[0])
    nb = (nb + math.pi) % (2 * math.pi) - math.pi
    # The bearing moves the position only: a box on someone crossing the person's line of sight
    # would otherwise lend the track their velocity. Joseph's form keeps the covariance right
    # for that gain.
    kb = _mm(p, h) / sb * xp.asarray([1.0, 1.0, 0.0, 0.0], dtype=p.dtype)
    bearing_mean = m + kb * nb
    a = xp.eye(4, dtype=p.dtype) - kb[:, None] * h[None, :]
    bearing_cov = _mm(_mm(a, p), a.T) + (sb - hph) * kb[:, None] * kb[None, :]
    fresh = init(xp, tp, geo, x_box, d_ped)

    whole = detected & (d2 < tp.gate)
    bearing = detected & ~whole & (nb * nb / sb < tp.bearing_gate) & (state.by_bearing < tp.bearing_run)
    restart = detected & ~whole & ~bearing & (state.since * geo.dt > tp.restart_s)
    mean = xp.where(whole, whole_mean, xp.where(bearing, bearing_mean, xp.where(restart, fresh.mean, m)))
    cov = xp.where(whole, whole_cov, xp.where(bearing, bearing_cov, xp.where(restart, fresh.cov, p)))
    taken = whole | bearing | restart
    since = xp.where(taken, 0, state.since + 1).astype(xp.int32)
    how = xp.where(whole, 2, xp.where(bearing, 1, xp.where(restart, 3, 0)))
    by_bearing = xp.where(whole | restart, 0, state.by_bearing + bearing).astype(xp.int32)
    return TrackState(mean, cov, since, by_bearing), how


def step(xp, tp: TrackParams, geo: Geometry, state: TrackState, v, w, detected, x_box, d_ped):
    """`predict` by the robot's speeds, then `update` with the period's box."""
    return update(xp, tp, geo, predict(xp, tp, geo, state, v, w), detected, x_box, d_ped)


def column(xp, geo: Geometry, state: TrackState):
    """() px: the image column where the track puts the person's centre (what association gates on)."""
    x = xp.maximum(state.mean[0], 0.05)
    return geo.cx - geo.fx * state.mean[1] / x


def column_sigma(xp, tp: TrackParams, geo: Geometry, state: TrackState):
    """() px: the spread of the next box's column about `column`: the track's position
    uncertainty seen through the camera, and the box's own error."""
    x = xp.maximum(state.mean[0], 0.05)
    jx, jy = geo.fx * state.mean[1] / (x * x), -geo.fx / x
    p = state.cov
    var = jx * jx * p[0, 0] + 2 * jx * jy * p[0, 1] + jy * jy * p[1, 1]
    return xp.sqrt(var + tp.box_sigma_px ** 2)


def features(xp, geo: Geometry, state: TrackState):
    """(5,) what the policy sees of the track (FEATURES): range [m] to the person's centre,
    bearing [rad], range rate [m/s], position uncertainty [m] (the root of the position
    covariance's trace) and time since a box was last taken [s]."""
    x, y, vx, vy = (state.mean[i] for i in range(4))
    r = xp.sqrt(x * x + y * y)
    rate = (x * vx + y * vy) / xp.maximum(r, 1e-6)
    sigma = xp.sqrt(state.cov[0, 0] + state.cov[1, 1])
    return xp.stack([r, xp.arctan2(y, x), rate, sigma, state.since * geo.dt])
