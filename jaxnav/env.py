"""The human-following env: composes robot, pedestrian, sensors, detection and reward.

`reset(params, config, key)` and `step(params, config, state, action)` are pure functions of one
episode; `FollowEnv` wraps them as a brax `Env` so brax's wrappers and trainers run on it. Batching
and auto-reset live in `jaxnav.wrappers`, nowhere else.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import camera, crowd, lidar, pedestrian, reward, robot
from jaxnav.detection import DEFAULT_NOISE_MODEL, ExternalDetector, GaussianDetector, TableDetector, load_noise_model
from jaxnav.maps import resolve
from jaxnav.scenario import MAX_WALK_SPEED, Scenario, ScenarioError, StartRegion, check_crowd, check_route
from jaxnav.world import World, build_world, pick, pooled, stack_worlds

with contextlib.redirect_stdout(io.StringIO()):  # mujoco's MJX prints that its GPU backend is absent
    from brax.envs import base as brax_base

OBS_NAMES = ("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")  # m/s, rad/s, px, m, m, rad
MAX_CROWD = 64  # other pedestrians at most (EnvConfig.crowd)


@struct.dataclass
class Params:
    """Everything physical: constants, noise scales, reward weights, the map. A pytree, so a batch
    of Params can be vmapped for domain randomisation. Defaults from the paper (Table 1) and docs/world.md."""

    world: World
    detector: Any = GaussianDetector()  # a detection model (jaxnav.detection); make_env's default: the shipped table
    # Robot (Pioneer 3-AT)
    dt: float = 0.1  # s, control period
    dv_max: float = 0.2  # m/s per step (2 m/s^2)
    dw_max: float = 0.5  # rad/s per step (5.24 rad/s^2, rounded as in the paper)
    v_min: float = 0.0  # m/s
    v_max: float = 1.0  # m/s
    w_max: float = 0.5  # rad/s
    robot_radius: float = 0.30  # m, collision radius for geometry checks
    # Pedestrian
    ped_speed: float = 0.7  # m/s
    ped_radius: float = 0.25  # m, as the LIDAR and the depth camera see it
    ped_half_width: float = 0.25  # m, half the body's width for the camera box
    ped_height: float = 1.75  # m
    ped_stride: float = 1.0  # m walked per gait cycle
    # Event camera (DAVIS346)
    davis: camera.Intrinsics = camera.DAVIS346  # px: fx, fy 293, principal point (173, 130), 346 x 260
    cam_mount: float = 0.8  # m above the floor
    cam_near: float = 0.2  # m, nothing closer is imaged
    min_visible: float = 0.5  # fraction of the body's width that must be in the image
    # Depth camera (RealSense D435 depth stream, 640 x 480)
    realsense: camera.Intrinsics = camera.REALSENSE  # px: fx, fy 385, principal point (320, 240), 640 x 480
    depth_noise_2m: float = 0.015  # m, std of the depth reading at 2 m; grows with depth^2
    rs_range_max: float = 10.0  # m, the depth read where the ray meets nothing
    # LIDAR (Hokuyo URG-04LX class)
    lidar_fov: float = math.radians(240.0)  # rad
    lidar_range_min: float = 0.02  # m
    lidar_range_max: float = 5.6  # m; beams with no return read this
    lidar_noise: float = 0.01  # m, std per reading
    # Task (paper Sec. 4.6, 4.8)
    x_target: float = 173.0  # px
    d_target: float = 2.0  # m
    d_ped_min: float = 1.0  # m
    d_ped_max: float = 3.0  # m
    d_col_min: float = 0.5  # m
    success_px: float = 1.0  # px, |e_x| below this and |e_d| below success_m pay r_success
    success_m: float = 0.1  # m
    r_success: float = 500.0
    r_fail: float = -500.0  # collision, d_ped out of [d_ped_min, d_ped_max]
    r_lost: float = -500.0  # pedestrian lost for more than lost_time
    k_dist: float = 10.0  # per m^2: |e_d| = 0.3 m costs 0.9 per step
    k_x: float = 1e-3  # per px^2: |e_x| = 30 px costs 0.9 per step
    alpha: float = 4.0  # per m^2: the centring weight halves at |e_d| = 0.5 m
    lost_time: float = 4.0  # s
    time_limit: float = 120.0  # s, truncation
    # Start region (from the scenario; see jaxnav.scenario.StartRegion)
    start_distance: tuple = (1.5, 2.5)  # m
    start_lateral: tuple = (-0.3, 0.3)  # m
    start_heading: tuple = (-0.2, 0.2)  # rad
    start_fraction: tuple = (0.0, 0.6)
    # Pedestrian motion when EnvConfig.motion is "varied" (jaxnav.pedestrian.sample_walk)
    ped_speed_range: tuple = (0.3, 0.9)  # m/s, the episode's base speed
    ped_speed_max: float = 0.9  # m/s, a varied walk's top speed: below the robot's v_max, so it can catch up
    ped_swing: float = 0.3  # the speed swings by up to this fraction of the base, over 8-20 s
    ped_pause_prob: float = 0.5  # each of the pedestrian.PAUSES pauses happens with this probability
    ped_pause_s: tuple = (1.0, 4.0)  # s, a pause's length
    # The crowd (EnvConfig.crowd others; jaxnav.crowd: Helbing and Molnar 1995's social force model)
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
    # Association, with a crowd: the box nearest the last one, within a gate that opens while none is taken (ours)
    assoc_gate_px: float = 50.0  # px, the gate right after a step with a box
    assoc_gate_growth_px: float = 25.0  # px added per step without one


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings: they fix array shapes or the computation, so changing them recompiles."""

    num_beams: int = 683  # LIDAR beams over lidar_fov
    lidar_mode: str = "nearest"  # "nearest": closest return only; "scan": every beam each step
    band: str = "true"  # which distance ends an episode outside [d_ped_min, d_ped_max]: "true" or "measured"
    motion: str = "constant"  # the pedestrian's speed: "constant" (ped_speed, the paper) or "varied" (per episode)
    crowd: int = 0  # other pedestrians in every episode (jaxnav.crowd); 0: the paper's one person

    def __post_init__(self):
        if isinstance(self.crowd, bool) or not isinstance(self.crowd, int) or not 0 <= self.crowd <= MAX_CROWD:
            raise ValueError(f"crowd: expected an integer in [0, {MAX_CROWD}] (other pedestrians), got {self.crowd!r}")
        if self.motion not in ("constant", "varied"):
            raise ValueError(f"motion: expected 'constant' or 'varied', got {self.motion!r}")
        if self.band not in ("true", "measured"):
            raise ValueError(f"band: expected 'true' or 'measured' (the distance that ends an episode), got {self.band!r}")
        if self.lidar_mode not in ("nearest", "scan"):
            raise ValueError(f"lidar_mode: expected 'nearest' or 'scan', got {self.lidar_mode!r}")
        if not isinstance(self.num_beams, int) or self.num_beams < 2:
            raise ValueError(f"num_beams: expected an integer >= 2, got {self.num_beams!r}")


