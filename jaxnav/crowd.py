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

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import checks
from jaxnav import world as worlds
from jaxnav.scenario import MAX_WALK_SPEED
from jaxnav.world import path_rows

LOOKAHEAD_M = 1.5  # m ahead on the lane that a person steers toward
SPEED_CAP = 1.3  # a person walks at most this times its desired speed (Helbing and Molnar)
SEPARATION_ITERATIONS = 2  # rounds of moving overlapping bodies apart per step
PARK_M = 1000.0  # m: those absent this episode stand apart at (-PARK_M - 10 k, -PARK_M), out of every sensor's reach
MAX_BODY_M = 1.0  # m, the largest body radius accepted (each map's route is checked too: jaxnav.scenario.check_crowd)
MAX_LANE_M = 2.0  # m, the widest lane offset accepted
_TINY = 1e-6


@struct.dataclass
class CrowdParams:
    """The others' bodies, lanes and social forces, and the robot's association of its box among
    everyone's; `Params.others`. How many walk is static: `EnvConfig.crowd`."""

    crowd_radius: float = 0.25  # m, each other's body, as the followed person's
    crowd_lane: float = 0.6  # m, each walks a lane up to this far beside the route
    crowd_speed_range: tuple = (0.5, 1.3)  # m/s, each one's desired speed (ours)
    sf_tau: float = 0.5  # s, relaxation time toward the desired velocity (Helbing and Molnar)
    sf_v0: float = 2.1  # m^2/s^2, strength of the repulsion between people (V0)
    sf_sigma: float = 0.3  # m, its range
    sf_u0: float = 10.0  # m^2/s^2, strength of the repulsion of walls and obstacles (U0)
    sf_r: float = 0.2  # m, its range (R)
    sf_view: float = math.radians(200.0)  # rad, the view cone 2 phi: pushes from outside count sf_behind
    sf_behind: float = 0.5  # weight c of a push from outside the view cone
    # The robot's box: the one nearest the last, within a gate that opens while none is taken (ours; jaxnav.env.associate)
    assoc_gate_px: float = 50.0  # px, the gate right after a step with a box
    assoc_gate_growth_px: float = 25.0  # px added per step without one
    # With the person's track (EnvConfig.track), the gate instead: this many spreads of the column the
    # track predicts (jaxnav.track.column_sigma; 0: the growing gate above). Chosen on the training maps (docs/world.md).
    assoc_gate_sigmas: float = 12.0

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, pairs=("crowd_speed_range",), positive=("crowd_radius", "sf_tau", "sf_sigma", "sf_r", "sf_view"),
                      non_negative=("crowd_lane", "sf_v0", "sf_u0", "assoc_gate_px", "assoc_gate_growth_px",
                                    "assoc_gate_sigmas"),
                      fractions=("sf_behind",))
        lo, hi = self.crowd_speed_range
        checks.need(self, "crowd_speed_range", 0 < lo and hi <= MAX_WALK_SPEED, f"speeds in (0, {MAX_WALK_SPEED:g}] m/s")
        checks.need(self, "sf_view", self.sf_view <= 2 * math.pi, "at most 2 pi rad")
        checks.need(self, "crowd_radius", self.crowd_radius <= MAX_BODY_M, f"at most {MAX_BODY_M:g} m (a person's body)")
        checks.need(self, "crowd_lane", self.crowd_lane <= MAX_LANE_M, f"at most {MAX_LANE_M:g} m beside the route")


class Crowd(NamedTuple):
    """N other pedestrians (one episode)."""

    xy: jnp.ndarray  # (N, 2) m, positions
    velocity: jnp.ndarray  # (N, 2) m/s, world frame
    s: jnp.ndarray  # (N,) m, arc length of the route point each is level with
    direction: jnp.ndarray  # (N,) +1 walks the route forward, -1 backward
    lane: jnp.ndarray  # (N,) m, lateral offset from the route (left positive)
    speed: jnp.ndarray  # (N,) m/s, desired speed v0
    gait_phase: jnp.ndarray  # (N,) rad, for the renderer
    present: jnp.ndarray | None = None  # (N,) bool, walks this episode (EnvConfig.crowd_min); None: all do


