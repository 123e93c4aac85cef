"""DAVIS346 event-camera geometry and the co-located RealSense depth read (docs/world.md: Camera, Depth).

The camera sits at the robot's centre, `cam_mount` metres above the floor, looking forward. Its
image frame has u to the right and v down; a robot-frame point (x forward, y left, z up) lands at
u = cx - fx y / x, v = cy - fy (z - mount) / x. The pedestrian is a vertical cylinder of radius
`ped_half_width` and height `ped_height`; its box is the projection of that cylinder, clipped to
the image. The depth camera reads the scene along the ray of a pixel: the pedestrian, a wall or
an obstacle, whichever is closer (`read_depth`), so a box that misses the body reads what is
behind it.
"""

import math
from typing import NamedTuple

import jax.numpy as jnp
from flax import struct

from jaxnav import checks, lidar


class Target(NamedTuple):
    """What an ideal detector would see of the pedestrian this step."""

    visible: jnp.ndarray  # () bool: in front, enough of the body in the image, line of sight clear
    x_box: jnp.ndarray  # () px, centre column of the visible box
    offset: jnp.ndarray  # () |x_box - cx| / cx: 0 at the image centre, 1 at its side borders
    box: jnp.ndarray  # (4,) u0, v0, u1, v1 [px], clipped to the image
    depth: jnp.ndarray  # () m, RealSense z-depth read at the box centre (noise-free)
    range: jnp.ndarray  # () m, sensor to the pedestrian's centre
    bearing: jnp.ndarray  # () rad, of the pedestrian's centre in the robot frame
    image_speed: jnp.ndarray  # () px/s, how fast the body's centre column moves in the image
    walk_speed: jnp.ndarray  # () m/s, the pedestrian's own speed (gait: events even at rest in the image)
    row: jnp.ndarray  # () px, centre row of the visible box
    behind: jnp.ndarray  # () m, from the pedestrian's centre to the first wall or obstacle behind them (`behind`)
    # Among others (`crowding`; without a crowd: 0, inf and x_box):
    covered: jnp.ndarray = 0.0  # () the largest share of the box's width behind a nearer person's box
    apart: jnp.ndarray = math.inf  # () |x_box - the nearest other visible person's| / the box's width
    neighbour_x: jnp.ndarray = 0.0  # () px, that person's box centre column


@struct.dataclass
class Intrinsics:
    """A pinhole camera's intrinsics (a pytree: vmapped with `Params` for domain randomisation)."""

    fx: float  # px, focal length along u
    fy: float  # px, along v
    cx: float  # px, principal point
    cy: float  # px
    width: float  # px, image size
    height: float  # px

    def matrix(self) -> jnp.ndarray:
        """(3, 3) pinhole camera matrix K."""
        return jnp.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], jnp.float32)


DAVIS346 = Intrinsics(fx=293.0, fy=293.0, cx=173.0, cy=130.0, width=346.0, height=260.0)  # the event camera
REALSENSE = Intrinsics(fx=385.0, fy=385.0, cx=320.0, cy=240.0, width=640.0, height=480.0)  # D435 depth, 640 x 480


@struct.dataclass
class CameraParams:
    """The event camera and the depth camera beside it; `Params.camera`."""

    davis: Intrinsics = DAVIS346  # px: fx, fy 293, principal point (173, 130), 346 x 260
    cam_mount: float = 0.8  # m above the floor
    cam_near: float = 0.2  # m, nothing closer is imaged
    min_visible: float = 0.5  # fraction of the body's width that must be in the image
    # Depth camera (RealSense D435 depth stream, 640 x 480)
    realsense: Intrinsics = REALSENSE  # px: fx, fy 385, principal point (320, 240), 640 x 480
    depth_noise_2m: float = 0.015  # m, std of the depth reading at 2 m; grows with depth^2
    rs_range_max: float = 10.0  # m, the depth read where the ray meets nothing

    def check(self) -> None:
        """ValueError naming the first field out of its range."""
        check_intrinsics("davis", self.davis)
        check_intrinsics("realsense", self.realsense)
        checks.fields(self, skip=("davis", "realsense"), positive=("cam_mount", "cam_near", "rs_range_max"),
                      non_negative=("depth_noise_2m",), fractions=("min_visible",))


def check_intrinsics(name: str, value) -> None:
    """ValueError naming `name.field` unless `value` is an `Intrinsics` of positive finite numbers."""
    if not isinstance(value, Intrinsics):
        raise ValueError(f"{name}: expected jaxnav.camera.Intrinsics, got {value!r}")
    for field in ("fx", "fy", "cx", "cy", "width", "height"):
        x = getattr(value, field)
        if not checks.number(x) or x <= 0:
            raise ValueError(f"{name}.{field}: expected a positive number [px], got {x!r}")


