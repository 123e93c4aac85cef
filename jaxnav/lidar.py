"""2D LIDAR against segments and circles (docs/world.md: LIDAR; Hokuyo URG-04LX class).

Both paths start from `local_obstacles`: the few segments and circles that the sensor's grid cell
can see (`World.cell_segments`), moved into the sensor frame (x forward, y left), with the
pedestrian appended as a circle. Then

- `nearest`: the closest return inside the field of view without casting any beam. On each
  segment (or circle) the distance to the sensor is unimodal, so its minimum over the part inside
  the field of view lies at the segment's closest point, at an endpoint, or where the segment
  crosses one of the two edges of the field of view. Five candidates per segment, exact.
- `scan`: all beams. For a segment a->b (counter-clockwise as seen from the sensor) a beam with
  unit direction u hits it iff cross(a, u) >= 0 and cross(u, b) >= 0, and then its range r obeys
  1 / r = u . m with m = n / cross(a, b), n = (e_y, -e_x), e = b - a. So a scan is a max of
  inverse ranges: a few multiply-adds per beam and segment, no division in the inner loop.

The scan loops over the local obstacles in Python (K is about 8): XLA then fuses it into one loop
vectorised over beams, 10x faster than reducing a (K, N) array over K. The per-env functions
(`nearest`, `occluded`, `clearance`) stay on (K,) arrays: unrolled, they compile to slower code.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import checks
from jaxnav import world as worlds

_TINY = 1e-9


@struct.dataclass
class LidarParams:
    """The 2D LIDAR (Hokuyo URG-04LX class); `Params.lidar`. Its beam count is static: `EnvConfig.num_beams`."""

    lidar_fov: float = math.radians(240.0)  # rad
    lidar_range_min: float = 0.02  # m
    lidar_range_max: float = 5.6  # m; beams with no return read this
    lidar_noise: float = 0.01  # m, std per reading

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        checks.fields(self, positive=("lidar_fov", "lidar_range_max"), non_negative=("lidar_range_min", "lidar_noise"))
        checks.need(self, "lidar_fov", self.lidar_fov <= 2 * math.pi, "at most 2 pi rad")
        checks.need(self, "lidar_range_max", self.lidar_range_max > self.lidar_range_min, "more than lidar_range_min")


class Local(NamedTuple):
    """Obstacles near the sensor, in the sensor frame (x forward, y left) [m].

    One (K,) array per coordinate rather than (K, 2) points: XLA's CPU code vectorises poorly
    over a trailing axis of 2, and this layout made the whole step about 1.5x faster.
    """

    ax: jnp.ndarray  # (K,) segment starts, ordered so that cross(a, b) >= 0
    ay: jnp.ndarray
    bx: jnp.ndarray  # (K,) segment ends
    by: jnp.ndarray
    mx: jnp.ndarray  # (K,) inverse-range vector m: 1 / range = u . m on a hit (0: degenerate)
    my: jnp.ndarray
    cx: jnp.ndarray  # (Kc + 1,) circle centres (the map's, then the crowd's); the last is the pedestrian
    cy: jnp.ndarray
    cr: jnp.ndarray  # (Kc + 1,) radii

    @property
    def pedestrian(self) -> tuple[jnp.ndarray, jnp.ndarray]:
        """() x, y of the pedestrian's centre."""
        return self.cx[-1], self.cy[-1]


def to_frame(x, y, pose: jnp.ndarray):
    """World coordinates (arrays of any shape) into the frame at `pose` (3,) = x, y, theta."""
    # Computed once: XLA would fuse them into every segment's and every other's transform.
    c, s = jax.lax.optimization_barrier((jnp.cos(pose[2]), jnp.sin(pose[2])))
    dx, dy = x - pose[0], y - pose[1]
    return dx * c + dy * s, dy * c - dx * s


def local_obstacles(world, pose: jnp.ndarray, ped_xy: jnp.ndarray, ped_radius, others=None) -> Local:
    """The obstacles the sensor at `pose` may see, in its frame, pedestrian last; `others` (N, 3)
    x, y, radius (the crowd, `jaxnav.crowd`) between the map's circles and the pedestrian."""
    seg, circ = worlds.cells(world, *worlds.cell_index(world, pose[0], pose[1]))  # (K, 4), (Kc, 3)
    if others is not None:
        circ = jnp.concatenate([circ, others])
    return to_local(seg, circ, pose, ped_xy, ped_radius)