def _lane_point(world, s, lane):
    """Points x, y (N,) at arc lengths s (N,) along the route, offset `lane` (N,) to its left, and
    the route's unit tangent tx, ty (N,) there, along the chord to the next point of the path table
    (no cos or sin: on this CPU they were 40 % of the crowd's step). Here and below x and y are
    apart: XLA's CPU code vectorises poorly over a trailing axis of 2 (as in jaxnav.lidar)."""
    s = jnp.clip(s, 0.0, world.path_length)
    last = world.path_xy.shape[-2] - 1
    i = jnp.clip(jnp.round(s / world.path_ds).astype(jnp.int32), 0, last)
    # The chord starts at most one point before the route's end (a pool's table pads on beyond it).
    end = jnp.clip(jnp.round(world.path_length / world.path_ds).astype(jnp.int32), 1, last)
    j = jnp.minimum(i, end - 1)
    a, _ = path_rows(world, j)
    b, _ = path_rows(world, j + 1)
    cx, cy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    norm = jnp.maximum(jnp.sqrt(cx * cx + cy * cy), _TINY)
    tx, ty = cx / norm, cy / norm
    px, py = jnp.where(i > j, b[:, 0], a[:, 0]), jnp.where(i > j, b[:, 1], a[:, 1])
    return px - lane * ty, py + lane * tx, tx, ty


def _nearest_obstacle(world, x, y, radius):
    """For each person at x, y (N,): the distance (N,) from its body's surface to the nearest wall
    or obstacle [m] (negative: overlapping) and the unit direction wx, wy (N,) away from it. The
    nearest only, as Helbing and Molnar's border term: of the two nearest its grid cell's centre
    (`World.cell_nearest`), one gather per person."""
    ix, iy = worlds.cell_index(world, x, y)
    near = jax.vmap(lambda i, j: worlds.nearest_obstacles(world, i, j))(ix, iy)  # (N, 2, 5)
    ax, ay, r = near[..., 0], near[..., 1], near[..., 4]
    ex, ey = near[..., 2] - ax, near[..., 3] - ay
    px, py = x[:, None], y[:, None]
    t = jnp.clip(((px - ax) * ex + (py - ay) * ey) / jnp.maximum(ex * ex + ey * ey, _TINY), 0.0, 1.0)
    dx, dy = px - ax - t * ex, py - ay - t * ey  # (N, 2) from the obstacle to the person
    centre = jnp.sqrt(dx * dx + dy * dy)
    d = centre - r - radius
    first = d[:, 0] <= d[:, 1]
    pick = lambda v: jnp.where(first, v[:, 0], v[:, 1])  # noqa: E731
    norm = jnp.maximum(pick(centre), _TINY)
    return pick(d), pick(dx) / norm, pick(dy) / norm


def _other_radii(params, m: int) -> jnp.ndarray:
    """(M,) radii of the bodies that push and are not pushed: the followed person(s), the robot last."""
    return jnp.concatenate([jnp.full(m - 1, params.person.ped_radius), jnp.array([params.robot.robot_radius])])