@struct.dataclass
class Sim:
    """One episode's world state (brax's `State.pipeline_state`)."""

    pose: jnp.ndarray  # (3,) x [m], y [m], theta [rad]
    vel: jnp.ndarray  # (2,) v [m/s], w [rad/s]
    ped_s: jnp.ndarray  # () m walked along the path
    ped_xy: jnp.ndarray  # (2,) m, pedestrian position
    held: jnp.ndarray  # (2,) last detected x_box [px], d_ped [m]
    detected: jnp.ndarray  # () bool, the robot took a box this step (with a crowd: by `associate`)
    lost_steps: jnp.ndarray  # () int32, steps since the last detection (with a crowd: since the box was on the followed person)
    tracker: Any  # the detection model's state (jaxnav.detection), e.g. last step's detected / missed
    steps: jnp.ndarray  # () int32, steps since the episode began
    cause: jnp.ndarray  # () int32, a jaxnav.reward.Cause
    key: jax.Array  # the episode's random stream
    world_id: jnp.ndarray  # () int32, the episode's map in a pool of worlds (0 for one map)
    walk: pedestrian.Walk  # the episode's walking-speed profile ("varied" motion)
    ped_v: jnp.ndarray  # () m/s, the pedestrian's speed over the last step
    box_on: jnp.ndarray  # () int32, whom the robot's box is on this step: 0 the followed person, k other k (1..N), -1 no one
    unassociated: jnp.ndarray  # () int32, steps since the robot last took a box (what widens the association's gate)
    crowd: Any = None  # jaxnav.crowd.Crowd of EnvConfig.crowd others (None: none)


