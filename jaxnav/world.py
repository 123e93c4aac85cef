"""Scenarios compiled into the arrays the simulator reads under jit (`World`): line segments,
circles, a dense arc-length table of the smoothed path, and a grid of the obstacles each map cell
can see within sensor range; pools of maps padded to one `World`, each episode's map read
through its index.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.scenario import Scenario, ScenarioError, box_segments, smooth_path


@struct.dataclass
class World:
    """A scenario as arrays (static per env; a pytree so maps can be batched later)."""

    segments: jnp.ndarray  # (M, 4) x0, y0, x1, y1 [m]: walls and box edges
    circles: jnp.ndarray  # (C, 3) x, y, radius [m]
    path_xy: jnp.ndarray  # (P, 2) [m] path points every `path_ds` metres of arc length
    path_heading: jnp.ndarray  # (P,) [rad] walking direction at those points
    path_ds: float  # m between path table points
    path_length: float  # m
    cell_size: float = struct.field(pytree_node=False)  # m, side of a visibility-grid cell
    cell_segments: jnp.ndarray  # (Gx, Gy, K, 4) the segments a sensor in that cell may see
    cell_circles: jnp.ndarray  # (Gx, Gy, Kc, 3) the circles a sensor in that cell may see
    cell_nearest: jnp.ndarray  # (Gx, Gy, 2, 5) the two walls or obstacles nearest the cell's centre:
    # x0, y0, x1, y1, radius (a circle as a zero-length segment); what a walking person is pushed by
    size: jnp.ndarray  # (2,) map width, height [m]
    noise_table: jnp.ndarray  # (T,) standard normals; a scan reads a random window (jaxnav.env)
    crowd_starts: jnp.ndarray  # (S, 5) the scenario's given crowd starts: x, y [m], direction (0: none),
    # arc length [m] and lateral offset [m] of the route point nearest (jaxnav.crowd.init)
    # In a map picked from a pool (`pick`): its index; the tables above keep the pool's leading
    # axis and are read with it (`cells`, `path_rows`), one gather per read instead of a copy.
    index: Any = None


def _cell_lists(
    size: tuple[float, float],
    segs: np.ndarray,
    one_sided: np.ndarray,
    circles: np.ndarray,
    cell: float,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """For each grid cell, the obstacles that a sensor anywhere in the cell can reach.

    Conservative: a segment is kept if it comes within `radius` of the cell and the cell is not
    wholly on its back side (box edges face outwards; walls are seen from both sides). Lists are
    padded by repeating an entry, which changes no minimum.
    """
    gx, gy = max(1, math.ceil(size[0] / cell)), max(1, math.ceil(size[1] / cell))
    reach = radius + cell * math.sqrt(0.5)
    ix, iy = np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij")
    centres = (np.stack([ix.ravel(), iy.ravel()], -1) + 0.5) * cell  # (G, 2), cell (ix, iy) at row ix * gy + iy
    a, e = segs[:, :2], segs[:, 2:4] - segs[:, :2]
    outward = np.stack([e[:, 1], -e[:, 0]], -1)  # box edges face outwards
    corners = 0.5 * cell * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])
    seg_keep, circ_keep = [], []
    for c in np.array_split(centres, max(1, len(centres) // 4096)):  # bounded memory on large maps
        t = np.clip(((c[:, None] - a[None]) * e[None]).sum(-1) / (e * e).sum(1), 0.0, 1.0)  # (g, S)
        dist = np.linalg.norm(a[None] + t[..., None] * e[None] - c[:, None], axis=-1)
        # A box edge seen from its inner side is hidden behind the box's other edges.
        rel = c[:, None, None] + corners[None, :, None] - a[None, None]  # (g, 4, S, 2)
        front = ((rel * outward[None, None]).sum(-1) > 0).any(1)
        seg_keep.append((dist <= reach) & (front | ~one_sided))
        if len(circles):
            circ_keep.append(np.linalg.norm(circles[None, :, :2] - c[:, None], axis=-1) - circles[None, :, 2] <= reach)
    seg_grid = _padded_lists(np.concatenate(seg_keep)).reshape(gx, gy, -1)
    if not len(circles):
        return seg_grid, np.zeros((gx, gy, 0), np.int32)
    return seg_grid, _padded_lists(np.concatenate(circ_keep)).reshape(gx, gy, -1)


def _padded_lists(keep: np.ndarray) -> np.ndarray:
    """(G, K) int32: each row's kept indices of `keep` (G, N) in order, repeated to the longest
    list's length K (a repeat changes no minimum); a row with none lists index 0."""
    counts = keep.sum(1)
    k = max(1, int(counts.max(initial=0)))
    order = np.argsort(~keep, axis=1, kind="stable")[:, :k]  # kept indices first, ascending
    if order.shape[1] < k:
        order = np.pad(order, ((0, 0), (0, k - order.shape[1])))
    picked = np.take_along_axis(order, np.arange(k)[None] % np.maximum(counts, 1)[:, None], 1)
    return np.where(counts[:, None] > 0, picked, 0).astype(np.int32)