def init(world, key: jax.Array, count: int, params, avoid_xy: jnp.ndarray, clear_s: tuple = (0.0, 0.0)) -> Crowd:
    """`count` others at random places along the route, in random lanes and directions, at random
    desired speeds, none overlapping each other, `avoid_xy` (M, 2) (the followed person, then the
    robot) or an obstacle, and none on the stretch `clear_s` (lo, hi) [m] of the route (where
    the robot and the followed person start). The first ones start where the map's scenario says
    (`World.crowd_starts`: place and direction; their lane is their offset from the route there),
    moved only if someone stands there."""
    key_s, key_lane, key_dir, key_speed, key_phase = jax.random.split(key, 5)
    lo = jnp.clip(clear_s[0], 0.0, world.path_length)
    width = jnp.clip(clear_s[1], 0.0, world.path_length) - lo
    s = jax.random.uniform(key_s, (count,)) * (world.path_length - width)
    s = jnp.where(s >= lo, s + width, s)
    lane = (2.0 * jax.random.uniform(key_lane, (count,)) - 1.0) * params.others.crowd_lane
    direction = jnp.where(jax.random.bernoulli(key_dir, 0.5, (count,)), 1.0, -1.0)
    lo, hi = params.others.crowd_speed_range
    speed = lo + (hi - lo) * jax.random.uniform(key_speed, (count,))
    x, y, _, _ = _lane_point(world, s, lane)
    # Where the lane runs too close to a wall for a body, walk the route itself (kept clear of walls).
    d, _, _ = _nearest_obstacle(world, x, y, params.others.crowd_radius)
    cramped = d < 0.05
    lane = jnp.where(cramped, 0.0, lane)
    x, y, _, _ = _lane_point(world, s, lane)
    given = worlds.crowd_starts(world)  # (S, 5): x, y, direction (0: none), s, lane
    given = jnp.concatenate([given, jnp.zeros((max(count - given.shape[0], 0), 5))])[:count]
    placed = given[:, 2] != 0
    x, y = jnp.where(placed, given[:, 0], x), jnp.where(placed, given[:, 1], y)
    direction, s, lane = (jnp.where(placed, given[:, k], v) for k, v in ((2, direction), (3, s), (4, lane)))
    # Kept off the robot by more than the collision rule's reach, so that no episode begins as one.
    roomy = params.replace(robot=params.robot.replace(robot_radius=params.task.d_col_min + 0.3))
    for _ in range(4):
        d, wx, wy = _nearest_obstacle(world, x, y, params.others.crowd_radius)
        x, y = _separate(x, y, roomy, avoid_xy, (d, wx, wy, x, y), iterations=2)
    return Crowd(xy=jnp.stack([x, y], -1), velocity=jnp.zeros((count, 2)), s=s, direction=direction, lane=lane,
                 speed=speed, gait_phase=2 * jnp.pi * jax.random.uniform(key_phase, (count,)))


def _separate(x, y, params, others_xy, wall, iterations: int = SEPARATION_ITERATIONS):
    """Moves overlapping bodies apart: each pair of the crowd half each way, a person off
    `others_xy` (M, 2) (not moved) and off its nearest wall or obstacle. A few rounds; what a
    round leaves is left to the next step's forces.

    Args:
      wall: (gap, wx, wy, at_x, at_y), each (N,): `_nearest_obstacle` at positions `at`; the gap
        elsewhere is taken along (wx, wy) (exact for a flat face), so a round needs no lookup.
    """
    gap0, wx, wy, at_x, at_y = wall
    r = params.others.crowd_radius
    n = x.shape[0]
    ox, oy = others_xy[:, 0], others_xy[:, 1]
    reach = r + _other_radii(params, others_xy.shape[0])
    self_pair = jnp.eye(n, dtype=bool)
    for _ in range(iterations):
        dx, dy = x[:, None] - x[None, :], y[:, None] - y[None, :]  # (N, N) from j to i
        dist = jnp.sqrt(dx * dx + dy * dy + self_pair)
        push = jnp.where(self_pair, 0.0, 0.5 * jnp.maximum(2 * r - dist, 0.0) / dist)
        x, y = x + jnp.sum(push * dx, 1), y + jnp.sum(push * dy, 1)
        dx, dy = x[:, None] - ox[None, :], y[:, None] - oy[None, :]  # (N, M)
        dist = jnp.maximum(jnp.sqrt(dx * dx + dy * dy), _TINY)
        push = jnp.maximum(reach[None, :] - dist, 0.0) / dist
        x, y = x + jnp.sum(push * dx, 1), y + jnp.sum(push * dy, 1)
        out = jnp.maximum(-(gap0 + (x - at_x) * wx + (y - at_y) * wy), 0.0)
        x, y = x + out * wx, y + out * wy
    return x, y