def _lerp(lo_hi, u):
    return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u


def sample_start(params: Params, key: jax.Array) -> tuple[jnp.ndarray, jnp.ndarray]:
    """A random start (paper Alg. 2): the robot's pose (3,) and the pedestrian's arc length ()."""
    u = jax.random.uniform(key, (4,))
    dist = _lerp(params.start_distance, u[0])
    lateral = _lerp(params.start_lateral, u[1])
    heading_err = _lerp(params.start_heading, u[2])
    length = params.world.path_length
    s0 = dist + _lerp(params.start_fraction, u[3]) * (length - dist)
    behind = pedestrian.locate(params.world, s0 - dist, params.ped_speed, params.ped_stride)
    ahead = pedestrian.locate(params.world, s0, params.ped_speed, params.ped_stride)
    left = jnp.stack([-jnp.sin(behind.heading), jnp.cos(behind.heading)])
    xy = behind.xy + lateral * left
    facing = jnp.arctan2(ahead.xy[1] - xy[1], ahead.xy[0] - xy[0])
    return jnp.concatenate([xy, robot.wrap_angle(facing + heading_err)[None]]), s0


class Sensed(struct.PyTreeNode):
    obs: jnp.ndarray  # (6,) v_r, w_r, x_box, d_ped, d_obs, theta_obs
    x_box: jnp.ndarray  # () px, the detected (or held) box centre: obs[2]
    d_ped: jnp.ndarray  # () m, the depth read there (or held): obs[3]
    d_obs: jnp.ndarray  # () m, the LIDAR's closest return: obs[4]
    detected: jnp.ndarray  # () bool: the robot took a box this step (x_box and d_ped are fresh)
    box_on: jnp.ndarray  # () int32, whom that box is on: 0 the followed person, k other k, -1 no one
    tracker: Any  # the detection model's next state
    true_distance: jnp.ndarray  # () m, to the body's front surface along the line of sight
    clearance: jnp.ndarray  # () m
    person_clearance: jnp.ndarray  # () m from the sensor to the nearest other's body (inf without a crowd)
    scan: jnp.ndarray | None  # (num_beams,) m, in "scan" mode


def _sense_target(params: Params, pose, vel, ped: pedestrian.Pedestrian,
                  others=None) -> tuple[lidar.Local, camera.Target, camera.Target | None]:
    """The obstacles in the robot frame, the followed person's view and the others' (None without a
    crowd), each with its place among the rest (`camera.crowding`)."""
    local = lidar.local_obstacles(params.world, pose, ped.xy, params.ped_radius,
                                  None if others is None else crowd.circles(others, params.crowd_radius))
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    ped_vel = jnp.stack([c * ped.velocity[0] + s * ped.velocity[1], c * ped.velocity[1] - s * ped.velocity[0]])
    target = camera.observe_target(params, local, vel, ped_vel)
    if others is None:
        return local, target, None
    vx, vy = others.velocity[:, 0], others.velocity[:, 1]
    views = camera.observe_crowd(params, local, others.xy.shape[0], vel, jnp.stack([c * vx + s * vy, c * vy - s * vx], -1))
    return (local, *camera.crowding(target, views))


def people_of(params: Params, sim: Sim) -> tuple[camera.Target, camera.Target | None]:
    """What an ideal detector sees of the pedestrian and of the others ((N,) fields; None without
    a crowd) in the episode state `sim`: the conditions the detection model looked up at that step
    (one episode; vmap for a batch)."""
    params = _on_map(params, sim.world_id)
    ped = pedestrian.locate(params.world, sim.ped_s, sim.ped_v, params.ped_stride)
    return _sense_target(params, sim.pose, sim.vel, ped, sim.crowd)[1:]