def homography(params) -> jnp.ndarray:
    """tf_DAVIS->RealSense (paper Eq. 3) for co-located cameras: K_rs K_davis^-1, (3, 3)."""
    davis = params.camera.davis
    fx, fy, cx, cy = davis.fx, davis.fy, davis.cx, davis.cy
    k_davis_inv = jnp.array([[1 / fx, 0.0, -cx / fx], [0.0, 1 / fy, -cy / fy], [0.0, 0.0, 1.0]])
    return params.camera.realsense.matrix() @ k_davis_inv


def observe_target(params, local: lidar.Local, vel: jnp.ndarray, ped_vel_local: jnp.ndarray) -> Target:
    """The pedestrian's box, visibility and depth from the robot (see module docstring).

    Args:
      params: env `Params`.
      local: obstacles in the robot frame; its last circle is the pedestrian.
      vel: (2,) robot v [m/s], w [rad/s].
      ped_vel_local: (2,) pedestrian velocity rotated into the robot frame [m/s].
    """
    x, y = local.pedestrian
    return _observe(params, local, x, y, vel, ped_vel_local, local.cx.shape[0] - 1)


def observe_crowd(params, local: lidar.Local, count: int, vel: jnp.ndarray, crowd_vel_local: jnp.ndarray) -> Target:
    """What an ideal detector sees of each of the `count` others (a `Target` of (N,) fields): as
    `observe_target` sees the followed person, each hidden by walls, obstacles, the followed
    person and the other others on its line of sight.

    Args:
      local: obstacles in the robot frame, the crowd's `count` circles just before the
        pedestrian's (`lidar.local_obstacles` with `others`).
      crowd_vel_local: (N, 2) their velocities rotated into the robot frame [m/s].
    """
    first = local.cx.shape[0] - count - 1
    mine = slice(first, first + count)
    return _observe(params, local, local.cx[mine], local.cy[mine], vel, (crowd_vel_local[:, 0], crowd_vel_local[:, 1]),
                    jnp.arange(first, first + count))


def _observe(params, local: lidar.Local, x, y, vel, body_vel, own) -> Target:
    """The `Target` of the body (bodies: (N,) x, y) at x, y in the robot frame, moving at `body_vel`
    (vx, vy), whose own circle in `local` is `own` (it neither hides nor backs itself)."""
    box, in_view = project_body(params, x, y)
    u0, v0, u1, v1 = box[..., 0], box[..., 1], box[..., 2], box[..., 3]
    visible = in_view & ~lidar.occluded(local, x, y, own)
    x_box = 0.5 * (u0 + u1)
    cx = params.camera.davis.cx
    depth, in_depth_image = read_depth(params, local, x_box, 0.5 * (v0 + v1))
    return Target(
        visible=visible & in_depth_image,
        x_box=x_box,
        offset=jnp.abs(x_box - cx) / cx,
        box=box,
        depth=depth,
        range=jnp.sqrt(x * x + y * y),
        bearing=jnp.arctan2(y, x),
        image_speed=image_speed(params, x, y, vel, body_vel),
        walk_speed=jnp.sqrt(body_vel[0] ** 2 + body_vel[1] ** 2),
        row=0.5 * (v0 + v1),
        behind=behind(params, local, x, y, own),
        covered=jnp.zeros_like(x_box),
        apart=jnp.full_like(x_box, jnp.inf),
        neighbour_x=x_box,
    )


def crowding(target: Target, views: Target) -> tuple[Target, Target]:
    """The followed person's `target` and the others' `views` ((N,) fields) with each one's place
    among the rest in the image, what makes a detector miss or merge them: `covered`, the largest
    share of its box's width that one nearer visible person's box overlaps (partial occlusion);
    `apart`, the distance from its box centre to the nearest other visible person's, in its own
    box widths, and that one's column `neighbour_x`."""
    every = [jnp.concatenate([a[None], b]) for a, b in
             ((target.box[..., 0], views.box[..., 0]), (target.box[..., 2], views.box[..., 2]),
              (target.x_box, views.x_box), (target.range, views.range), (target.visible, views.visible))]
    u0, u1, x, r, seen = every
    n = x.shape[0]
    width = jnp.maximum(u1 - u0, 1e-3)
    others = seen[None, :] & ~jnp.eye(n, dtype=bool)  # [i, j]: j is another visible person
    overlap = jnp.maximum(jnp.minimum(u1[:, None], u1[None, :]) - jnp.maximum(u0[:, None], u0[None, :]), 0.0)
    covered = jnp.max(jnp.where(others & (r[None, :] < r[:, None]), overlap, 0.0), 1) / width
    gap = jnp.where(others, jnp.abs(x[:, None] - x[None, :]), jnp.inf)
    nearest = jnp.min(gap, 1)
    # The first at the minimum (a min over indices vectorises, argmin does not); itself when none.
    j = jnp.min(jnp.where(gap == nearest[:, None], jnp.arange(n), n - 1), 1)
    neighbour = jnp.where(jnp.isfinite(nearest), x[j], x)
    apart = nearest / width
    split = lambda v: (v[0], v[1:])  # noqa: E731
    (c0, c1), (a0, a1), (n0, n1) = split(covered), split(apart), split(neighbour)
    return (target._replace(covered=c0, apart=a0, neighbour_x=n0),
            views._replace(covered=c1, apart=a1, neighbour_x=n1))


