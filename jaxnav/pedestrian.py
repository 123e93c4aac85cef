"""The pedestrian walks the scenario's smoothed path by arc length (SPEC: Scenario)."""

from typing import NamedTuple

import jax.numpy as jnp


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
    last = world.path_xy.shape[0] - 1
    i = jnp.clip(jnp.floor(f).astype(jnp.int32), 0, last - 1)
    frac = jnp.clip(f - i, 0.0, 1.0)
    xy = world.path_xy[i] * (1 - frac) + world.path_xy[i + 1] * frac
    dh = (world.path_heading[i + 1] - world.path_heading[i] + jnp.pi) % (2 * jnp.pi) - jnp.pi
    heading = world.path_heading[i] + frac * dh
    at_end = s >= world.path_length
    moving = jnp.where(at_end, 0.0, speed)
    velocity = moving * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    phase = (2 * jnp.pi * s / stride) % (2 * jnp.pi)
    return Pedestrian(xy, heading, velocity, phase, at_end)