def target_of(params: Params, sim: Sim) -> camera.Target:
    """The pedestrian's part of `people_of`."""
    return people_of(params, sim)[0]


def associate(params: Params, last_x, unassociated, detected, x_box, box_on) -> tuple[jnp.ndarray, ...]:
    """The robot's box among the step's candidates: the one nearest the last box taken (`last_x`
    px), if within the gate assoc_gate_px + assoc_gate_growth_px x `unassociated` (steps since a
    box was last taken). After a miss the gate widens, so a lost track takes whichever box is
    nearest: on a crossing the box may stay on someone else until they leave the gate.

    Args:
      detected, x_box, box_on: (C,) the candidates: reported, centre column [px], whom on.
    Returns:
      taken () bool, x_box () px, box_on () int32 (-1 when none is taken).
    """
    dist = jnp.where(detected, jnp.abs(x_box - last_x), jnp.inf)
    nearest = jnp.min(dist)
    # The first candidate at the minimum; a min over indices vectorises, argmin does not.
    i = jnp.min(jnp.where(dist == nearest, jnp.arange(dist.shape[0]), dist.shape[0] - 1))
    taken = nearest <= params.assoc_gate_px + params.assoc_gate_growth_px * unassociated
    return taken, x_box[i], jnp.where(taken, box_on[i], -1)


def person_gap(params: Params, sim: Sim) -> jnp.ndarray:
    """() m between the robot's body and the nearest other's (surface to surface; inf without a
    crowd): what the social metrics of the shared evaluation read (train.evaluate)."""
    if sim.crowd is None:
        return jnp.asarray(jnp.inf, jnp.float32)
    d = jnp.sqrt(jnp.sum((sim.crowd.xy - sim.pose[:2]) ** 2, -1))
    return jnp.min(d) - params.crowd_radius - params.robot_radius


def observe(params: Params, config: EnvConfig, pose, vel, ped: pedestrian.Pedestrian, held, tracker, key,
            others=None, unassociated=0) -> Sensed:
    """All sensors, the detection model (with its state `tracker`) and hold-last-value; `held`
    None means use the truth. The depth is read at the taken box's centre column. `others`: the
    crowd (a `jaxnav.crowd.Crowd`), seen by the LIDAR and the depth camera, hiding the pedestrian
    where it crosses the line of sight, and detected too: the robot takes a box by `associate`
    (`unassociated`: steps since it last took one). Without others it takes the detector's box,
    as in the paper."""
    local, target, views = _sense_target(params, pose, vel, ped, others)
    n = 0 if others is None else others.xy.shape[0]
    # One draw per step for every noise source: depth, LIDAR, scan offset, the detector's, then one per other.
    k = 3 + params.detector.num_uniforms
    u = jax.random.uniform(key, (k + n,), minval=1e-7, maxval=1.0 - 1e-7)
    det, tracker = params.detector.sample(u[3:k], target, tracker)
    noise = math.sqrt(2.0) * jax.lax.erf_inv(2.0 * u[:2] - 1.0)  # standard normals: depth, LIDAR
    if held is None:
        held = jnp.stack([target.x_box, target.depth])
    detected, x_det, box_on = det.detected, det.x_box, jnp.where(det.detected & det.on_target, 0, -1)
    if n:
        more, tracker = params.detector.sample_crowd(u[k:], views, tracker)
        detected, x_det, box_on = associate(
            params, held[0], unassociated, jnp.concatenate([det.detected[None], more.detected]),
            jnp.concatenate([det.x_box[None], more.x_box]), jnp.concatenate([box_on[None], more.on]))
    column = jnp.clip(x_det, 0.0, params.davis.width)
    read, _ = camera.read_depth(params, local, column, target.row)
    depth = read + params.depth_noise_2m * (read / 2.0) ** 2 * noise[0]
    x_box = jnp.where(detected, column, held[0])
    d_ped = jnp.where(detected, depth, held[1])

    r_min, r_max = params.lidar_range_min, params.lidar_range_max
    scan = None
    if config.lidar_mode == "scan":
        beams = lidar.beam_directions(params.lidar_fov, config.num_beams)
        true = lidar.scan(local, beams)
        # Per-beam noise: a window of iid normals at a random offset into a fixed table. Fresh
        # normals for all beams would cost 4x the scan itself.
        table = params.world.noise_table
        start = (u[2] * (table.shape[0] - config.num_beams)).astype(jnp.int32)
        noisy = true + params.lidar_noise * jax.lax.dynamic_slice(table, (start,), (config.num_beams,))
        scan = jnp.where(true <= r_max, jnp.clip(noisy, r_min, r_max), r_max)
        d_obs = jnp.min(scan)
        # First beam at the minimum; a plain min over indices vectorises, argmin does not.
        i = jnp.min(jnp.where(scan == d_obs, jnp.arange(config.num_beams), config.num_beams))
        theta_obs = jnp.where(d_obs < r_max, jnp.arctan2(beams[i, 1], beams[i, 0]), 0.0)
    else:
        near = lidar.nearest(local, params.lidar_fov)
        in_range = near.distance <= r_max
        d_obs = jnp.where(in_range, jnp.clip(near.distance + params.lidar_noise * noise[1], r_min, r_max), r_max)
        theta_obs = jnp.where(in_range, near.bearing, 0.0)
    obs = jnp.stack([vel[0], vel[1], x_box, d_ped, d_obs, theta_obs])
    if n:
        first = local.cx.shape[0] - n - 1
        mine = slice(first, first + n)
        person_clearance = jnp.min(jnp.sqrt(local.cx[mine] ** 2 + local.cy[mine] ** 2) - local.cr[mine])
    else:
        person_clearance = jnp.asarray(jnp.inf, jnp.float32)
    return Sensed(obs, x_box, d_ped, d_obs, detected, box_on, tracker, target.range - params.ped_radius,
                  lidar.clearance(local), person_clearance, scan)


