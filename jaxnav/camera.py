"""DAVIS346 event-camera geometry and the co-located RealSense depth read (SPEC: Sensors).

The camera sits at the robot's centre, `cam_mount` metres above the floor, looking forward. Its
image frame has u to the right and v down; a robot-frame point (x forward, y left, z up) lands at
u = cx - fx y / x, v = cy - fy (z - mount) / x. The pedestrian is a vertical cylinder of radius
`ped_half_width` and height `ped_height`; its box is the projection of that cylinder, clipped to
the image.
"""

from typing import NamedTuple

import jax.numpy as jnp

from jaxnav import lidar


class Target(NamedTuple):
    """What an ideal detector would see of the pedestrian this step."""

    visible: jnp.ndarray  # () bool: in front, enough of the body in the image, line of sight clear
    x_box: jnp.ndarray  # () px, centre column of the visible box
    box: jnp.ndarray  # (4,) u0, v0, u1, v1 [px], clipped to the image
    depth: jnp.ndarray  # () m, RealSense z-depth read at the box centre (noise-free)
    range: jnp.ndarray  # () m, sensor to the pedestrian's centre
    bearing: jnp.ndarray  # () rad, of the pedestrian's centre in the robot frame
    image_speed: jnp.ndarray  # () px/s, how fast the body's centre column moves in the image


def intrinsics(fx, fy, cx, cy) -> jnp.ndarray:
    """(3, 3) pinhole camera matrix K."""
    return jnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], jnp.float32)


def homography(params) -> jnp.ndarray:
    """tf_DAVIS->RealSense (paper Eq. 3) for co-located cameras: K_rs K_davis^-1, (3, 3)."""
    fx, fy, cx, cy = params.cam_fx, params.cam_fy, params.cam_cx, params.cam_cy
    k_davis_inv = jnp.array([[1 / fx, 0.0, -cx / fx], [0.0, 1 / fy, -cy / fy], [0.0, 0.0, 1.0]])
    return intrinsics(params.rs_fx, params.rs_fy, params.rs_cx, params.rs_cy) @ k_davis_inv


def observe_target(params, local: lidar.Local, vel: jnp.ndarray, ped_vel_local: jnp.ndarray) -> Target:
    """The pedestrian's box, visibility and depth from the robot (see module docstring).

    Args:
      params: env `Params`.
      local: obstacles in the robot frame; its last circle is the pedestrian.
      vel: (2,) robot v [m/s], w [rad/s].
      ped_vel_local: (2,) pedestrian velocity rotated into the robot frame [m/s].
    """
    x, y = local.pedestrian
    front = x > params.cam_near
    xs = jnp.maximum(x, params.cam_near)
    fx, fy, cx, cy = params.cam_fx, params.cam_fy, params.cam_cx, params.cam_cy
    u_left = cx - fx * (y + params.ped_half_width) / xs
    u_right = cx - fx * (y - params.ped_half_width) / xs
    v_top = cy - fy * (params.ped_height - params.cam_mount) / xs
    v_bottom = cy + fy * params.cam_mount / xs
    u0, u1 = jnp.clip(u_left, 0, params.cam_width), jnp.clip(u_right, 0, params.cam_width)
    v0, v1 = jnp.clip(v_top, 0, params.cam_height), jnp.clip(v_bottom, 0, params.cam_height)
    enough = (u1 - u0) >= params.min_visible * (u_right - u_left)
    visible = front & enough & ~lidar.occluded(local, x, y)
    x_box = 0.5 * (u0 + u1)

    # d/dt of u = cx - fx y / x, with the relative motion in the rotating robot frame.
    v, w = vel[0], vel[1]
    dx = ped_vel_local[0] - v + w * y
    dy = ped_vel_local[1] - w * x
    image_speed = -fx * (dy * xs - y * dx) / (xs * xs)

    depth, in_depth_image = read_depth(params, x, y, x_box, 0.5 * (v0 + v1))
    return Target(
        visible=visible & in_depth_image,
        x_box=x_box,
        box=jnp.stack([u0, v0, u1, v1]),
        depth=depth,
        range=jnp.sqrt(x * x + y * y),
        bearing=jnp.arctan2(y, x),
        image_speed=image_speed,
    )


def read_depth(params, x, y, u, v):
    """RealSense z-depth [m] of the pedestrian at DAVIS pixel (u, v), and whether it maps in-image.

    The pixel goes through the homography into the RealSense image and back out as a ray; the
    ray meets the pedestrian's cylinder (radius `ped_radius`, centre (x, y) in the robot frame).
    A ray that passes beside the body reads the depth of its closest approach: the depth image
    here holds only the pedestrian's silhouette.
    """
    h = homography(params)  # constant under jit; applied with scalar arithmetic (fast on CPU)
    w = h[2, 0] * u + h[2, 1] * v + h[2, 2]
    xr = (h[0, 0] * u + h[0, 1] * v + h[0, 2]) / w
    yr = (h[1, 0] * u + h[1, 1] * v + h[1, 2]) / w
    inside = (xr >= 0) & (xr <= params.rs_width) & (yr >= 0) & (yr <= params.rs_height)
    k = -(xr - params.rs_cx) / params.rs_fx  # ray (1, k) in the robot frame
    a = 1.0 + k * k
    b = x + k * y
    c = x * x + y * y - params.ped_radius**2
    disc = b * b - a * c
    s = (b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
    return jnp.maximum(s, 0.0), inside