def to_local(seg: jnp.ndarray, circ: jnp.ndarray, pose: jnp.ndarray, ped_xy: jnp.ndarray, ped_radius) -> Local:
    """Segments (K, 4) and circles (Kc, 3) in world coordinates, in the frame at `pose`, with the
    pedestrian appended as the last circle."""
    px, py = to_frame(seg[:, 0], seg[:, 1], pose)
    qx, qy = to_frame(seg[:, 2], seg[:, 3], pose)
    area = px * qy - py * qx
    ccw = area >= 0
    ax, ay = jnp.where(ccw, px, qx), jnp.where(ccw, py, qy)
    bx, by = jnp.where(ccw, qx, px), jnp.where(ccw, qy, py)
    area = jnp.abs(area)
    ok = area > _TINY  # a segment on a line through the sensor has no inverse range
    inv_area = jnp.where(ok, 1.0 / jnp.where(ok, area, 1.0), 0.0)
    cx, cy = to_frame(jnp.append(circ[:, 0], ped_xy[0]), jnp.append(circ[:, 1], ped_xy[1]), pose)
    cr = jnp.append(circ[:, 2], ped_radius)
    return Local(ax=ax, ay=ay, bx=bx, by=by, mx=(by - ay) * inv_area, my=(ax - bx) * inv_area, cx=cx, cy=cy, cr=cr)


def beam_directions(fov: float, num_beams: int) -> jnp.ndarray:
    """(num_beams, 2) unit directions in the sensor frame, evenly from -fov/2 to +fov/2."""
    ang = jnp.linspace(-0.5 * fov, 0.5 * fov, num_beams)
    return jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)


def ray_circles(ux, uy, cx, cy, r):
    """Distance along unit rays (ux, uy) from the origin to circles' near sides (inf: none);
    the arguments broadcast (rays against circles)."""
    proj = ux * cx + uy * cy
    outside = cx * cx + cy * cy - r * r
    disc = proj * proj - outside
    s = proj - jnp.sqrt(jnp.maximum(disc, 0.0))
    return jnp.where((disc >= 0) & (s >= 0) & (outside > 0), s, jnp.inf)


def scan(local: Local, beams: jnp.ndarray) -> jnp.ndarray:
    """Exact ranges along each beam (inf where nothing is hit).

    Args:
      local: obstacles in the sensor frame.
      beams: (N, 2) unit beam directions in the sensor frame.
    Returns:
      (N,) range [m] to the first surface, inf for no hit.
    """
    ux, uy = beams[:, 0], beams[:, 1]
    inv = jnp.zeros_like(ux)
    for ax, ay, bx, by, mx, my in zip(*local[:6]):
        hit = (ax * uy - ay * ux >= 0) & (ux * by - uy * bx >= 0)
        inv = jnp.maximum(inv, jnp.where(hit, ux * mx + uy * my, 0.0))
    r = jnp.where(inv > 0, 1.0 / jnp.maximum(inv, _TINY), jnp.inf)
    for cx, cy, cr in zip(local.cx, local.cy, local.cr):
        r = jnp.minimum(r, ray_circles(ux, uy, cx, cy, cr))
    return r


def ray_segments(dx, dy, ax, ay, bx, by) -> jnp.ndarray:
    """Distances along unit rays (dx, dy) from the origin to segments a->b (inf: none); the
    arguments broadcast (rays against segments)."""
    ex, ey = bx - ax, by - ay
    den = dx * ey - dy * ex
    sign = jnp.where(den < 0, -1.0, 1.0)
    s_num = (ax * ey - ay * ex) * sign  # s = s_num / |den|, t = t_num / |den|
    t_num = (ax * dy - ay * dx) * sign
    size = jnp.abs(den)
    ok = (size > _TINY) & (s_num >= 0) & (t_num >= 0) & (t_num <= size)
    return jnp.where(ok, s_num / jnp.where(ok, size, 1.0), jnp.inf)


def _closest_points(local: Local):
    """(K,) x, y of the point of each segment closest to the sensor."""
    ex, ey = local.bx - local.ax, local.by - local.ay
    t = jnp.clip(-(local.ax * ex + local.ay * ey) / jnp.maximum(ex * ex + ey * ey, _TINY), 0.0, 1.0)
    return local.ax + t * ex, local.ay + t * ey


class Nearest(NamedTuple):
    distance: jnp.ndarray  # () m to the closest return in the field of view (inf: none)
    bearing: jnp.ndarray  # () rad in the sensor frame, counter-clockwise from forward (0: none)