def _state(sim: Sim, sensed: Sensed, reward_value, info=None, metrics=None) -> brax_base.State:
    """A brax State; keeps the `info` and `metrics` entries that wrappers put there."""
    info = dict(info or {})
    info["truncation"] = (sim.cause == reward.Cause.TIME_LIMIT).astype(jnp.float32)
    if sensed.scan is not None:
        info["scan"] = sensed.scan
    done = (sim.cause != reward.Cause.RUNNING).astype(jnp.float32)
    reward_value = jnp.asarray(reward_value, jnp.float32)
    return brax_base.State(sim, sensed.obs, reward_value, done, dict(metrics or {}), info)


def _on_map(params: Params, world_id) -> Params:
    return params.replace(world=pick(params.world, world_id)) if pooled(params.world) else params


def _walk_speed(params: Params, config: EnvConfig, walk: pedestrian.Walk, t) -> jnp.ndarray:
    if config.motion == "constant":
        return jnp.asarray(params.ped_speed, jnp.float32)
    return pedestrian.walk_speed(walk, t)


def reset(params: Params, config: EnvConfig, key: jax.Array) -> brax_base.State:
    """A fresh episode from a random start (on a random map of a pool, with a random walk when
    the motion is "varied"); the first detection is initialised to the truth."""
    key, key_start, key_obs = jax.random.split(key, 3)
    if pooled(params.world):
        world_id = jax.random.randint(jax.random.fold_in(key_start, 1), (), 0, params.world.size.shape[0])
    else:
        world_id = jnp.zeros((), jnp.int32)
    if config.motion == "varied":
        walk = pedestrian.sample_walk(jax.random.fold_in(key_start, 2), params.ped_speed_range, params.ped_swing,
                                      params.ped_pause_prob, params.ped_pause_s, params.time_limit,
                                      params.ped_speed_max)
    else:
        walk = pedestrian.constant_walk(params.ped_speed)
    params = _on_map(params, world_id)
    pose, s0 = sample_start(params, key_start)
    v0 = _walk_speed(params, config, walk, 0.0)
    ped = pedestrian.locate(params.world, s0, v0, params.ped_stride)
    vel = jnp.zeros(2)
    others = None
    if config.crowd:
        clear = (s0 - params.start_distance[1] - 1.0, s0 + 1.0)  # the robot's and the person's stretch
        others = crowd.init(params.world, jax.random.fold_in(key_start, 3), config.crowd, params,
                            jnp.stack([ped.xy, pose[:2]]), clear)
    sensed = observe(params, config, pose, vel, ped, None, params.detector.initial(), key_obs, others)
    zero = jnp.zeros((), jnp.int32)
    sim = Sim(pose, vel, s0, ped.xy, jnp.stack([sensed.x_box, sensed.d_ped]), sensed.detected, zero, sensed.tracker,
              zero, zero, key, world_id.astype(jnp.int32), walk, v0, sensed.box_on, zero, others)
    return _state(sim, sensed, 0.0)


