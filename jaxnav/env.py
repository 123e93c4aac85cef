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
import numbers
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import camera, crowd, lidar, pedestrian, reward, robot, start, track
from jaxnav.detection import DEFAULT_NOISE_MODEL, ExternalDetector, GaussianDetector, TableDetector, load_noise_model
from jaxnav.maps import resolve
from jaxnav.scenario import MAX_CROWD, Scenario, ScenarioError, StartRegion, check_crowd, check_route
from jaxnav.start import sample_start
from jaxnav.world import World, build_world, pick, pooled, stack_worlds

with contextlib.redirect_stdout(io.StringIO()):  # mujoco's MJX prints that its GPU backend is absent
    from brax.envs import base as brax_base

# The track's numbers as leaves of Params (jaxnav.track imports NumPy alone, for the robot).
jax.tree_util.register_dataclass(track.TrackParams, data_fields=[f.name for f in dataclasses.fields(track.TrackParams)],
                                 meta_fields=[])

OBS_NAMES = ("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")  # m/s, rad/s, px, m, m, rad: the paper's six
MAX_SECTORS = 64  # LIDAR sectors at most (EnvConfig.sectors)
MAX_STACK = 32  # observations stacked at most (EnvConfig.stack)


@struct.dataclass
class Params:
    """Everything physical, one group per concern, each beside the module that uses it and with its
    own range checks. A pytree, so a batch of Params can be vmapped for domain randomisation.
    Defaults from the paper (Table 1) and docs/world.md. Each field of a group has one name in the
    whole of Params, the name `make_env` takes: `make_env(lidar_noise=0.0)` sets `params.lidar.lidar_noise`."""

    world: World
    detector: Any = GaussianDetector()  # a detection model (jaxnav.detection); make_env's default: the shipped table
    robot: robot.RobotParams = robot.RobotParams()  # the Pioneer 3-AT: control period, increments, speed limits, radius
    person: pedestrian.PersonParams = pedestrian.PersonParams()  # the followed person's body and walk
    camera: camera.CameraParams = camera.CameraParams()  # the DAVIS346 and the RealSense depth camera
    lidar: lidar.LidarParams = lidar.LidarParams()  # the 2D LIDAR
    task: reward.TaskParams = reward.TaskParams()  # targets, reward and termination (paper Sec. 4.6, 4.8)
    start: start.StartParams = start.StartParams()  # where episodes start
    others: crowd.CrowdParams = crowd.CrowdParams()  # the others and the association (EnvConfig.crowd of them)
    tracking: track.TrackParams = track.TrackParams()  # the person's track (EnvConfig.track)


