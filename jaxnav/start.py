"""Where an episode starts (paper Alg. 2: "Randomly initialize the robot's position"): the robot
behind the pedestrian, at a random distance, lateral offset and heading error, the pedestrian at a
random point of its path. The ranges default to the scenario's (`jaxnav.scenario.StartRegion`)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import checks, pedestrian, robot


@struct.dataclass
class StartParams:
    """The start's ranges, each (low, high); `Params.start`."""

    start_distance: tuple = (1.5, 2.5)  # m behind the pedestrian, along its path
    start_lateral: tuple = (-0.3, 0.3)  # m beside it (left positive)
    start_heading: tuple = (-0.2, 0.2)  # rad, the heading's error from facing the pedestrian
    start_fraction: tuple = (0.0, 0.6)  # of the path's length, where the pedestrian starts

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, pairs=("start_distance", "start_lateral", "start_heading", "start_fraction"))
        checks.need(self, "start_distance", self.start_distance[0] > 0, "positive distances [m]")
        checks.need(self, "start_fraction", 0 <= self.start_fraction[0] and self.start_fraction[1] <= 1,
                    "fractions within [0, 1]")
        checks.need(self, "start_heading", -math.pi <= self.start_heading[0] and self.start_heading[1] <= math.pi,
                    "angles within [-pi, pi] rad")


def _lerp(lo_hi, u):
    return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u


FINISH_S = 10.0  # s of the time limit left over when the person reaches the route's end at the latest


def sample_start(params, key: jax.Array, reach=None) -> tuple[jnp.ndarray, jnp.ndarray]:
    """A random start: the robot's pose (3,) and the pedestrian's arc length () on the env `Params`' map.

    Args:
      reach: m the person walks in the time limit less FINISH_S, or None (the paper's walk at a
        constant speed, which reaches the end of every route). A start farther than that from the
        route's end is moved forward to it, so that every episode can end at the route's end (a
        slow walk from early on a long route cannot, whatever the robot does)."""
    start, person = params.start, params.person
    u = jax.random.uniform(key, (4,))
    dist = _lerp(start.start_distance, u[0])
    lateral = _lerp(start.start_lateral, u[1])
    heading_err = _lerp(start.start_heading, u[2])
    length = params.world.path_length
    s0 = dist + _lerp(start.start_fraction, u[3]) * (length - dist)
    if reach is not None:
        s0 = jnp.maximum(s0, length - reach)
    behind = pedestrian.locate(params.world, s0 - dist, person.ped_speed, person.ped_stride)
    ahead = pedestrian.locate(params.world, s0, person.ped_speed, person.ped_stride)
    left = jnp.stack([-jnp.sin(behind.heading), jnp.cos(behind.heading)])
    xy = behind.xy + lateral * left
    facing = jnp.arctan2(ahead.xy[1] - xy[1], ahead.xy[0] - xy[0])
    return jnp.concatenate([xy, robot.wrap_angle(facing + heading_err)[None]]), s0