def step(params: Params, config: EnvConfig, state: brax_base.State, action: jnp.ndarray) -> brax_base.State:
    """One control period: apply the action, move robot and pedestrian, sense, reward, terminate."""
    sim = state.pipeline_state
    params = _on_map(params, sim.world_id)
    key, key_obs = jax.random.split(sim.key)
    vel = robot.apply_action(sim.vel, action, params)
    pose = robot.integrate(sim.pose, vel, params.dt)
    ped_v = _walk_speed(params, config, sim.walk, sim.steps * params.dt)
    ped_s = sim.ped_s + ped_v * params.dt
    ped = pedestrian.locate(params.world, ped_s, ped_v, params.ped_stride)
    others = None
    if config.crowd:
        others = crowd.step(params.world, sim.crowd, params, jnp.stack([ped.xy, pose[:2]]))
    sensed = observe(params, config, pose, vel, ped, sim.held, sim.tracker, key_obs, others, sim.unassociated)
    # Lost: without others, steps without a box (the paper); with them, steps whose box is not on
    # the followed person, so following someone else ends as losing the person does.
    following = (sensed.box_on == 0) if config.crowd else sensed.detected
    lost_steps = jnp.where(following, 0, sim.lost_steps + 1)
    steps = sim.steps + 1
    r, cause = reward.evaluate(
        params, x_box=sensed.x_box, d_ped=sensed.d_ped, detected=sensed.detected, d_obs=sensed.d_obs,
        clearance=sensed.clearance, lost_steps=lost_steps, steps=steps, at_end=ped.at_end,
        d_band=sensed.true_distance if config.band == "true" else None,
    )
    if config.crowd:  # the same rule and penalty, told apart for the social metrics
        by_person = (cause == reward.Cause.COLLISION) & (sensed.person_clearance <= sensed.clearance)
        cause = jnp.where(by_person, int(reward.Cause.PERSON_COLLISION), cause).astype(jnp.int32)
    sim = Sim(pose, vel, ped_s, ped.xy, jnp.stack([sensed.x_box, sensed.d_ped]), sensed.detected, lost_steps,
              sensed.tracker, steps, cause, key, sim.world_id, sim.walk, ped_v, sensed.box_on,
              jnp.where(sensed.detected, 0, sim.unassociated + 1).astype(jnp.int32), others)
    return _state(sim, sensed, r, state.info, state.metrics)


class FollowEnv(brax_base.Env):
    """brax `Env` for one episode; immutable after construction. Use `make_env` to build one."""

    def __init__(self, params: Params, config: EnvConfig, scenario: Scenario):
        self._params = params
        self._config = config
        self._scenario = scenario

    params = property(lambda self: self._params)
    config = property(lambda self: self._config)
    scenario = property(lambda self: self._scenario)

    def reset(self, rng: jax.Array) -> brax_base.State:
        return reset(self._params, self._config, rng)

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        return step(self._params, self._config, state, action)

    @property
    def observation_size(self) -> int:
        return len(OBS_NAMES)

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"


@functools.cache
def default_detector() -> TableDetector:
    """The shipped noise model (loaded once per process)."""
    return load_noise_model(DEFAULT_NOISE_MODEL)