def nearest(local: Local, fov) -> Nearest:
    """The closest obstacle point inside the field of view, found without casting beams."""
    half = 0.5 * fov
    cos_half, sin_half = jnp.cos(half), jnp.sin(half)
    edges = ((cos_half, sin_half), (cos_half, -sin_half))

    def pick(best, dist, x, y, valid):
        """Per obstacle, keep the nearer of the best so far and a valid candidate."""
        better = valid & (dist < best[0])
        return tuple(jnp.where(better, new, old) for new, old in zip((dist, x, y), best))

    def in_view(x, y):
        d = jnp.sqrt(x * x + y * y)
        return d, x >= cos_half * d

    def from_edges(best, ray_dist):
        for dx, dy in edges:  # where the obstacles cross the edges of the field of view
            s = ray_dist(dx, dy)
            best = pick(best, s, s * dx, s * dy, jnp.isfinite(s))
        return best

    qx, qy = _closest_points(local)
    d_closest, seen = in_view(qx, qy)
    seg = (jnp.where(seen, d_closest, jnp.inf), qx, qy)
    for x, y in ((local.ax, local.ay), (local.bx, local.by)):
        d, seen = in_view(x, y)
        seg = pick(seg, d, x, y, seen)
    seg = from_edges(seg, lambda dx, dy: ray_segments(dx, dy, local.ax, local.ay, local.bx, local.by))

    cx, cy, cr = local.cx, local.cy, local.cr
    centre, seen = in_view(cx, cy)
    surface = centre - cr
    # A circle's nearest point has its centre's bearing.
    circ = (jnp.where(seen & (surface > 0), surface, jnp.inf), cx, cy)
    circ = from_edges(circ, lambda dx, dy: ray_circles(dx, dy, cx, cy, cr))

    dist, px, py = (jnp.concatenate([a, b]) for a, b in zip(seg, circ))
    i = jnp.argmin(dist)
    found = jnp.isfinite(dist[i])
    bearing = jnp.arctan2(jnp.where(found, py[i], 0.0), jnp.where(found, px[i], 1.0))
    return Nearest(dist[i], bearing)


def rotated(local: Local, angle) -> Local:
    """`local` in the frame turned by `angle` [rad] counter-clockwise (a vector's angle in it is
    `angle` less): a rotation keeps the segments' order and their inverse-range vectors' meaning."""
    c, s = jnp.cos(angle), jnp.sin(angle)

    def turn(x, y):
        return x * c + y * s, y * c - x * s

    (ax, ay), (bx, by), (mx, my), (cx, cy) = (turn(local.ax, local.ay), turn(local.bx, local.by),
                                              turn(local.mx, local.my), turn(local.cx, local.cy))
    return Local(ax=ax, ay=ay, bx=bx, by=by, mx=mx, my=my, cx=cx, cy=cy, cr=local.cr)


def sector_centres(fov: float, count: int) -> list:
    """The centres [rad] of `count` equal sectors across the field of view, right to left."""
    return [-0.5 * fov + (j + 0.5) * fov / count for j in range(count)]


def sectors(local: Local, fov: float, count: int) -> jnp.ndarray:
    """(count,) m: the closest return in each of `count` equal sectors across the field of view,
    right to left (inf: none), each exact as `nearest` is for its cone. One `nearest` mapped over
    the sectors' turns: a program a ninth the size of one `nearest` per sector."""
    turns = jnp.asarray(sector_centres(fov, count), jnp.float32)
    return jax.vmap(lambda a: nearest(rotated(local, a), fov / count).distance)(turns)


def clearance(local: Local) -> jnp.ndarray:
    """() m from the sensor to the closest obstacle surface in any direction (blind side too)."""
    qx, qy = _closest_points(local)
    d_circ = jnp.sqrt(local.cx**2 + local.cy**2) - local.cr
    return jnp.minimum(jnp.min(jnp.sqrt(qx * qx + qy * qy)), jnp.min(d_circ))


def occluded(local: Local, x, y, own=None) -> jnp.ndarray:
    """Whether the sight line from the sensor to the point (x, y) crosses a segment or a circle
    other than `own` (the body's own: by default the last, the pedestrian). x, y (N,) with `own`
    (N,): each point's."""
    px, py = x[..., None], y[..., None]  # points against every segment and circle
    by_seg = (local.ax * py - local.ay * px >= 0) & (px * local.by - py * local.bx >= 0)
    by_seg &= local.mx * px + local.my * py > 1.0
    own = local.cx.shape[0] - 1 if own is None else own
    t = jnp.clip((local.cx * px + local.cy * py) / jnp.maximum(px * px + py * py, _TINY), 0.0, 1.0)
    gx, gy = local.cx - t * px, local.cy - t * py
    by_circ = (gx * gx + gy * gy < local.cr * local.cr) & (jnp.arange(local.cx.shape[0]) != jnp.asarray(own)[..., None])
    return jnp.any(by_seg, -1) | jnp.any(by_circ, -1)
