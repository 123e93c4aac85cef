"""The pedestrian walks the scenario's smoothed path by arc length (docs/world.md: Pedestrian), at the
paper's constant speed or by a per-episode speed profile (`Walk`)."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import checks
from jaxnav.scenario import MAX_WALK_SPEED
from jaxnav.world import path_rows


@struct.dataclass
class PersonParams:
    """The followed person's body and walk; `Params.person`. The speed's default is the scenario's."""

    ped_speed: float = 0.7  # m/s
    ped_radius: float = 0.25  # m, as the LIDAR and the depth camera see it
    ped_half_width: float = 0.25  # m, half the body's width for the camera box
    ped_height: float = 1.75  # m
    ped_stride: float = 1.0  # m walked per gait cycle
    # When EnvConfig.motion is "varied" (`sample_walk`)
    ped_speed_range: tuple = (0.3, 0.9)  # m/s, the episode's base speed
    ped_speed_max: float = 0.9  # m/s, a varied walk's top speed: below the robot's v_max, so it can catch up
    ped_swing: float = 0.3  # the speed swings by up to this fraction of the base, over 8-20 s
    ped_pause_prob: float = 0.5  # each of the PAUSES pauses happens with this probability
    ped_pause_s: tuple = (1.0, 4.0)  # s, a pause's length

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, pairs=("ped_speed_range", "ped_pause_s"),
                      positive=("ped_radius", "ped_half_width", "ped_height", "ped_stride"),
                      fractions=("ped_swing", "ped_pause_prob"))
        walking = f"a walking speed in [0, {MAX_WALK_SPEED:g}] m/s"
        checks.need(self, "ped_speed", 0 <= self.ped_speed <= MAX_WALK_SPEED, walking)
        lo, hi = self.ped_speed_range
        checks.need(self, "ped_speed_range", 0 < lo and hi <= MAX_WALK_SPEED, f"speeds in (0, {MAX_WALK_SPEED:g}] m/s")
        checks.need(self, "ped_speed_max", 0 < self.ped_speed_max <= MAX_WALK_SPEED,
                    f"a walking speed in (0, {MAX_WALK_SPEED:g}] m/s")
        checks.need(self, "ped_pause_s", self.ped_pause_s[0] >= 0, "non-negative pause lengths [s]")


class Pedestrian(NamedTuple):
    xy: jnp.ndarray  # (2,) [m] position on the floor
    heading: jnp.ndarray  # () [rad] walking direction
    velocity: jnp.ndarray  # (2,) [m/s] world frame
    gait_phase: jnp.ndarray  # () [rad] in [0, 2 pi), one gait cycle per `stride` metres
    at_end: jnp.ndarray  # () bool, reached the end of the path


def locate(world, s: jnp.ndarray, speed: float, stride: float) -> Pedestrian:
    """The pedestrian at arc length s [m] along the path (clamped to the path's ends)."""
    s = jnp.clip(s, 0.0, world.path_length)
    f = s / world.path_ds
    last = world.path_xy.shape[-2] - 1
    i = jnp.clip(jnp.floor(f).astype(jnp.int32), 0, last - 1)
    frac = jnp.clip(f - i, 0.0, 1.0)
    xy, heads = path_rows(world, jnp.stack([i, i + 1]))
    xy = xy[0] * (1 - frac) + xy[1] * frac
    dh = (heads[1] - heads[0] + jnp.pi) % (2 * jnp.pi) - jnp.pi
    heading = heads[0] + frac * dh
    at_end = s >= world.path_length
    moving = jnp.where(at_end, 0.0, speed)
    velocity = moving * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    phase = (2 * jnp.pi * s / stride) % (2 * jnp.pi)
    return Pedestrian(xy, heading, velocity, phase, at_end)


PAUSES = 3  # pause slots per episode (each used or not)
RAMP_S = 1.0  # s to slow down to a stop, and as long to get going again
_NEVER = 1e9  # s, the start of an unused pause


class Walk(NamedTuple):
    """One episode's walking speed over time: a base speed with a slow sinusoidal swing, and up to
    PAUSES pauses, each ramped down and up over RAMP_S (slowing, stopping, starting again)."""

    base: jnp.ndarray  # () m/s
    swing: jnp.ndarray  # () relative amplitude of the swing (0: none)
    period: jnp.ndarray  # () s, of the swing
    phase: jnp.ndarray  # () rad
    pause_at: jnp.ndarray  # (PAUSES,) s, when each pause starts (_NEVER: unused)
    pause_len: jnp.ndarray  # (PAUSES,) s


def constant_walk(speed) -> Walk:
    """The paper's walk: `speed` m/s throughout."""
    return Walk(base=jnp.asarray(speed, jnp.float32), swing=jnp.zeros(()), period=jnp.ones(()), phase=jnp.zeros(()),
                pause_at=jnp.full(PAUSES, _NEVER), pause_len=jnp.zeros(PAUSES))


def sample_walk(key, speed_range, swing_max, pause_prob, pause_s, horizon_s, speed_max=float("inf")) -> Walk:
    """A random walk profile: base speed uniform in `speed_range` (m/s), swing uniform up to
    `swing_max`, period 8-20 s; each pause slot used with probability `pause_prob`, starting
    uniformly in [5 s, horizon_s], lasting uniformly in `pause_s` (s). The walk never exceeds
    `speed_max` (m/s): the base is at most that, and the swing at most what keeps its peaks there."""
    u = jax.random.uniform(key, (4 + 3 * PAUSES,))
    base = jnp.minimum(speed_range[0] + (speed_range[1] - speed_range[0]) * u[0], speed_max)
    swing = jnp.minimum(swing_max * u[1], jnp.maximum(speed_max / base - 1.0, 0.0))
    used = u[4:4 + PAUSES] < pause_prob
    at = 5.0 + (horizon_s - 5.0) * u[4 + PAUSES:4 + 2 * PAUSES]
    length = pause_s[0] + (pause_s[1] - pause_s[0]) * u[4 + 2 * PAUSES:]
    return Walk(base=base, swing=swing, period=8.0 + 12.0 * u[2], phase=2 * jnp.pi * u[3],
                pause_at=jnp.where(used, at, _NEVER), pause_len=length)


def walk_speed(walk: Walk, t) -> jnp.ndarray:
    """() m/s at time t [s] since the episode began: a pure function of t and the profile."""
    v = walk.base * (1.0 + walk.swing * jnp.sin(2 * jnp.pi * t / walk.period + walk.phase))
    before = (walk.pause_at - t) / RAMP_S  # > 1: more than a ramp before the pause
    after = (t - walk.pause_at - walk.pause_len) / RAMP_S  # > 1: more than a ramp after it
    gate = jnp.prod(jnp.clip(jnp.maximum(before, after), 0.0, 1.0))
    return jnp.maximum(v, 0.0) * gate


def reach(walk: Walk, seconds, samples: int = 240) -> jnp.ndarray:
    """() m the walk covers in its first `seconds` (the mean of `samples` speeds, midpoint rule)."""
    t = (jnp.arange(samples) + 0.5) * (seconds / samples)
    return jnp.mean(jax.vmap(lambda ti: walk_speed(walk, ti))(t)) * seconds


def positions(world, s) -> jnp.ndarray:
    """(..., 2) positions on the path at arc lengths `s` (...) [m] (speed and gait play no part)."""
    s = jnp.asarray(s, jnp.float32)
    flat = jax.vmap(lambda x: locate(world, x, 0.0, 1.0).xy)(s.reshape(-1))
    return flat.reshape(*s.shape, 2)