GROUPS = {f.name: f.default for f in dataclasses.fields(Params) if f.name not in ("world", "detector")}
FIELD_GROUP = {f.name: group for group, default in GROUPS.items() for f in dataclasses.fields(default)}


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings: they fix array shapes or the computation, so changing them recompiles."""

    num_beams: int = 683  # LIDAR beams over lidar_fov
    lidar_mode: str = "nearest"  # "nearest": closest return only; "scan": every beam each step
    band: str = "true"  # which distance ends an episode outside [d_ped_min, d_ped_max]: "true" or "measured"
    motion: str = "constant"  # the pedestrian's speed: "constant" (ped_speed, the paper) or "varied" (per episode)
    crowd: int = 0  # other pedestrians in every episode (jaxnav.crowd); 0: the paper's one person
    # A mixture of crowd sizes: each episode draws how many of the `crowd` walk, uniformly from
    # crowd_min to crowd (the rest stand far off the map: `crowd.park`); None: all of them.
    crowd_min: int | None = None
    # The observation: the paper's six numbers (OBS_NAMES), then what these add (`obs_names`).
    track: bool = False  # the followed person's track (jaxnav.track): its FEATURES, and association by its column
    sectors: int = 0  # the LIDAR's closest return in this many equal sectors of its field of view, right to left
    stack: int = 1  # the last `stack` observations, newest first (the earlier ones repeat the first at a start)
    # Whom the robot's box is on among a crowd's: "box", the one nearest the last box's column (with
    # the track, nearest the column the track predicts); "truth", the followed person's own box
    # whenever it is detected: perfect association, for the oracle (jaxnav.oracle).
    association: str = "box"

    def __post_init__(self):
        for name in ("num_beams", "crowd", "crowd_min", "sectors", "stack"):  # NumPy's integers as Python's
            value = getattr(self, name)
            if isinstance(value, numbers.Integral) and not isinstance(value, bool):
                object.__setattr__(self, name, int(value))
        for name, most, what in (("crowd", MAX_CROWD, "other pedestrians"), ("sectors", MAX_SECTORS, "LIDAR sectors")):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= most:
                raise ValueError(f"{name}: expected an integer in [0, {most}] ({what}), got {value!r}")
        if self.crowd_min is not None and (isinstance(self.crowd_min, bool) or not isinstance(self.crowd_min, int)
                                           or not 0 <= self.crowd_min <= self.crowd):
            raise ValueError(f"crowd_min: expected None or an integer in [0, crowd = {self.crowd}] (the fewest others "
                             f"of an episode), got {self.crowd_min!r}")
        if isinstance(self.stack, bool) or not isinstance(self.stack, int) or not 1 <= self.stack <= MAX_STACK:
            raise ValueError(f"stack: expected an integer in [1, {MAX_STACK}] (observations stacked), got {self.stack!r}")
        if not isinstance(self.track, bool):
            raise ValueError(f"track: expected True or False, got {self.track!r}")
        if self.association not in ("box", "truth"):
            raise ValueError(f"association: expected 'box' or 'truth', got {self.association!r}")
        if self.motion not in ("constant", "varied"):
            raise ValueError(f"motion: expected 'constant' or 'varied', got {self.motion!r}")
        if self.band not in ("true", "measured"):
            raise ValueError(f"band: expected 'true' or 'measured' (the distance that ends an episode), got {self.band!r}")
        if self.lidar_mode not in ("nearest", "scan"):
            raise ValueError(f"lidar_mode: expected 'nearest' or 'scan', got {self.lidar_mode!r}")
        if not isinstance(self.num_beams, int) or self.num_beams < 2:
            raise ValueError(f"num_beams: expected an integer >= 2, got {self.num_beams!r}")


OBSERVATION_FIELDS = ("track", "sectors", "stack")  # the EnvConfig fields that say what the observation holds


def observation_of(config) -> dict:
    """The `make_env` options of `config`'s observation (what an actor that reads it was trained on):
    of an `EnvConfig`, or of a run's config with the same fields (train.ddpg's, train.bc's)."""
    return {name: getattr(config, name) for name in OBSERVATION_FIELDS}


def obs_names(config: EnvConfig) -> tuple[str, ...]:
    """The observation's entries for `config`: the paper's six, the track's, the sectors', each
    stacked observation's after the newest (suffixed `@-k`, k periods back)."""
    one = OBS_NAMES + (track.FEATURES if config.track else ()) + tuple(f"sector_{j}" for j in range(config.sectors))
    return one + tuple(f"{name}@-{k}" for k in range(1, config.stack) for name in one)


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
    track: Any = None  # jaxnav.track.TrackState of the followed person (EnvConfig.track; None: none)
    history: Any = None  # (stack - 1, one observation's size): the earlier observations, newest first (None: stack 1)


class Sensed(struct.PyTreeNode):
    obs: jnp.ndarray  # (one observation's size,) the paper's six (v_r, w_r, x_box, d_ped, d_obs, theta_obs), then the options' (obs_names)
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
    track: Any = None  # jaxnav.track.TrackState after this period's box (EnvConfig.track)


def _sense_target(params: Params, pose, vel, ped: pedestrian.Pedestrian,
                  others=None) -> tuple[lidar.Local, camera.Target, camera.Target | None]:
    """The obstacles in the robot frame, the followed person's view and the others' (None without a
    crowd), each with its place among the rest (`camera.crowding`)."""
    local = lidar.local_obstacles(params.world, pose, ped.xy, params.person.ped_radius,
                                  None if others is None else crowd.circles(others, params.others.crowd_radius))
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    ped_vel = jnp.stack([c * ped.velocity[0] + s * ped.velocity[1], c * ped.velocity[1] - s * ped.velocity[0]])
    target = camera.observe_target(params, local, vel, ped_vel)
    if others is None:
        return local, target, None
    vx, vy = others.velocity[:, 0], others.velocity[:, 1]
    views = camera.observe_crowd(params, local, others.xy.shape[0], vel, jnp.stack([c * vx + s * vy, c * vy - s * vx], -1))
    if others.present is not None:
        views = views._replace(visible=views.visible & others.present)
    return (local, *camera.crowding(target, views))