_PARAM_FIELDS = {f.name for f in dataclasses.fields(Params)} - {"world"}
_CONFIG_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}


_RANGES = ("start_distance", "start_lateral", "start_heading", "start_fraction", "ped_speed_range", "ped_pause_s",
           "crowd_speed_range")
_START = {"start_distance": "distance", "start_lateral": "lateral", "start_heading": "heading",
          "start_fraction": "path_fraction"}  # Params field -> StartRegion field
_POSITIVE = ("dt", "dv_max", "dw_max", "v_max", "w_max", "robot_radius", "ped_radius", "ped_half_width", "ped_height",
             "ped_stride", "cam_mount", "cam_near", "rs_range_max", "lidar_fov", "lidar_range_max", "d_ped_min",
             "d_ped_max", "success_px", "success_m", "lost_time", "time_limit", "crowd_radius", "sf_tau", "sf_sigma",
             "sf_r", "sf_view")
_NON_NEGATIVE = ("v_min", "depth_noise_2m", "lidar_range_min", "lidar_noise", "d_col_min", "k_dist", "k_x", "alpha",
                 "crowd_lane", "sf_v0", "sf_u0", "assoc_gate_px", "assoc_gate_growth_px")
_FRACTIONS = ("min_visible", "ped_swing", "ped_pause_prob", "sf_behind")


def _check_ranges(v: dict) -> None:
    """ValueError naming the field and its allowed range for a physically meaningless value."""
    def need(name, ok, expected):
        if not ok:
            raise ValueError(f"{name}: expected {expected}, got {v[name]!r}")

    for name in _POSITIVE:
        need(name, v[name] > 0, "a positive number")
    for name in _NON_NEGATIVE:
        need(name, v[name] >= 0, "a number >= 0")
    for name in _FRACTIONS:
        need(name, 0 <= v[name] <= 1, "a number in [0, 1]")
    need("v_max", v["v_max"] >= v["v_min"], f"a number >= v_min ({v['v_min']})")
    need("lidar_fov", v["lidar_fov"] <= 2 * math.pi, "at most 2 pi rad")
    need("lidar_range_max", v["lidar_range_max"] > v["lidar_range_min"], "more than lidar_range_min")
    need("d_ped_max", v["d_ped_max"] > v["d_ped_min"], "more than d_ped_min")
    need("ped_speed", 0 <= v["ped_speed"] <= MAX_WALK_SPEED, f"a walking speed in [0, {MAX_WALK_SPEED:g}] m/s")
    lo, hi = v["ped_speed_range"]
    need("ped_speed_range", 0 < lo and hi <= MAX_WALK_SPEED, f"speeds in (0, {MAX_WALK_SPEED:g}] m/s")
    need("ped_speed_max", 0 < v["ped_speed_max"] <= MAX_WALK_SPEED, f"a walking speed in (0, {MAX_WALK_SPEED:g}] m/s")
    need("ped_pause_s", v["ped_pause_s"][0] >= 0, "non-negative pause lengths [s]")
    need("crowd_speed_range", 0 < v["crowd_speed_range"][0] and v["crowd_speed_range"][1] <= MAX_WALK_SPEED,
         f"speeds in (0, {MAX_WALK_SPEED:g}] m/s")
    need("sf_view", v["sf_view"] <= 2 * math.pi, "at most 2 pi rad")
    need("start_distance", v["start_distance"][0] > 0, "positive distances [m]")
    need("start_fraction", 0 <= v["start_fraction"][0] and v["start_fraction"][1] <= 1, "fractions within [0, 1]")
    need("start_heading", -math.pi <= v["start_heading"][0] and v["start_heading"][1] <= math.pi,
         "angles within [-pi, pi] rad")


