"""The DAVIS346 view of the scene, rendered in JAX for one camera pose (vmap it for a batch).

The camera is jaxnav's, read from the env's `Params` (`davis`: the intrinsics and image size;
cam_mount, cam_near): a pinhole at cam_mount metres above the floor, at the robot's
pose, looking forward; `View` holds only how the scene looks. Per image column one ray meets the walls and obstacles (vertical, `wall_height`
tall, with a procedural texture so that motion makes events); below the horizon the floor (its own
texture) shows where it is nearer; above the walls a plain ceiling. The pedestrian is an
articulated figure of capsules (legs, torso, arms, head) whose limbs swing with the gait phase,
dressed dark against the lighter walls, projected into the image and depth-tested per pixel.
Others in a crowd are figures too, each with its own build and clothes (`crowd_looks`) and its own
gait phase, hiding and hidden by the followed one as they stand.

`render` gives intensity in (0, 1], the depth image [m] (x along the optical axis), the followed
pedestrian's mask and tight box, and the others' tight boxes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import lidar

_FAR = 1e3  # m, depth of the ceiling (nothing there)


@struct.dataclass
class View:
    """Scene appearance (pytree, so it can be vmapped for domain randomisation)."""

    wall_height: float = 2.5  # m, walls and obstacles
    ceiling: float = 0.3  # intensity above the walls
    wall_mean: float = 0.6  # intensity of walls, +- wall_contrast from the texture
    wall_contrast: float = 0.25
    floor_mean: float = 0.45
    floor_contrast: float = 0.15


class Figure(NamedTuple):
    """The pedestrian's capsules in the world: (L,) arrays per coordinate, L limbs."""

    x0: jnp.ndarray
    y0: jnp.ndarray
    z0: jnp.ndarray
    x1: jnp.ndarray
    y1: jnp.ndarray
    z1: jnp.ndarray
    radius: jnp.ndarray  # m
    shade: jnp.ndarray  # intensity of the limb's clothing or skin


class Frame(NamedTuple):
    intensity: jnp.ndarray  # (H, W) in (0, 1]
    depth: jnp.ndarray  # (H, W) m along the optical axis (1e3 where only ceiling)
    mask: jnp.ndarray  # (H, W) bool, the followed pedestrian's pixels
    box: jnp.ndarray  # (4,) u0, v0, u1, v1 [px] tight box of the mask; all -1 if none is seen
    others_box: jnp.ndarray  # (N, 4) each other's tight box of its visible pixels, as `box` ((0, 4) without a crowd)


# Limbs: (forward, lateral, height) of both ends at rest [m], radius [m], shade; the swing of each
# end about the hip or shoulder is added by `figure`. Legs and arms swing in opposite phase.
_HIP, _SHOULDER = 0.92, 1.42
_LIMBS = (
    # name          lateral  top z      length  radius  shade (a Look field)  swing (rad amplitude, sign)
    ("left leg", 0.09, _HIP, 0.90, 0.075, "legs", 0.40),
    ("right leg", -0.09, _HIP, 0.90, 0.075, "legs", -0.40),
    ("left arm", 0.21, _SHOULDER, 0.62, 0.05, "arms", -0.35),
    ("right arm", -0.21, _SHOULDER, 0.62, 0.05, "arms", 0.35),
)


class Look(NamedTuple):
    """A person's build and clothing: `figure`'s defaults are the 1.75 m figure in dark clothes."""

    height: float = 1.75  # m; every height of the figure scales with it
    build: float = 1.0  # widths and limb radii scale with it
    legs: float = 0.22  # intensity of the trousers
    arms: float = 0.12  # sleeves
    torso: float = 0.10  # shirt
    head: float = 0.85  # skin


def crowd_looks(count: int) -> Look:
    """`count` people's looks, each its own (a Look of (count,) arrays): heights 1.55-1.95 m, builds
    0.85-1.2, clothes from dark to light (some lighter than the walls), skin 0.55-0.95. Spread by
    the golden ratio's multiples, so no two neighbours look alike (fixed: no key)."""
    i = jnp.arange(1, count + 1, dtype=jnp.float32)

    def spread(offset, lo, hi):
        return lo + (hi - lo) * ((i * 0.6180339887 + offset) % 1.0)

    return Look(height=spread(0.0, 1.55, 1.95), build=spread(0.37, 0.85, 1.2), legs=spread(0.71, 0.1, 0.8),
                arms=spread(0.13, 0.1, 0.9), torso=spread(0.53, 0.08, 0.9), head=spread(0.29, 0.55, 0.95))