def step(world, crowd: Crowd, params, others_xy: jnp.ndarray) -> Crowd:
    """One control period `params.robot.dt` of the social force model, then overlapping bodies apart.

    Args:
      others_xy: (M, 2) m, the followed person then the robot: they push and are not pushed.
    """
    r, dt = params.others.crowd_radius, params.robot.dt
    x, y = crowd.xy[:, 0], crowd.xy[:, 1]
    vx, vy = crowd.velocity[:, 0], crowd.velocity[:, 1]
    goal_x, goal_y, tx, ty = _lane_point(world, crowd.s + crowd.direction * LOOKAHEAD_M, crowd.lane)
    gx, gy = goal_x - x, goal_y - y
    norm = jnp.maximum(jnp.sqrt(gx * gx + gy * gy), _TINY)
    ex, ey = gx / norm, gy / norm  # where it wants to go
    fx, fy = (crowd.speed * ex - vx) / params.others.sf_tau, (crowd.speed * ey - vy) / params.others.sf_tau

    # People: the crowd, then the followed person and the robot; b between the bodies' surfaces.
    # Two blocks (the crowd among itself, the bodies that are not pushed), each summed on its own.
    n = x.shape[0]
    cos_view = jnp.cos(params.others.sf_view / 2)

    def push(dx, dy, reach):
        """Each one's summed push (N,) x, y from bodies at offsets dx, dy (N, K) (them to me)."""
        centre = jnp.maximum(jnp.sqrt(dx * dx + dy * dy), _TINY)
        b = jnp.maximum(centre - reach, 0.0)
        strength = params.others.sf_v0 / params.others.sf_sigma * jnp.exp(-b / params.others.sf_sigma) / centre
        # In view when the other is within phi of the walking direction: cos(angle to them) >= cos(phi).
        seen = -(dx * ex[:, None] + dy * ey[:, None]) >= cos_view * centre
        return jnp.where(seen, strength, params.others.sf_behind * strength)

    dx, dy = x[:, None] - x[None, :], y[:, None] - y[None, :]
    among = jnp.where(jnp.eye(n, dtype=bool), 0.0, push(dx, dy, 2 * r))  # not oneself
    fx, fy = fx + jnp.sum(among * dx, 1), fy + jnp.sum(among * dy, 1)
    ox, oy = others_xy[:, 0], others_xy[:, 1]
    dx, dy = x[:, None] - ox[None, :], y[:, None] - oy[None, :]
    fixed = push(dx, dy, r + _other_radii(params, others_xy.shape[0])[None, :])
    fx, fy = fx + jnp.sum(fixed * dx, 1), fy + jnp.sum(fixed * dy, 1)
    d, wx, wy = _nearest_obstacle(world, x, y, r)
    wall = params.others.sf_u0 / params.others.sf_r * jnp.exp(-jnp.maximum(d, 0.0) / params.others.sf_r)
    fx, fy = fx + wall * wx, fy + wall * wy

    vx, vy = vx + fx * dt, vy + fy * dt
    cap = jnp.minimum(1.0, SPEED_CAP * crowd.speed / jnp.maximum(jnp.sqrt(vx * vx + vy * vy), _TINY))
    nx, ny = _separate(x + cap * vx * dt, y + cap * vy * dt, params, others_xy, (d, wx, wy, x, y))
    vx, vy = (nx - x) / dt, (ny - y) / dt  # what the body did, pushes apart included
    # Progress along the lane: the part of the motion along the route, in the walking direction.
    ahead = jnp.maximum(crowd.direction * (vx * tx + vy * ty), 0.0)
    s = crowd.s + crowd.direction * ahead * dt
    turn = ((s >= world.path_length) & (crowd.direction > 0)) | ((s <= 0.0) & (crowd.direction < 0))
    walked = jnp.sqrt(vx * vx + vy * vy) * dt
    return park(crowd._replace(xy=jnp.stack([nx, ny], -1), velocity=jnp.stack([vx, vy], -1),
                          s=jnp.clip(s, 0.0, world.path_length),
                          direction=jnp.where(turn, -crowd.direction, crowd.direction),
                          gait_phase=(crowd.gait_phase + 2 * jnp.pi * walked / params.person.ped_stride) % (2 * jnp.pi)))


def park(crowd: Crowd) -> Crowd:
    """The crowd with those not `present` standing still far off the map, 10 m apart: out of
    every sensor's range, too far for any force or overlap (an episode of fewer others than
    `EnvConfig.crowd`, with the same shapes)."""
    if crowd.present is None:
        return crowd
    n = crowd.xy.shape[0]
    parked = jnp.stack([-PARK_M - 10.0 * jnp.arange(n), jnp.full(n, -PARK_M)], -1)
    here = crowd.present[:, None]
    return crowd._replace(xy=jnp.where(here, crowd.xy, parked), velocity=jnp.where(here, crowd.velocity, 0.0))


def circles(crowd: Crowd, radius) -> jnp.ndarray:
    """(N, 3) x, y, radius: the crowd as the LIDAR, the cameras and the collision check see it."""
    return jnp.concatenate([crowd.xy, jnp.full((crowd.xy.shape[0], 1), radius)], -1)