def people_of(params: Params, sim: Sim) -> tuple[camera.Target, camera.Target | None]:
    """What an ideal detector sees of the pedestrian and of the others ((N,) fields; None without
    a crowd) in the episode state `sim`: the conditions the detection model looked up at that step
    (one episode; vmap for a batch)."""
    params = _on_map(params, sim.world_id)
    ped = pedestrian.locate(params.world, sim.ped_s, sim.ped_v, params.person.ped_stride)
    return _sense_target(params, sim.pose, sim.vel, ped, sim.crowd)[1:]


def target_of(params: Params, sim: Sim) -> camera.Target:
    """The pedestrian's part of `people_of`."""
    return people_of(params, sim)[0]


def associate(params: Params, last_x, unassociated, detected, x_box, box_on, spread=None) -> tuple[jnp.ndarray, ...]:
    """The robot's box among the step's candidates: the one nearest the last box taken (`last_x`
    px), if within the gate assoc_gate_px + assoc_gate_growth_px x `unassociated` (steps since a
    box was last taken). After a miss the gate widens, so a lost track takes whichever box is
    nearest: on a crossing the box may stay on someone else until they leave the gate. With the
    person's track, `last_x` is the column it predicts and `spread` that column's spread [px]
    (`track.column_sigma`): the gate is then assoc_gate_sigmas spreads (where that is above 0).

    Args:
      detected, x_box, box_on: (C,) the candidates: reported, centre column [px], whom on.
    Returns:
      taken () bool, x_box () px, box_on () int32 (-1 when none is taken).
    """
    dist = jnp.where(detected, jnp.abs(x_box - last_x), jnp.inf)
    nearest = jnp.min(dist)
    # The first candidate at the minimum; a min over indices vectorises, argmin does not.
    i = jnp.min(jnp.where(dist == nearest, jnp.arange(dist.shape[0]), dist.shape[0] - 1))
    gate = params.others.assoc_gate_px + params.others.assoc_gate_growth_px * unassociated
    if spread is not None:
        sigmas = params.others.assoc_gate_sigmas
        gate = jnp.where(sigmas > 0, sigmas * spread, gate)
    taken = nearest <= gate
    return taken, x_box[i], jnp.where(taken, box_on[i], -1)


def person_gap(params: Params, sim: Sim) -> jnp.ndarray:
    """() m between the robot's body and the nearest other's (surface to surface; inf without a
    crowd): what the social metrics of the shared evaluation read (train.evaluate)."""
    if sim.crowd is None:
        return jnp.asarray(jnp.inf, jnp.float32)
    d = jnp.sqrt(jnp.sum((sim.crowd.xy - sim.pose[:2]) ** 2, -1))
    if sim.crowd.present is not None:
        d = jnp.where(sim.crowd.present, d, jnp.inf)
    return jnp.min(d) - params.others.crowd_radius - params.robot.robot_radius


def track_geometry(params: Params) -> track.Geometry:
    """What the person's track needs of the robot and its cameras."""
    return track.Geometry(fx=params.camera.davis.fx, cx=params.camera.davis.cx, ped_radius=params.person.ped_radius,
                          depth_noise_2m=params.camera.depth_noise_2m, dt=params.robot.dt)