def build_world(
    scenario: Scenario,
    sensor_radius: float,
    path_ds: float = 0.05,
    cell: float = 0.5,
    noise_table: int = 16384,
    seed: int = 0,
) -> World:
    """Arrays for the simulator.

    Args:
      scenario: the map and route.
      sensor_radius: m; obstacles farther than this from a cell are left out of its lists. It
        must cover the LIDAR range and the farthest pedestrian the camera is asked to see.
      path_ds: m between entries of the path table.
      cell: m, side of a visibility-grid cell.
      noise_table: length of the table of standard normals for per-beam LIDAR noise.
      seed: for that table.
    """
    segs = [list(w) for w in scenario.walls]
    for box in scenario.boxes:
        segs += box_segments(box)
    one_sided = np.arange(len(segs)) >= len(scenario.walls)
    if not segs:
        raise ScenarioError(f"scenario '{scenario.name}': no walls or boxes")
    segs_np = np.asarray(segs, np.float64)
    circles_np = np.asarray(scenario.circles, np.float64).reshape(-1, 3)
    xy, heading, ds = smooth_path(
        np.asarray(scenario.path, np.float64), scenario.corner_radius, path_ds
    )
    seg_grid, circ_grid = _cell_lists(
        scenario.size, segs_np, one_sided, circles_np, cell, sensor_radius
    )
    return World(
        segments=_f32(segs_np),
        circles=_f32(circles_np),
        path_xy=_f32(xy),
        path_heading=_f32(heading),
        path_ds=ds,
        path_length=ds * (len(xy) - 1),
        cell_size=float(cell),
        # Coordinates stored per cell (not indices): one contiguous block to gather per step.
        cell_segments=_f32(segs_np[seg_grid]),
        cell_circles=_f32(circles_np[circ_grid]),
        cell_nearest=_f32(_nearest_obstacles(seg_grid.shape[:2], segs_np, circles_np, cell)),
        size=_f32(scenario.size),
        noise_table=_f32(np.random.default_rng(seed).standard_normal(noise_table)),
        crowd_starts=_f32(_crowd_starts(scenario.crowd_starts, xy, heading, ds)),
    )


def _f32(x) -> jnp.ndarray:
    """`x` as a float32 device array, converted on the host: jnp.asarray(x, jnp.float32) would
    compile a conversion for each new shape (a pool's maps each have their own)."""
    return jnp.asarray(np.asarray(x, np.float32))


def _crowd_starts(starts, xy: np.ndarray, heading: np.ndarray, ds: float) -> np.ndarray:
    """(max(1, S), 5) rows of `World.crowd_starts` for the scenario's (x, y, direction) starts."""
    rows = np.zeros((max(1, len(starts)), 5))
    for k, (x, y, direction) in enumerate(starts):
        i = int(np.argmin(np.hypot(xy[:, 0] - x, xy[:, 1] - y)))
        lane = (x - xy[i, 0]) * -np.sin(heading[i]) + (y - xy[i, 1]) * np.cos(heading[i])
        rows[k] = (x, y, direction, i * ds, lane)
    return rows


def _nearest_obstacles(grid: tuple[int, int], segs: np.ndarray, circles: np.ndarray, cell: float,
                       count: int = 2) -> np.ndarray:
    """(Gx, Gy, count, 5): for each cell, the `count` segments or circles whose surfaces are nearest
    its centre, as x0, y0, x1, y1, radius (a circle as a zero-length segment)."""
    items = np.concatenate([np.concatenate([segs, np.zeros((len(segs), 1))], 1),
                            np.concatenate([circles[:, :2], circles[:, :2], circles[:, 2:]], 1)])
    while len(items) < count:
        items = np.concatenate([items, items[:1]])
    gx, gy = grid
    centre = np.stack(np.meshgrid((np.arange(gx) + 0.5) * cell, (np.arange(gy) + 0.5) * cell, indexing="ij"), -1)
    p = centre.reshape(-1, 1, 2)
    a, e = items[None, :, :2], items[None, :, 2:4] - items[None, :, :2]
    t = np.clip(((p - a) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-12), 0.0, 1.0)
    gap = np.linalg.norm(p - a - t[..., None] * e, axis=-1) - items[None, :, 4]
    nearest = np.argsort(gap, axis=1, kind="stable")[:, :count]
    return items[nearest].reshape(gx, gy, count, 5)


