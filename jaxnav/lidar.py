"""2D LIDAR against segments and circles (SPEC: Sensors; Hokuyo URG-04LX class).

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

from typing import NamedTuple

import jax.numpy as jnp

_TINY = 1e-9


class Local(NamedTuple):
    """Obstacles near the sensor, in the sensor frame (x forward, y left) [m]."""

    a: jnp.ndarray  # (K, 2) segment starts, ordered so that cross(a, b) >= 0
    b: jnp.ndarray  # (K, 2) segment ends
    m: jnp.ndarray  # (K, 2) inverse-range vectors: 1 / range = u . m on a hit (0: degenerate)
    circles: jnp.ndarray  # (Kc + 1, 3) x, y, radius; the last row is the pedestrian


def cross(p: jnp.ndarray, q: jnp.ndarray) -> jnp.ndarray:
    """z of the 2D cross product, over the last axis."""
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


def to_frame(points: jnp.ndarray, pose: jnp.ndarray) -> jnp.ndarray:
    """World points (..., 2) into the frame at `pose` (3,) = x, y, theta."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    d = points - pose[:2]
    return jnp.stack([d[..., 0] * c + d[..., 1] * s, d[..., 1] * c - d[..., 0] * s], -1)


def local_obstacles(world, pose: jnp.ndarray, ped_xy: jnp.ndarray, ped_radius) -> Local:
    """The obstacles the sensor at `pose` may see, in its frame, pedestrian last."""
    gx, gy = world.cell_segments.shape[:2]
    ix = jnp.clip((pose[0] / world.cell_size).astype(jnp.int32), 0, gx - 1)
    iy = jnp.clip((pose[1] / world.cell_size).astype(jnp.int32), 0, gy - 1)
    seg = world.segments[world.cell_segments[ix, iy]]  # (K, 4)
    p, q = to_frame(seg[:, :2], pose), to_frame(seg[:, 2:], pose)
    ccw = cross(p, q) >= 0
    a = jnp.where(ccw[:, None], p, q)
    b = jnp.where(ccw[:, None], q, p)
    e = b - a
    area = cross(a, b)
    ok = area > _TINY  # a segment on a line through the sensor has no inverse range
    normal = jnp.stack([e[:, 1], -e[:, 0]], -1)
    m = jnp.where(ok[:, None], normal / jnp.where(ok, area, 1.0)[:, None], 0.0)
    circ = world.circles[world.cell_circles[ix, iy]]  # (Kc, 3)
    ped = jnp.concatenate([ped_xy, jnp.reshape(ped_radius, (1,))])[None]
    circ = jnp.concatenate([circ, ped], 0)
    centres = to_frame(circ[:, :2], pose)
    return Local(a, b, m, jnp.concatenate([centres, circ[:, 2:]], -1))


def beam_directions(fov: float, num_beams: int) -> jnp.ndarray:
    """(num_beams, 2) unit directions in the sensor frame, evenly from -fov/2 to +fov/2."""
    ang = jnp.linspace(-0.5 * fov, 0.5 * fov, num_beams)
    return jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)


def _ray_circle(ux, uy, circle):
    """Distance along unit rays (ux, uy) from the origin to a circle's near side (inf: none)."""
    cx, cy, r = circle[0], circle[1], circle[2]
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
    for a, b, m in zip(local.a, local.b, local.m):
        hit = (a[0] * uy - a[1] * ux >= 0) & (ux * b[1] - uy * b[0] >= 0)
        inv = jnp.maximum(inv, jnp.where(hit, ux * m[0] + uy * m[1], 0.0))
    r = jnp.where(inv > 0, 1.0 / jnp.maximum(inv, _TINY), jnp.inf)
    for circle in local.circles:
        r = jnp.minimum(r, _ray_circle(ux, uy, circle))
    return r