def observe(params: Params, config: EnvConfig, pose, vel, ped: pedestrian.Pedestrian, held, tracker, key,
            others=None, unassociated=0, tracked=None) -> Sensed:
    """All sensors, the detection model (with its state `tracker`) and hold-last-value; `held`
    None means use the truth. The depth is read at the taken box's centre column. `others`: the
    crowd (a `jaxnav.crowd.Crowd`), seen by the LIDAR and the depth camera, hiding the pedestrian
    where it crosses the line of sight, and detected too: the robot takes a box by `associate`
    (`unassociated`: steps since it last took one), nearest the last box's column or, with the
    person's track (`tracked`: its state before this period, None at a start), nearest the
    column the track predicts. Without others it takes the detector's box, as in the paper."""
    # The view and the draws are computed once (optimisation barriers): XLA would fuse them into
    # each of their many readers (the detection, the depth read, the LIDAR) and compute them again.
    local, target, views = jax.lax.optimization_barrier(_sense_target(params, pose, vel, ped, others))
    n = 0 if others is None else others.xy.shape[0]
    # One draw per step for every noise source: depth, LIDAR, scan offset, the detector's, then one per other.
    k = 3 + params.detector.num_uniforms
    u = jax.lax.optimization_barrier(jax.random.uniform(key, (k + n,), minval=1e-7, maxval=1.0 - 1e-7))
    det, tracker = params.detector.sample(u[3:k], target, tracker)
    noise = math.sqrt(2.0) * jax.lax.erf_inv(2.0 * u[:2] - 1.0)  # standard normals: depth, LIDAR
    if held is None:
        held = jnp.stack([target.x_box, target.depth])
    detected, x_det, box_on = det.detected, det.x_box, jnp.where(det.detected & det.on_target, 0, -1)
    geo = track_geometry(params)
    if tracked is not None:
        tracked = jax.lax.optimization_barrier(  # computed once per env, as below
            track.predict(jnp, params.tracking, geo, tracked, vel[0], vel[1]))
    if n and config.association == "box":
        more, tracker = params.detector.sample_crowd(u[k:], views, tracker)
        last_x, spread = (held[0], None) if tracked is None else (
            track.column(jnp, geo, tracked), track.column_sigma(jnp, params.tracking, geo, tracked))
        detected, x_det, box_on = associate(
            params, last_x, unassociated, jnp.concatenate([det.detected[None], more.detected]),
            jnp.concatenate([det.x_box[None], more.x_box]), jnp.concatenate([box_on[None], more.on]), spread)
    column = jnp.clip(x_det, 0.0, params.camera.davis.width)
    read, _ = camera.read_depth(params, local, column, target.row)
    depth = read + params.camera.depth_noise_2m * (read / 2.0) ** 2 * noise[0]
    x_box = jnp.where(detected, column, held[0])
    d_ped = jnp.where(detected, depth, held[1])

    r_min, r_max = params.lidar.lidar_range_min, params.lidar.lidar_range_max
    scan = None
    if config.lidar_mode == "scan":
        beams = lidar.beam_directions(params.lidar.lidar_fov, config.num_beams)
        true = lidar.scan(local, beams)
        # Per-beam noise: a window of iid normals at a random offset into a fixed table. Fresh
        # normals for all beams would cost 4x the scan itself.
        table = params.world.noise_table
        start = (u[2] * (table.shape[0] - config.num_beams)).astype(jnp.int32)
        noisy = true + params.lidar.lidar_noise * jax.lax.dynamic_slice(table, (start,), (config.num_beams,))
        scan = jnp.where(true <= r_max, jnp.clip(noisy, r_min, r_max), r_max)
        d_obs = jnp.min(scan)
        # First beam at the minimum; a plain min over indices vectorises, argmin does not.
        i = jnp.min(jnp.where(scan == d_obs, jnp.arange(config.num_beams), config.num_beams))
        theta_obs = jnp.where(d_obs < r_max, jnp.arctan2(beams[i, 1], beams[i, 0]), 0.0)
    else:
        near = lidar.nearest(local, params.lidar.lidar_fov)
        in_range = near.distance <= r_max
        d_obs = jnp.where(in_range, jnp.clip(near.distance + params.lidar.lidar_noise * noise[1], r_min, r_max), r_max)
        theta_obs = jnp.where(in_range, near.bearing, 0.0)
    parts = [jnp.stack([vel[0], vel[1], x_box, d_ped, d_obs, theta_obs])]
    if config.track:
        # Computed once per env (an optimisation barrier): XLA would otherwise fuse the draws, the
        # detection and the depth into each of the track's 20 numbers and compute them 20 times.
        detected, column, depth, x_box, d_ped = jax.lax.optimization_barrier((detected, column, depth, x_box, d_ped))
        if tracked is None:  # a start: the track begins at the first box
            tracked = track.init(jnp, params.tracking, geo, x_box, d_ped)
        else:
            tracked = track.update(jnp, params.tracking, geo, tracked, detected, column, depth)[0]
        parts.append(track.features(jnp, geo, tracked))
    if config.sectors:
        table = params.world.noise_table  # a window of it, at an offset of its own
        offset = ((u[2] * (table.shape[0] - config.sectors) + table.shape[0] // 2) % (table.shape[0] - config.sectors))
        near = lidar.sectors(local, params.lidar.lidar_fov, config.sectors)
        noisy = near + params.lidar.lidar_noise * jax.lax.dynamic_slice(table, (offset.astype(jnp.int32),), (config.sectors,))
        parts.append(jnp.where(near <= r_max, jnp.clip(noisy, r_min, r_max), r_max))
    obs = jnp.concatenate(parts) if len(parts) > 1 else parts[0]
    if n:
        first = local.cx.shape[0] - n - 1
        mine = slice(first, first + n)
        person_clearance = jnp.min(jnp.sqrt(local.cx[mine] ** 2 + local.cy[mine] ** 2) - local.cr[mine])
    else:
        person_clearance = jnp.asarray(jnp.inf, jnp.float32)
    return Sensed(obs=obs, x_box=x_box, d_ped=d_ped, d_obs=d_obs, detected=detected, box_on=box_on, tracker=tracker,
                  true_distance=target.range - params.person.ped_radius, clearance=lidar.clearance(local),
                  person_clearance=person_clearance, scan=scan, track=tracked)


def _stacked(config: EnvConfig, obs, history, previous=None):
    """The observation with the earlier ones after it, and the history it keeps: at a start
    (`previous` None) the first observation repeated, then last period's (`previous`) ahead of
    the rest."""
    if config.stack == 1:
        return obs, None
    if previous is None:
        history = jnp.broadcast_to(obs, (config.stack - 1,) + obs.shape)
    else:
        history = jnp.concatenate([previous[None], history[:-1]])
    return jnp.concatenate([obs, history.reshape(-1)]), history


def _state(sim: Sim, sensed: Sensed, reward_value, info=None, metrics=None, obs=None) -> brax_base.State:
    """A brax State (its observation `obs`, by default the sensed one); keeps the `info` and
    `metrics` entries that wrappers put there."""
    info = dict(info or {})
    info["truncation"] = (sim.cause == reward.Cause.TIME_LIMIT).astype(jnp.float32)
    if sensed.scan is not None:
        info["scan"] = sensed.scan
    done = (sim.cause != reward.Cause.RUNNING).astype(jnp.float32)
    reward_value = jnp.asarray(reward_value, jnp.float32)
    return brax_base.State(sim, sensed.obs if obs is None else obs, reward_value, done, dict(metrics or {}), info)


def _on_map(params: Params, world_id) -> Params:
    return params.replace(world=pick(params.world, world_id)) if pooled(params.world) else params


def _walk_speed(params: Params, config: EnvConfig, walk: pedestrian.Walk, t) -> jnp.ndarray:
    if config.motion == "constant":
        return jnp.asarray(params.person.ped_speed, jnp.float32)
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
        person = params.person
        walk = pedestrian.sample_walk(jax.random.fold_in(key_start, 2), person.ped_speed_range, person.ped_swing,
                                      person.ped_pause_prob, person.ped_pause_s, params.task.time_limit,
                                      person.ped_speed_max)
    else:
        walk = pedestrian.constant_walk(params.person.ped_speed)
    params = _on_map(params, world_id)
    reach = None
    if config.motion == "varied":
        reach = pedestrian.reach(walk, params.task.time_limit - start.FINISH_S)
    pose, s0 = sample_start(params, key_start, reach)
    v0 = _walk_speed(params, config, walk, 0.0)
    ped = pedestrian.locate(params.world, s0, v0, params.person.ped_stride)
    vel = jnp.zeros(2)
    others = None
    if config.crowd:
        clear = (s0 - params.start.start_distance[1] - 1.0, s0 + 1.0)  # the robot's and the person's stretch
        others = crowd.init(params.world, jax.random.fold_in(key_start, 3), config.crowd, params,
                            jnp.stack([ped.xy, pose[:2]]), clear)
        if config.crowd_min is not None:
            count = jax.random.randint(jax.random.fold_in(key_start, 4), (), config.crowd_min, config.crowd + 1)
            others = crowd.park(others._replace(present=jnp.arange(config.crowd) < count))
    sensed = observe(params, config, pose, vel, ped, None, params.detector.initial(), key_obs, others)
    obs, history = _stacked(config, sensed.obs, None)
    zero = jnp.zeros((), jnp.int32)
    sim = Sim(pose=pose, vel=vel, ped_s=s0, ped_xy=ped.xy, held=jnp.stack([sensed.x_box, sensed.d_ped]),
              detected=sensed.detected, lost_steps=zero, tracker=sensed.tracker, steps=zero, cause=zero, key=key,
              world_id=world_id.astype(jnp.int32), walk=walk, ped_v=v0, box_on=sensed.box_on, unassociated=zero,
              crowd=others, track=sensed.track, history=history)
    return _state(sim, sensed, 0.0, obs=obs)


def step(params: Params, config: EnvConfig, state: brax_base.State, action: jnp.ndarray) -> brax_base.State:
    """One control period: apply the action, move robot and pedestrian, sense, reward, terminate.
    The action is (2,), normalised (robot.apply_action: NaN counts as 0, values outside [-1, 1]
    are clipped); any other shape is a ValueError when the step is traced."""
    if jnp.shape(action) != (2,):
        raise ValueError(f"action: expected shape (2,) (the normalised v and w increments of one env), "
                         f"got shape {jnp.shape(action)}")
    sim = state.pipeline_state
    params = _on_map(params, sim.world_id)
    key, key_obs = jax.random.split(sim.key)
    vel = robot.apply_action(sim.vel, action, params.robot)
    # Computed once: XLA would fuse the new pose into each of its many readers.
    vel, pose = jax.lax.optimization_barrier((vel, robot.integrate(sim.pose, vel, params.robot.dt)))
    ped_v = _walk_speed(params, config, sim.walk, sim.steps * params.robot.dt)
    ped_s = sim.ped_s + ped_v * params.robot.dt
    ped = pedestrian.locate(params.world, ped_s, ped_v, params.person.ped_stride)
    others = None
    if config.crowd:
        others = crowd.step(params.world, sim.crowd, params, jnp.stack([ped.xy, pose[:2]]))
    sensed = observe(params, config, pose, vel, ped, sim.held, sim.tracker, key_obs, others, sim.unassociated,
                     sim.track)
    obs, history = _stacked(config, sensed.obs, sim.history, state.obs[:sensed.obs.shape[0]])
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
    sim = Sim(pose=pose, vel=vel, ped_s=ped_s, ped_xy=ped.xy, held=jnp.stack([sensed.x_box, sensed.d_ped]),
              detected=sensed.detected, lost_steps=lost_steps, tracker=sensed.tracker, steps=steps, cause=cause, key=key,
              world_id=sim.world_id, walk=sim.walk, ped_v=ped_v, box_on=sensed.box_on,
              unassociated=jnp.where(sensed.detected, 0, sim.unassociated + 1).astype(jnp.int32), crowd=others,
              track=sensed.track, history=history)
    return _state(sim, sensed, r, state.info, state.metrics, obs)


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
        return len(obs_names(self._config))

    @property
    def obs_names(self) -> tuple[str, ...]:
        """What each entry of the observation is (`jaxnav.env.obs_names`)."""
        return obs_names(self._config)

    @property
    def observation(self) -> dict:
        """The `make_env` options of this observation (`jaxnav.env.observation_of`)."""
        return observation_of(self._config)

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


_CONFIG_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)}
_START = {"start_distance": "distance", "start_lateral": "lateral", "start_heading": "heading",
          "start_fraction": "path_fraction"}  # StartParams field -> StartRegion field