def figure(xy: jnp.ndarray, heading: jnp.ndarray, gait_phase: jnp.ndarray, look: Look = Look()) -> Figure:
    """The walking figure at `xy` (2,) [m], facing `heading` [rad], at `gait_phase` [rad]."""
    fx, fy = jnp.cos(heading), jnp.sin(heading)  # forward
    lx, ly = -fy, fx  # left
    z, b = look.height / 1.75, look.build
    rows = []
    for _, lateral, top, length, radius, shade, amplitude in _LIMBS:
        angle = amplitude * jnp.sin(gait_phase)
        reach, drop = z * length * jnp.sin(angle), z * length * jnp.cos(angle)
        bx, by = xy[0] + b * lateral * lx, xy[1] + b * lateral * ly
        rows.append((bx, by, z * top, bx + reach * fx, by + reach * fy, z * top - drop, b * radius,
                     getattr(look, shade)))
    rows.append((xy[0], xy[1], z * 0.98, xy[0], xy[1], z * 1.40, b * 0.17, look.torso))  # torso
    rows.append((xy[0], xy[1], z * 1.62, xy[0], xy[1], z * 1.63, z * 0.11, look.head))  # head
    return Figure(*(jnp.stack([jnp.asarray(r[i], jnp.float32) for r in rows]) for i in range(8)))


def _wave(x):
    """Triangle wave in [-1, 1], period 1: a cheap, sharp-cornered stand-in for a sine."""
    return 4.0 * jnp.abs(x - jnp.floor(x + 0.5)) - 1.0


def _texture(x, y, z):
    """Procedural wall texture in [-1, 1]: slanted bands crossed by horizontal ones."""
    return jnp.clip(3.0 * _wave(0.8 * (x + y) + 0.3 * z) * _wave(0.6 * z - 0.35 * (x - y)), -1.0, 1.0)


def _floor_texture(x, y):
    """Floor tiles in [-1, 1], 0.5 m, soft-edged."""
    return jnp.clip(3.0 * _wave(x) * _wave(y), -1.0, 1.0)


def image_size(params) -> tuple[int, int]:
    """(width, height) [px] of the env's camera, as Python ints (they fix array shapes)."""
    return int(params.camera.davis.width), int(params.camera.davis.height)


def _capsules(params, fig: Figure, owner, pose, uu, vv, nearest, shade, who):
    """Draws `fig`'s capsules (`owner` (L,): whose each is) over the per-pixel nearest depth,
    shade and owner so far (`owner` and `who` None: nobody else to tell apart); the limbs are
    unrolled in Python so that XLA fuses them into one pass over the pixels."""
    fx, fy, cx, cy = params.camera.davis.fx, params.camera.davis.fy, params.camera.davis.cx, params.camera.davis.cy
    mount, near = params.camera.cam_mount, params.camera.cam_near
    px0, py0 = lidar.to_frame(fig.x0, fig.y0, pose)
    px1, py1 = lidar.to_frame(fig.x1, fig.y1, pose)
    front = (px0 > near) & (px1 > near)
    d0, d1 = jnp.maximum(px0, near), jnp.maximum(px1, near)
    u0 = cx - fx * py0 / d0
    u1 = cx - fx * py1 / d1
    v0 = cy - fy * (fig.z0 - mount) / d0
    v1 = cy - fy * (fig.z1 - mount) / d1
    du, dv = u1 - u0, v1 - v0
    inv_length2 = 1.0 / jnp.maximum(du * du + dv * dv, 1e-6)
    radius_px = fx * fig.radius / (0.5 * (d0 + d1))  # per limb, at its middle's depth
    radius2 = jnp.where(front, radius_px * radius_px, -1.0)
    for i in range(fig.radius.shape[0]):
        q = jnp.clip(((uu - u0[i]) * du[i] + (vv - v0[i]) * dv[i]) * inv_length2[i], 0.0, 1.0)
        gu = uu - u0[i] - q * du[i]
        gv = vv - v0[i] - q * dv[i]
        limb_depth = d0[i] + q * (d1[i] - d0[i])
        closer = (gu * gu + gv * gv <= radius2[i]) & (limb_depth < nearest)
        nearest = jnp.where(closer, limb_depth, nearest)
        shade = jnp.where(closer, fig.shade[i], shade)
        if who is not None:
            who = jnp.where(closer, owner[i], who)
    return nearest, shade, who


def _tight_box(mask: jnp.ndarray) -> jnp.ndarray:
    """(4,) u0, v0, u1, v1 [px] of the mask's pixels; all -1 if it has none."""
    h, w = mask.shape
    cols, rows = jnp.any(mask, 0), jnp.any(mask, 1)
    iu, iv = jnp.arange(w), jnp.arange(h)
    box = jnp.stack([jnp.min(jnp.where(cols, iu, w)), jnp.min(jnp.where(rows, iv, h)),
                     jnp.max(jnp.where(cols, iu + 1, 0)), jnp.max(jnp.where(rows, iv + 1, 0))]).astype(jnp.float32)
    return jnp.where(jnp.any(cols), box, -1.0)