def make_env(scenario: str | Scenario = "paper", **overrides) -> FollowEnv:
    """The human-following env on a scenario or a pool of them.

    Args:
      scenario: a built-in name (`paper`), `procedural:SEED` (one generated map), a scenario JSON
        path, a `Scenario`; or a pool (`jaxnav.maps`: "procedural", "heldout",
        "procedural:LOW-HIGH"), where each episode draws its map at reset and the pedestrian's
        motion is "varied" unless `motion="constant"` is given.
      **overrides: any `Params` field (e.g. `lidar_noise=0.0`, `detector=GaussianDetector(...)`)
        or `EnvConfig` field (`num_beams`, `lidar_mode`, `motion`, `crowd`: others walking, by
        default the scenario's `crowd`). Without `detector`, the distilled YOLOv5s
        (`jaxnav.detection.DEFAULT_NOISE_MODEL`, a `TableDetector`).
    Raises:
      TypeError: an override that is neither; ValueError: a value of the wrong kind;
      ScenarioError: a crowd that does not fit a map's route.
    """
    unknown = sorted(set(overrides) - _PARAM_FIELDS - _CONFIG_FIELDS)
    if unknown:
        raise TypeError(
            f"make_env: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(_PARAM_FIELDS | _CONFIG_FIELDS))}"
        )
    maps, is_pool = resolve(scenario)
    config_values = {k: v for k, v in overrides.items() if k in _CONFIG_FIELDS}
    if is_pool:
        config_values.setdefault("motion", "varied")
    first = maps[0]
    config_values.setdefault("crowd", first.crowd)
    config = EnvConfig(**config_values)
    if config.crowd:
        for s in maps:
            check_crowd(s, config.crowd)
    values = {k: v for k, v in overrides.items() if k in _PARAM_FIELDS}
    if "detector" not in values:
        values["detector"] = default_detector()
    if config.crowd and not hasattr(values["detector"], "sample_crowd"):
        raise ValueError(f"detector: with a crowd, expected a detection model that also boxes the others "
                         f"(sample_crowd(u, targets, state) -> (Candidates, state)), got {type(values['detector']).__name__}")
    if config.crowd and isinstance(values["detector"], ExternalDetector) and not values["detector"].boxes:
        raise ValueError("detector: with a crowd, expected ExternalDetector(boxes=M): up to M boxes per step, "
                         "each a candidate of the association")
    start = first.start
    values.setdefault("ped_speed", first.speed)
    values.setdefault("start_distance", start.distance)
    values.setdefault("start_lateral", start.lateral)
    values.setdefault("start_heading", start.heading)
    values.setdefault("start_fraction", start.path_fraction)
    start_overrides = {name: overrides[name] for name in _START if name in overrides}
    for name, value in values.items():
        if name == "detector":
            if not all(hasattr(value, name) for name in ("sample", "initial", "num_uniforms")):
                raise ValueError(
                    f"detector: expected a detection model with num_uniforms, initial() and "
                    f"sample(u, target, state), got {value!r}"
                )
        elif isinstance(value, camera.Intrinsics) or name in ("davis", "realsense"):
            camera.check_intrinsics(name, value)
        elif name in _RANGES:
            if not (len(value) == 2 and all(isinstance(x, (int, float)) for x in value) and value[0] <= value[1]):
                raise ValueError(f"{name}: expected a (low, high) pair of numbers, got {value!r}")
        elif isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name}: expected a finite number, got {value!r}")
    _check_ranges({**{f.name: f.default for f in dataclasses.fields(Params) if f.name != "world"}, **values})
    if start_overrides:  # the scenario file's start checks, on the start as overridden
        for s in maps:
            region = StartRegion(**{field: tuple(float(x) for x in values[name]) for name, field in _START.items()})
            try:
                check_route(dataclasses.replace(s, start=region))
            except ScenarioError as e:
                raise ValueError(f"{', '.join(start_overrides)}: {e}") from None
    defaults = Params(world=None)
    # Cull obstacles beyond what the LIDAR or the camera can be asked about (+ one step's motion).
    sensor_radius = max(values.get("lidar_range_max", defaults.lidar_range_max),
                        values.get("d_ped_max", defaults.d_ped_max)) + 0.5
    if is_pool:
        world = stack_worlds([build_world(s, sensor_radius=sensor_radius) for s in maps])
    else:
        world = build_world(first, sensor_radius=sensor_radius)
    params = Params(world=world, **values)
    return FollowEnv(params, config, maps if is_pool else first)