def behind(params, local: lidar.Local, x=None, y=None, own=None) -> jnp.ndarray:
    """() m from the pedestrian's centre to the first wall or obstacle behind them, on the
    camera's ray through that centre: a near background fires events beside the body, where the
    detector loses and misplaces it. Nothing within the world's culling radius (or the depth
    camera's range) reads as far as `rs_range_max` from the camera. Of another body: x, y (N,)
    and `own` (N,), the index of each one's circle in `local`."""
    if x is None:
        x, y = local.pedestrian
    own = local.cx.shape[0] - 1 if own is None else own
    dist = jnp.sqrt(x * x + y * y)
    ux, uy = (x / jnp.maximum(dist, 1e-6))[..., None], (y / jnp.maximum(dist, 1e-6))[..., None]
    circles = lidar.ray_circles(ux, uy, local.cx, local.cy, local.cr)
    circles = jnp.where(jnp.arange(local.cx.shape[0]) != jnp.asarray(own)[..., None], circles, jnp.inf)
    hits = jnp.concatenate([jnp.broadcast_to(lidar.ray_segments(ux, uy, local.ax, local.ay, local.bx, local.by),
                                             (*circles.shape[:-1], local.ax.shape[0])), circles], -1)
    first = jnp.min(jnp.where(hits > dist[..., None], hits, jnp.inf), -1)
    return jnp.minimum(first, params.camera.rs_range_max) - dist


def project_body(params, x, y):
    """The box (4,) u0, v0, u1, v1 [px] of the body's cylinder centred at (x, y) in the robot frame,
    clipped to the image, and whether it is in front with `min_visible` of its width in view
    (x, y (N,): boxes (N, 4))."""
    front = x > params.camera.cam_near
    xs = jnp.maximum(x, params.camera.cam_near)
    davis = params.camera.davis
    fx, fy, cx, cy = davis.fx, davis.fy, davis.cx, davis.cy
    u_left = cx - fx * (y + params.person.ped_half_width) / xs
    u_right = cx - fx * (y - params.person.ped_half_width) / xs
    v_top = cy - fy * (params.person.ped_height - params.camera.cam_mount) / xs
    v_bottom = cy + fy * params.camera.cam_mount / xs
    u0, u1 = jnp.clip(u_left, 0, davis.width), jnp.clip(u_right, 0, davis.width)
    v0, v1 = jnp.clip(v_top, 0, davis.height), jnp.clip(v_bottom, 0, davis.height)
    enough = (u1 - u0) >= params.camera.min_visible * (u_right - u_left)
    return jnp.stack([u0, v0, u1, v1], -1), front & enough


def image_speed(params, x, y, vel, ped_vel_local):
    """() px/s: d/dt of the column u = cx - fx y / x of a point at (x, y) in the robot frame moving
    at `ped_vel_local` (2,) m/s, seen from a robot driving at `vel` (2,) = v [m/s], w [rad/s]."""
    xs = jnp.maximum(x, params.camera.cam_near)
    v, w = vel[0], vel[1]
    dx = ped_vel_local[0] - v + w * y  # relative motion in the rotating robot frame
    dy = ped_vel_local[1] - w * x
    return -params.camera.davis.fx * (dy * xs - y * dx) / (xs * xs)


def read_depth(params, local: lidar.Local, u, v):
    """RealSense z-depth [m] at DAVIS pixel (u, v), and whether the pixel maps into its image.

    The pixel goes through the homography into the RealSense image and back out as a horizontal
    ray (the walls, obstacles and the pedestrian's cylinder are vertical); the depth is that of
    the first surface the ray meets, `rs_range_max` where it meets none.
    """
    h = homography(params)  # constant under jit; applied with scalar arithmetic (fast on CPU)
    w = h[2, 0] * u + h[2, 1] * v + h[2, 2]
    xr = (h[0, 0] * u + h[0, 1] * v + h[0, 2]) / w
    yr = (h[1, 0] * u + h[1, 1] * v + h[1, 2]) / w
    inside = (xr >= 0) & (xr <= params.camera.realsense.width) & (yr >= 0) & (yr <= params.camera.realsense.height)
    k = -(xr - params.camera.realsense.cx) / params.camera.realsense.fx  # ray (1, k) in the robot frame
    norm = jnp.sqrt(1.0 + k * k)
    ux, uy = 1.0 / norm, k / norm
    rx, ry = ux[..., None], uy[..., None]  # rays (one, or (N,)) against every segment and circle
    r = jnp.min(lidar.ray_segments(rx, ry, local.ax, local.ay, local.bx, local.by), -1, initial=jnp.inf)
    r = jnp.minimum(r, jnp.min(lidar.ray_circles(rx, ry, local.cx, local.cy, local.cr), -1))
    depth = jnp.where(jnp.isfinite(r), r * ux, params.camera.rs_range_max)
    return jnp.minimum(depth, params.camera.rs_range_max), inside