def _check_detector(detector, crowd_size: int) -> None:
    if not all(hasattr(detector, name) for name in ("sample", "initial", "num_uniforms")):
        raise ValueError(f"detector: expected a detection model with num_uniforms, initial() and "
                         f"sample(u, target, state), got {detector!r}")
    if crowd_size and not hasattr(detector, "sample_crowd"):
        raise ValueError(f"detector: with a crowd, expected a detection model that also boxes the others "
                         f"(sample_crowd(u, targets, state) -> (Candidates, state)), got {type(detector).__name__}")
    if crowd_size and isinstance(detector, ExternalDetector) and not detector.boxes:
        raise ValueError("detector: with a crowd, expected ExternalDetector(boxes=M): up to M boxes per step, "
                         "each a candidate of the association")


def _check_crowd(config: EnvConfig, maps, detector, others: crowd.CrowdParams) -> None:
    """ScenarioError: a crowd (of `others`' bodies) that does not fit one of `maps`' routes;
    ValueError: a detection model that cannot box it."""
    if config.crowd:
        for s in maps:
            check_crowd(s, config.crowd, others.crowd_radius)
    _check_detector(detector, config.crowd)


def _groups(overrides: dict, scenario: Scenario) -> dict:
    """Each parameter group: passed whole, or the default with the scenario's walking speed and
    start; then its fields given flat on top, and its range checks."""
    from_scenario = {"ped_speed": scenario.speed,
                     **{name: getattr(scenario.start, field) for name, field in _START.items()}}
    groups = {}
    for name, default in GROUPS.items():
        group = overrides.get(name)
        if group is None:
            group = default.replace(**{k: v for k, v in from_scenario.items() if FIELD_GROUP[k] == name})
        elif type(group) is not type(default):
            kind = type(default)
            raise ValueError(f"{name}: expected a {kind.__module__}.{kind.__name__}, got {group!r}")
        group = group.replace(**{k: v for k, v in overrides.items() if FIELD_GROUP.get(k) == name})
        group.check()
        groups[name] = group
    return groups