def stack_worlds(worlds: list[World]) -> World:
    """A pool of worlds as one World whose arrays have a leading (W,) axis, every map padded to
    the largest shapes so that one compiled step serves them all (`pick` takes one out). Padding
    changes no sensor reading: cell lists repeat their own first entry, grids and path tables
    repeat their edge, a map without pillars gets one 10 km away. The noise table is shared."""
    far_circle = np.array([1e4, 1e4, 1e-3], np.float32)

    def cells(a: np.ndarray, gx: int, gy: int, k: int, filler) -> np.ndarray:
        if a.shape[2] == 0:
            a = np.broadcast_to(filler, a.shape[:2] + (1, a.shape[3]))
        a = np.concatenate([a, np.repeat(a[:, :, :1], k - a.shape[2], 2)], 2)
        return np.pad(a, ((0, gx - a.shape[0]), (0, gy - a.shape[1]), (0, 0), (0, 0)), mode="edge")

    def rows(a: np.ndarray, n: int, filler=None) -> np.ndarray:
        if a.shape[0] == 0:
            a = filler[None]
        return np.pad(a, ((0, n - a.shape[0]),) + ((0, 0),) * (a.ndim - 1), mode="edge")

    arrays = [jax.tree.map(np.asarray, w) for w in worlds]
    gx = max(a.cell_segments.shape[0] for a in arrays)
    gy = max(a.cell_segments.shape[1] for a in arrays)
    k = max(a.cell_segments.shape[2] for a in arrays)
    kc = max(1, max(a.cell_circles.shape[2] for a in arrays))
    m = max(a.segments.shape[0] for a in arrays)
    c = max(1, max(a.circles.shape[0] for a in arrays))
    p = max(a.path_xy.shape[0] for a in arrays)
    starts = max(a.crowd_starts.shape[0] for a in arrays)
    if len({a.cell_size for a in arrays}) != 1:
        raise ValueError("stack_worlds: every world needs the same cell size")
    if any(not np.array_equal(a.noise_table, arrays[0].noise_table) for a in arrays):
        raise ValueError("stack_worlds: every world needs the same noise table (build_world's seed)")
    stacked = {
        "segments": [rows(a.segments, m) for a in arrays],
        "circles": [rows(a.circles, c, far_circle) for a in arrays],
        "path_xy": [rows(a.path_xy, p) for a in arrays],
        "path_heading": [rows(a.path_heading, p) for a in arrays],
        "path_ds": [np.float32(a.path_ds) for a in arrays],
        "path_length": [np.float32(a.path_length) for a in arrays],
        "cell_segments": [cells(a.cell_segments, gx, gy, k, None) for a in arrays],
        "cell_circles": [cells(a.cell_circles, gx, gy, kc, far_circle) for a in arrays],
        "cell_nearest": [np.pad(a.cell_nearest, ((0, gx - a.cell_nearest.shape[0]), (0, gy - a.cell_nearest.shape[1]),
                                                 (0, 0), (0, 0)), mode="edge") for a in arrays],
        "size": [a.size for a in arrays],
        "crowd_starts": [np.pad(a.crowd_starts, ((0, starts - len(a.crowd_starts)), (0, 0)))  # zero rows: no start
                         for a in arrays],
    }
    return World(**{name: jnp.asarray(np.stack(v)) for name, v in stacked.items()}, cell_size=arrays[0].cell_size,
                 noise_table=jnp.asarray(arrays[0].noise_table))


def pooled(world: World) -> bool:
    """Whether `world` is a pool of maps (`stack_worlds`) rather than one map or a picked one."""
    return world.index is None and world.size.ndim == 2


def pick(world: World, index) -> World:
    """Map `index` of a pool made by `stack_worlds`: its scalars taken out, its tables left
    pooled and read through `index`."""
    return world.replace(path_ds=world.path_ds[index], path_length=world.path_length[index],
                         size=world.size[index], index=index)


def cell_index(world: World, x, y) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The grid cell (ix, iy) int32 holding the point (x, y) [m] (arrays of any shape; clipped to the grid)."""
    gx, gy = world.cell_segments.shape[-4:-2]
    ix = jnp.clip((x / world.cell_size).astype(jnp.int32), 0, gx - 1)
    iy = jnp.clip((y / world.cell_size).astype(jnp.int32), 0, gy - 1)
    return ix, iy


def cells(world: World, ix, iy) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The segments (K, 4) and circles (Kc, 3) of grid cell (ix, iy)."""
    if world.index is None:
        return world.cell_segments[ix, iy], world.cell_circles[ix, iy]
    return world.cell_segments[world.index, ix, iy], world.cell_circles[world.index, ix, iy]


def nearest_obstacles(world: World, ix, iy) -> jnp.ndarray:
    """The two walls or obstacles (2, 5) nearest grid cell (ix, iy)'s centre (`World.cell_nearest`)."""
    if world.index is None:
        return world.cell_nearest[ix, iy]
    return world.cell_nearest[world.index, ix, iy]


def crowd_starts(world: World) -> jnp.ndarray:
    """The map's given crowd starts (S, 5) (`World.crowd_starts`)."""
    return world.crowd_starts if world.index is None else world.crowd_starts[world.index]


def path_rows(world: World, i) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The path table's points (..., 2) and headings (...) at indices `i`."""
    if world.index is None:
        return world.path_xy[i], world.path_heading[i]
    return world.path_xy[world.index, i], world.path_heading[world.index, i]