def _ray_segments(d, a: jnp.ndarray, e: jnp.ndarray) -> jnp.ndarray:
    """Distances (K,) along the unit ray d = (dx, dy) from the origin to segments a + t e."""
    den = d[0] * e[:, 1] - d[1] * e[:, 0]
    ok = jnp.abs(den) > _TINY
    den = jnp.where(ok, den, 1.0)
    s = cross(a, e) / den
    t = (a[:, 0] * d[1] - a[:, 1] * d[0]) / den
    return jnp.where(ok & (s >= 0) & (t >= 0) & (t <= 1), s, jnp.inf)


def _closest_points(local: Local) -> jnp.ndarray:
    """(K, 2) the point of each segment closest to the sensor."""
    e = local.b - local.a
    t = jnp.clip(-jnp.sum(local.a * e, -1) / jnp.maximum(jnp.sum(e * e, -1), _TINY), 0.0, 1.0)
    return local.a + t[:, None] * e


class Nearest(NamedTuple):
    distance: jnp.ndarray  # () m to the closest return in the field of view (inf: none)
    bearing: jnp.ndarray  # () rad in the sensor frame, counter-clockwise from forward (0: none)


def nearest(local: Local, fov) -> Nearest:
    """The closest obstacle point inside the field of view, found without casting beams."""
    half = 0.5 * fov
    cos_half, sin_half = jnp.cos(half), jnp.sin(half)
    edges = ((cos_half, sin_half), (cos_half, -sin_half))
    a, b, c = local.a, local.b, local.circles[:, :2]
    closest = _closest_points(local)
    candidates = [closest, a, b]  # (K, 2) each: valid where inside the field of view
    dists = [jnp.linalg.norm(p, axis=-1) for p in candidates]
    dists = [jnp.where(p[:, 0] >= cos_half * d, d, jnp.inf) for p, d in zip(candidates, dists)]
    for d in edges:  # where the segments cross the edges of the field of view
        s = _ray_segments(d, a, b - a)
        candidates.append(s[:, None] * jnp.stack(d))
        dists.append(s)
    centre = jnp.linalg.norm(c, axis=-1)
    surface = centre - local.circles[:, 2]
    candidates.append(c)  # a circle's nearest point has its centre's bearing
    dists.append(jnp.where((c[:, 0] >= cos_half * centre) & (surface > 0), surface, jnp.inf))
    for d in edges:
        s = _ray_circle(d[0], d[1], local.circles.T)
        candidates.append(s[:, None] * jnp.stack(d))
        dists.append(s)
    dist = jnp.concatenate(dists)
    i = jnp.argmin(dist)
    point = jnp.where(jnp.isfinite(dist[i]), jnp.concatenate(candidates)[i], jnp.array([1.0, 0.0]))
    return Nearest(dist[i], jnp.arctan2(point[1], point[0]))


def clearance(local: Local) -> jnp.ndarray:
    """() m from the sensor to the closest obstacle surface in any direction (blind side too)."""
    d_seg = jnp.linalg.norm(_closest_points(local), axis=-1)
    c = local.circles
    d_circ = jnp.linalg.norm(c[:, :2], axis=-1) - c[:, 2]
    return jnp.minimum(jnp.min(d_seg), jnp.min(d_circ))


def occluded(local: Local, target: jnp.ndarray) -> jnp.ndarray:
    """Whether the sight line from the sensor to `target` (2,) crosses a segment or a static circle."""
    a, b, m = local.a, local.b, local.m
    by_seg = (cross(a, target) >= 0) & (cross(target, b) >= 0) & (m @ target > 1.0)
    c = local.circles[:-1]  # the pedestrian does not hide itself
    t = jnp.clip(c[:, :2] @ target / jnp.maximum(target @ target, _TINY), 0.0, 1.0)
    gap = c[:, :2] - t[:, None] * target
    by_circ = jnp.sum(gap * gap, -1) < c[:, 2] ** 2
    return jnp.any(by_seg) | jnp.any(by_circ)