def make_env(scenario: str | Scenario = "paper", **overrides) -> FollowEnv:
    """The human-following env on a scenario or a pool of them.

    Args:
      scenario: a built-in name (`paper`), `procedural:SEED` (one generated map), a scenario JSON
        path, a `Scenario`; or a pool (`jaxnav.maps`: "procedural", "heldout",
        "procedural:LOW-HIGH"), where each episode draws its map at reset and the pedestrian's
        motion is "varied" unless `motion="constant"` is given.
      **overrides: any field of a `Params` group by its name (e.g. `lidar_noise=0.0`), a group
        whole (`lidar=jaxnav.lidar.LidarParams(...)`, taken as given: the scenario's speed and
        start fill only groups not passed; fields given by name still go on top), `detector`
        (e.g. `GaussianDetector(...)`) or an `EnvConfig` field (`num_beams`, `lidar_mode`,
        `motion`, `crowd`: others walking, by default the scenario's `crowd`). Without
        `detector`, the distilled YOLOv5s (`jaxnav.detection.DEFAULT_NOISE_MODEL`, a `TableDetector`).
    Raises:
      TypeError: an override that is none of these; ValueError: a value of the wrong kind or out
        of its range, naming the field; ScenarioError: a crowd that does not fit a map's route.
    """
    known = set(FIELD_GROUP) | set(GROUPS) | _CONFIG_FIELDS | {"detector"}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"make_env: unknown parameter {unknown[0]!r}; known: {', '.join(sorted(known))}")
    maps, is_pool = resolve(scenario)
    config_values = {k: v for k, v in overrides.items() if k in _CONFIG_FIELDS}
    if is_pool:
        config_values.setdefault("motion", "varied")
    first = maps[0]
    config_values.setdefault("crowd", first.crowd)
    config = EnvConfig(**config_values)
    detector = overrides["detector"] if "detector" in overrides else default_detector()
    groups = _groups(overrides, first)
    _check_crowd(config, maps, detector, groups["others"])
    start_overrides = [name for name in _START if name in overrides]
    if start_overrides or "start" in overrides:  # the scenario file's start checks, on the start as overridden
        region = StartRegion(**{field: tuple(float(x) for x in getattr(groups["start"], name))
                                for name, field in _START.items()})
        for s in maps:
            try:
                check_route(dataclasses.replace(s, start=region))
            except ScenarioError as e:
                raise ValueError(f"{', '.join(start_overrides or ['start'])}: {e}") from None
    # Cull obstacles beyond what the LIDAR or the camera can be asked about (+ one step's motion).
    sensor_radius = max(groups["lidar"].lidar_range_max, groups["task"].d_ped_max) + 0.5
    if is_pool:
        world = stack_worlds([build_world(s, sensor_radius=sensor_radius) for s in maps])
    else:
        world = build_world(first, sensor_radius=sensor_radius)
    params = Params(world=world, detector=detector, **groups)
    return FollowEnv(params, config, maps if is_pool else first)


def with_config(env: FollowEnv, **changes) -> FollowEnv:
    """`env` with some `EnvConfig` fields changed (its crowd, its observation), on the same maps
    with the same parameters: `make_env`'s result for those fields without building the maps
    again (seconds for a pool). Raises as `make_env` does for the fields given."""
    unknown = sorted(set(changes) - _CONFIG_FIELDS)
    if unknown:
        raise TypeError(f"with_config: unknown EnvConfig field {unknown[0]!r}; known: {', '.join(sorted(_CONFIG_FIELDS))}")
    config = dataclasses.replace(env.config, **changes)
    _check_crowd(config, env.scenario if isinstance(env.scenario, tuple) else (env.scenario,), env.params.detector,
                 env.params.others)
    return FollowEnv(env.params, config, env.scenario)
