"""Other pedestrians: a crowd that walks the map by the social force model (docs/world.md: Crowd).

Each of the N others walks a lane of the scenario's route (the path the followed person walks,
which every map keeps clear of walls): a lateral offset of its own, a direction of its own (with
or against the followed person), a desired speed of its own, turning round at the route's ends.
It steers toward a point LOOKAHEAD_M ahead on its lane and is pushed by the others, the followed
person, the robot and the walls and obstacles near it, as in Helbing and Molnar (1995), "Social
force model for pedestrian dynamics", Phys. Rev. E 51, 4282:

  dv/dt = (v0 e - v) / tau + sum_b w(phi_b) (V0 / sigma) exp(-b / sigma) n_b + sum_W (U0 / R) exp(-d_W / R) n_W

with the paper's tau = 0.5 s, V0 = 2.1 m^2/s^2, sigma = 0.3 m, U0 = 10 m^2/s^2, R = 0.2 m, a
view cone of 2 phi = 200 deg outside which a push counts c = 0.5, and speeds capped at 1.3 v0.
Ours: the distance b is between the bodies' surfaces (circles; the paper uses ellipses that
stretch with the step), and after each step bodies that still overlap (each other, the followed
person, the robot, an obstacle) are moved apart along the line between them, so no two bodies
ever overlap (soft forces alone let a dense crowd interpenetrate).

Functions take one episode's crowd, (N,) or (N, 2) arrays; `jaxnav.env` vmaps them with the rest.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxnav import world as worlds
from jaxnav.world import path_rows

LOOKAHEAD_M = 1.5  # m ahead on the lane that a person steers toward
SPEED_CAP = 1.3  # a person walks at most this times its desired speed (Helbing and Molnar)
SEPARATION_ITERATIONS = 2  # rounds of moving overlapping bodies apart per step
_TINY = 1e-6


class Crowd(NamedTuple):
    """N other pedestrians (one episode)."""

    xy: jnp.ndarray  # (N, 2) m, positions
    velocity: jnp.ndarray  # (N, 2) m/s, world frame
    s: jnp.ndarray  # (N,) m, arc length of the route point each is level with
    direction: jnp.ndarray  # (N,) +1 walks the route forward, -1 backward
    lane: jnp.ndarray  # (N,) m, lateral offset from the route (left positive)
    speed: jnp.ndarray  # (N,) m/s, desired speed v0
    gait_phase: jnp.ndarray  # (N,) rad, for the renderer

    @property
    def heading(self) -> jnp.ndarray:
        """(N,) rad, walking direction (the lane's where standing)."""
        return jnp.arctan2(self.velocity[:, 1], self.velocity[:, 0])


def _lane_point(world, s, lane):
    """Points (N, 2) at arc lengths s (N,) along the route, offset `lane` (N,) to its left, and the
    route's unit tangents (N, 2) there."""
    s = jnp.clip(s, 0.0, world.path_length)
    last = world.path_xy.shape[-2] - 1
    i = jnp.clip(jnp.round(s / world.path_ds).astype(jnp.int32), 0, last)
    xy, heading = path_rows(world, i)
    tangent = jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
    normal = jnp.stack([-tangent[:, 1], tangent[:, 0]], -1)
    return xy + lane[:, None] * normal, tangent


def _nearest_obstacle(world, xy, radius):
    """For each person (N, 2): the distance (N,) from its body's surface to the nearest wall or
    obstacle [m] (negative: overlapping) and the unit direction (N, 2) away from it. The nearest
    only, as Helbing and Molnar's border term (a cell's lists repeat entries as padding)."""
    gx, gy = world.cell_segments.shape[-4:-2]
    ix = jnp.clip((xy[:, 0] / world.cell_size).astype(jnp.int32), 0, gx - 1)
    iy = jnp.clip((xy[:, 1] / world.cell_size).astype(jnp.int32), 0, gy - 1)
    seg, circ = jax.vmap(lambda i, j: worlds.cells(world, i, j))(ix, iy)  # (N, K, 4), (N, Kc, 3)
    a, e = seg[..., :2], seg[..., 2:] - seg[..., :2]
    p = xy[:, None, :]
    t = jnp.clip(jnp.sum((p - a) * e, -1) / jnp.maximum(jnp.sum(e * e, -1), _TINY), 0.0, 1.0)
    away = jnp.concatenate([p - (a + t[..., None] * e), p - circ[..., :2]], -2)  # (N, K + Kc, 2)
    centre = jnp.sqrt(jnp.sum(away**2, -1))
    d = centre - jnp.concatenate([jnp.zeros(seg.shape[:2]), circ[..., 2]], -1) - radius
    nearest = jnp.min(d, -1)
    pick = (d <= nearest[:, None]).astype(d.dtype)  # one-hot but for exact ties: no gathers (slow on CPU)
    direction = jnp.sum((pick / jnp.maximum(centre, _TINY))[..., None] * away, 1)
    direction = direction / jnp.maximum(jnp.sqrt(jnp.sum(direction**2, -1)), _TINY)[:, None]
    return nearest, direction


def init(world, key: jax.Array, count: int, params, avoid_xy: jnp.ndarray) -> Crowd:
    """`count` others at random places along the route, in random lanes and directions, at random
    desired speeds, none overlapping each other, `avoid_xy` (M, 2) (the followed person and the
    robot, each within `params.crowd_radius + params.robot_radius` counted) or an obstacle."""
    key_s, key_lane, key_dir, key_speed, key_phase = jax.random.split(key, 5)
    s = jax.random.uniform(key_s, (count,)) * world.path_length
    lane = (2.0 * jax.random.uniform(key_lane, (count,)) - 1.0) * params.crowd_lane
    direction = jnp.where(jax.random.bernoulli(key_dir, 0.5, (count,)), 1.0, -1.0)
    lo, hi = params.crowd_speed_range
    speed = lo + (hi - lo) * jax.random.uniform(key_speed, (count,))
    xy, _ = _lane_point(world, s, lane)
    # Where the lane runs too close to a wall for a body, walk the route itself (kept clear of walls).
    d, _ = _nearest_obstacle(world, xy, params.crowd_radius)
    on_route, _ = _lane_point(world, s, jnp.zeros_like(lane))
    cramped = d < 0.05
    xy = jnp.where(cramped[:, None], on_route, xy)
    lane = jnp.where(cramped, 0.0, lane)
    crowd = Crowd(xy, jnp.zeros((count, 2)), s, direction, lane, speed,
                  2 * jnp.pi * jax.random.uniform(key_phase, (count,)))
    for _ in range(4):
        crowd = separate(crowd, params, avoid_xy, _nearest_obstacle(world, crowd.xy, params.crowd_radius) + (crowd.xy,),
                         iterations=2)
    return crowd


def separate(crowd: Crowd, params, others_xy: jnp.ndarray, wall, iterations: int = SEPARATION_ITERATIONS) -> Crowd:
    """Moves overlapping bodies apart: each pair of the crowd half each way, a person off
    `others_xy` (M, 2) (the followed person first, then the robot: not moved) and off its nearest
    wall or obstacle. A few rounds; what a round leaves is left to the next step's forces.

    Args:
      wall: (gap (N,), away (N, 2), at (N, 2)): `_nearest_obstacle` at positions `at`; the gap
        elsewhere is taken along `away` (exact for a flat face), so a round needs no lookup.
    """
    gap0, away, at = wall
    r = params.crowd_radius
    other_r = jnp.concatenate([jnp.full(others_xy.shape[0] - 1, params.ped_radius), jnp.array([params.robot_radius])])
    n = crowd.xy.shape[0]
    xy = crowd.xy
    for _ in range(iterations):
        diff = xy[:, None, :] - xy[None, :, :]  # (N, N, 2) from j to i
        dist = jnp.sqrt(jnp.sum(diff**2, -1) + jnp.eye(n))
        depth = jnp.where(jnp.eye(n, dtype=bool), 0.0, jnp.maximum(2 * r - dist, 0.0))
        xy = xy + jnp.sum(0.5 * depth[..., None] * diff / dist[..., None], 1)
        diff = xy[:, None, :] - others_xy[None, :, :]  # (N, M, 2)
        dist = jnp.sqrt(jnp.sum(diff**2, -1))
        depth = jnp.maximum(r + other_r[None, :] - dist, 0.0)
        xy = xy + jnp.sum(depth[..., None] * diff / jnp.maximum(dist, _TINY)[..., None], 1)
        gap = gap0 + jnp.sum((xy - at) * away, -1)
        xy = xy + jnp.maximum(-gap, 0.0)[:, None] * away
    return crowd._replace(xy=xy)


def _social(diff, dist, heading_xy, params):
    """Helbing and Molnar's repulsion (N, 2) from bodies at `diff` (N, M, 2) = me - them, surface
    distances `dist` (N, M), for people walking along unit `heading_xy` (N, 2)."""
    n_away = diff / jnp.maximum(jnp.sqrt(jnp.sum(diff**2, -1)), _TINY)[..., None]
    push = params.sf_v0 / params.sf_sigma * jnp.exp(-jnp.maximum(dist, 0.0) / params.sf_sigma)
    # In view when the other is within phi of the walking direction: cos(angle to them) >= cos(phi).
    seen = -jnp.sum(n_away * heading_xy[:, None, :], -1) >= jnp.cos(params.sf_view / 2)
    weight = jnp.where(seen, 1.0, params.sf_behind)
    return jnp.sum((weight * push)[..., None] * n_away, 1)


def step(world, crowd: Crowd, params, others_xy: jnp.ndarray) -> Crowd:
    """One control period `params.dt` of the social force model, then `separate`.

    Args:
      others_xy: (M, 2) m, the followed person then the robot: they push and are not pushed.
    """
    r, dt = params.crowd_radius, params.dt
    target, tangent = _lane_point(world, crowd.s + crowd.direction * LOOKAHEAD_M, crowd.lane)
    to_target = target - crowd.xy
    e = to_target / jnp.maximum(jnp.sqrt(jnp.sum(to_target**2, -1)), _TINY)[:, None]
    force = (crowd.speed[:, None] * e - crowd.velocity) / params.sf_tau

    n = crowd.xy.shape[0]
    diff = crowd.xy[:, None, :] - crowd.xy[None, :, :]
    dist = jnp.sqrt(jnp.sum(diff**2, -1)) - 2 * r
    dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, dist)
    other_r = jnp.concatenate([jnp.full(others_xy.shape[0] - 1, params.ped_radius), jnp.array([params.robot_radius])])
    diff_o = crowd.xy[:, None, :] - others_xy[None, :, :]
    dist_o = jnp.sqrt(jnp.sum(diff_o**2, -1)) - r - other_r[None, :]
    force += _social(jnp.concatenate([diff, diff_o], 1), jnp.concatenate([dist, dist_o], 1), e, params)
    d, away = _nearest_obstacle(world, crowd.xy, r)
    force += (params.sf_u0 / params.sf_r * jnp.exp(-jnp.maximum(d, 0.0) / params.sf_r))[:, None] * away

    velocity = crowd.velocity + force * dt
    speed = jnp.sqrt(jnp.sum(velocity**2, -1))
    cap = SPEED_CAP * crowd.speed
    velocity = velocity * jnp.minimum(1.0, cap / jnp.maximum(speed, _TINY))[:, None]
    moved = separate(crowd._replace(xy=crowd.xy + velocity * dt), params, others_xy, (d, away, crowd.xy))
    velocity = (moved.xy - crowd.xy) / dt  # what the body did, pushes apart included
    # Progress along the lane: the part of the motion along the route, in the walking direction.
    ahead = jnp.maximum(crowd.direction * jnp.sum(velocity * tangent, -1), 0.0)
    s = crowd.s + crowd.direction * ahead * dt
    turn = ((s >= world.path_length) & (crowd.direction > 0)) | ((s <= 0.0) & (crowd.direction < 0))
    walked = jnp.sqrt(jnp.sum((moved.xy - crowd.xy) ** 2, -1))
    return moved._replace(velocity=velocity, s=jnp.clip(s, 0.0, world.path_length),
                          direction=jnp.where(turn, -crowd.direction, crowd.direction),
                          gait_phase=(crowd.gait_phase + 2 * jnp.pi * walked / params.ped_stride) % (2 * jnp.pi))


def circles(crowd: Crowd, radius) -> jnp.ndarray:
    """(N, 3) x, y, radius: the crowd as the LIDAR, the cameras and the collision check see it."""
    return jnp.concatenate([crowd.xy, jnp.full((crowd.xy.shape[0], 1), radius)], -1)