def render(params, view: View, segments: jnp.ndarray, circles: jnp.ndarray, pose: jnp.ndarray, fig: Figure,
           others: Figure | None = None) -> Frame:
    """One frame from the camera at `pose` (3,) = x, y, theta.

    Args:
      params: the env's `Params` (the camera's intrinsics, mount and image size; the size must be
        concrete, not traced).
      view: the scene's appearance.
      segments: (S, 4) walls x0, y0, x1, y1 [m]; circles: (C, 3) obstacles x, y, r [m].
      fig: the pedestrian (`figure`).
      others: the crowd's figures, a `Figure` of (N, L) arrays (`figure` vmapped), or None.
    """
    w, h = image_size(params)
    fx, fy, cx, cy = params.camera.davis.fx, params.camera.davis.fy, params.camera.davis.cx, params.camera.davis.cy
    mount = params.camera.cam_mount
    u = jnp.arange(w, dtype=jnp.float32) + 0.5
    v = jnp.arange(h, dtype=jnp.float32) + 0.5
    k = -(u - cx) / fx  # column ray (1, k) in the camera frame: depth = distance along x
    slope = -(v - cy) / fy  # row: z = mount + slope * depth

    # Walls and obstacles: nearest hit per column (jaxnav.lidar's ray casts, rays against all).
    norm = jnp.sqrt(1.0 + k * k)
    ux, uy = (1.0 / norm)[None, :], (k / norm)[None, :]
    ax, ay = lidar.to_frame(segments[:, 0], segments[:, 1], pose)
    bx, by = lidar.to_frame(segments[:, 2], segments[:, 3], pose)
    ox, oy = lidar.to_frame(circles[:, 0], circles[:, 1], pose)
    walls = lidar.ray_segments(ux, uy, ax[:, None], ay[:, None], bx[:, None], by[:, None])
    pillars = lidar.ray_circles(ux, uy, ox[:, None], oy[:, None], circles[:, 2:3])
    distance = jnp.minimum(jnp.min(walls, 0, initial=jnp.inf), jnp.min(pillars, 0, initial=jnp.inf))
    depth_col = jnp.minimum(distance / norm, _FAR)  # along the optical axis

    # World point of each column's hit, for the texture.
    cos, sin = jnp.cos(pose[2]), jnp.sin(pose[2])
    hx = pose[0] + depth_col * (cos - k * sin)
    hy = pose[1] + depth_col * (sin + k * cos)
    z_wall = mount + slope[:, None] * depth_col[None, :]  # (H, W)
    wall = view.wall_mean + view.wall_contrast * _texture(hx[None, :], hy[None, :], z_wall)

    floor_depth = jnp.where(slope < 0, mount / jnp.maximum(-slope, 1e-6), _FAR)[:, None]  # (H, 1)
    fxw = pose[0] + floor_depth * (cos - k[None, :] * sin)
    fyw = pose[1] + floor_depth * (sin + k[None, :] * cos)
    floor = view.floor_mean + view.floor_contrast * _floor_texture(fxw, fyw)

    on_floor = floor_depth < depth_col[None, :]
    on_wall = ~on_floor & (z_wall <= view.wall_height) & (depth_col[None, :] < _FAR)
    scene = jnp.where(on_floor, floor, jnp.where(on_wall, wall, view.ceiling))
    scene_depth = jnp.where(on_floor, floor_depth, jnp.where(on_wall, depth_col[None, :], _FAR))

    # The people: capsules projected to the image, nearest limb per pixel, and whose it is
    # (0 the followed pedestrian, k other k).
    uu, vv = u[None, :], v[:, None]
    count = 0 if others is None else others.radius.shape[0]
    who = jnp.zeros((h, w), jnp.int32) if count else None  # whose each pixel is, with others to tell apart
    nearest, shade, who = _capsules(params, fig, jnp.zeros(fig.radius.shape, jnp.int32), pose, uu, vv,
                                    jnp.full((h, w), 2 * _FAR), jnp.zeros((h, w)), who)
    if count:
        owner = jnp.broadcast_to(jnp.arange(1, count + 1)[:, None], others.radius.shape).reshape(-1)
        nearest, shade, who = _capsules(params, jax.tree.map(lambda a: a.reshape(-1), others), owner, pose, uu, vv,
                                        nearest, shade, who)
    person = nearest < scene_depth
    mask = person & (who == 0) if count else person

    intensity = jnp.clip(jnp.where(person, shade, scene), 0.02, 1.0)
    depth = jnp.where(person, nearest, scene_depth)
    others_box = jnp.stack([_tight_box(person & (who == k)) for k in range(1, count + 1)]) if count else \
        jnp.zeros((0, 4), jnp.float32)
    return Frame(intensity, depth, mask, _tight_box(mask), others_box)
