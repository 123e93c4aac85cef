"""An oracle follower: what the benchmark's episodes allow, not a policy to ship.

It reads the episode's true state: the robot's pose and speeds, the person's place on the route
and the walk still to come (the scripted path and speed profile), and the others, whose next
seconds it forecasts by the crowd's own model (`crowd_ahead`); with `OracleConfig.forecast`
"constant" it foresees everyone walking on at their present velocity instead (`constant_ahead`:
what perfect perception of the present allows), with "track" the person where the robot's track
puts them (`track_ahead`). Each control period it tries
every manoeuvre of a small set (a target (v, w) held for 0, 4 or 12 steps, then either pursuit
of the true person or trailing along their route) over `OracleConfig.horizon` steps (8 s), and
takes the first action of the best: the one that keeps every termination rule longest (the
person's true distance within [d_ped_min, d_ped_max], no obstacle or body within d_col_min, the
person in the camera's view and in sight at least every lost_time), then the lowest cost (the
distance error as the paper's reward weighs it, the bearing, time out of sight and the rules'
margins). A receding-horizon search, so what it wins is winnable; what it loses is either a
defect of the benchmark or beyond this search (docs/training.md: Which failures can be won).

`python -m jaxnav.oracle` runs it (with the ideal detector and perfect association, or with
`--perception shipped` the controllers' own) beside the PD, the baseline and actor checkpoints
on the same starts and prints, per cause of failure, how many of each controller's failed
episodes the oracle wins.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import baseline, camera, crowd, flags, lidar, pedestrian, robot, seeds
from jaxnav.detection import GaussianDetector
from jaxnav.env import EnvConfig, Params, Sim, _on_map, _walk_speed, make_env
from jaxnav.policies import PDGains, _pd_targets, make_pd_policy, toward
from jaxnav.reward import Cause
from jaxnav.rollout import Episodes
from jaxnav.rollout import episodes as run_episodes
from jaxnav.scenario import ScenarioError
from jaxnav.world import cell_index, cells


@struct.dataclass
class OracleConfig:
    """The oracle's search: manoeuvres, horizon and the margins it keeps from each rule."""

    v_targets: tuple = (0.0, 0.5, 1.0)  # m/s, the speeds a manoeuvre holds
    w_targets: tuple = (-0.5, -0.25, 0.0, 0.25, 0.5)  # rad/s, the turn rates
    holds: tuple = struct.field(pytree_node=False, default=(4, 12))  # steps a target is held before pursuit
    horizon: int = struct.field(pytree_node=False, default=80)  # steps looked ahead
    check_every: int = struct.field(pytree_node=False, default=4)  # steps between checks of a manoeuvre
    k_turn: float = 2.0  # pursuit: (rad/s) per rad of the person's bearing
    k_gap: float = 1.5  # pursuit: (m/s) per m of distance error, about the person's walking speed
    carrot: float = 1.5  # m behind the person on their route: where trailing steers (1 m past its place there)
    band_margin: float = 0.2  # m inside [d_ped_min, d_ped_max] that costs (soft: the rule itself is hard)
    body_margin: float = 0.1  # m beyond the collision rule's reach that costs
    k_margin: float = 100.0  # cost per m^2 inside a margin, per check
    view_margin: float = 0.06  # rad inside the camera's half field of view where the person counts as seen
    lost_margin: int = 3  # steps kept below the lost time
    k_bearing: float = 2.0  # cost per rad^2 of the person's bearing (centring)
    k_unseen: float = 0.5  # cost per check with the person out of sight
    with_pd: bool = struct.field(pytree_node=False, default=False)  # one more manoeuvre: the PD's law on the true box and distance
    # What it foresees: "script", the person's scripted walk and the others by the crowd's model;
    # "constant", everyone walking on at their present velocity (what a follower that perceived
    # everyone's place and velocity perfectly, and knew nothing of where they go, could foresee);
    # "track", as "constant" with the person where the robot's track puts them (`track_ahead`).
    forecast: str = struct.field(pytree_node=False, default="script")


FORECASTS = ("script", "constant", "track")  # OracleConfig.forecast, --forecast
BIG = 1e4  # a manoeuvre that breaks a rule costs this, more the sooner it does


def person_ahead(params: Params, config: EnvConfig, sim: Sim, horizon: int) -> jnp.ndarray:
    """The followed person's arc lengths (H,) [m] along the route over the next `horizon` steps:
    the scripted walk, stepped as `jaxnav.env.step` steps it."""
    t = (sim.steps + jnp.arange(horizon)) * params.robot.dt
    speed = jax.vmap(lambda ti: _walk_speed(params, config, sim.walk, ti))(t)
    return sim.ped_s + jnp.cumsum(speed) * params.robot.dt


def _on_route(params: Params, s) -> pedestrian.Pedestrian:
    """The route's points at arc lengths `s` (H,) (positions (H, 2), whether past its end (H,))."""
    return jax.vmap(lambda si: pedestrian.locate(params.world, si, 0.0, 1.0))(s)


FORECAST_STRIDE = 2  # control periods per step of the others' forecast (each a step of the crowd's model)


def crowd_ahead(params: Params, sim: Sim, ped_xy: jnp.ndarray, horizon: int) -> jnp.ndarray:
    """The others' next `horizon` positions (H, N, 2) by the crowd's own model, stepped
    FORECAST_STRIDE periods at a time (a 0.2 s step is well inside its 0.5 s relaxation time),
    the person walking the script and the robot driving on at its present speeds. The oracle
    plans again each period, so how the others answer the robot's new course is seen as it happens."""
    k = FORECAST_STRIDE
    coarse = params.replace(robot=params.robot.replace(dt=params.robot.dt * k))

    def one(carry, xy):
        others, pose = carry
        pose = robot.integrate(pose, sim.vel, coarse.robot.dt)
        others = crowd.step(params.world, others, coarse, jnp.stack([xy, pose[:2]]))
        return (others, pose), others.xy

    steps = -(-horizon // k)
    person = ped_xy[jnp.minimum(jnp.arange(1, steps + 1) * k - 1, horizon - 1)]
    xy = jax.lax.scan(one, (sim.crowd, sim.pose), person)[1]  # (H / k, N, 2)
    before = jnp.concatenate([sim.crowd.xy[None], xy[:-1]])
    frac = (jnp.arange(1, k + 1) / k)[None, :, None, None]
    fine = before[:, None] + frac * (xy - before)[:, None]  # (H / k, k, N, 2): in between, on the straight
    return fine.reshape((steps * k,) + xy.shape[1:])[:horizon]


def constant_ahead(params: Params, sim: Sim, horizon: int):
    """The forecast "constant": the person's next `horizon` positions (H, 2), walking on at
    their present speed along their present heading, and that heading (2,); the others' (H, N,
    2) at their present velocities (None without a crowd)."""
    route = _on_route(params, jnp.stack([sim.ped_s, sim.ped_s + 0.05])).xy
    heading = _unit(route[1] - route[0])
    return _walked_on(params, sim, sim.ped_xy, sim.ped_v * heading, heading, horizon)


def track_ahead(params: Params, sim: Sim, horizon: int):
    """The forecast "track": as "constant", but the person where the robot's track puts them
    (`jaxnav.track`: its position and velocity, from the robot's frame into the world's), so the
    person's part is what the robot perceives. The env must observe the track."""
    x, y, vx, vy = (sim.track.mean[i] for i in range(4))
    c, s = jnp.cos(sim.pose[2]), jnp.sin(sim.pose[2])
    here = sim.pose[:2] + jnp.stack([c * x - s * y, s * x + c * y])
    velocity = jnp.stack([c * vx - s * vy, s * vx + c * vy])
    walks = jnp.sum(velocity**2) > 0.05**2
    heading = jnp.where(walks, _unit(velocity), _unit(here - sim.pose[:2]))  # standing: away from the robot
    return _walked_on(params, sim, here, velocity, heading, horizon)


def _unit(v):
    """v (2,) scaled to length 1 (0 stays 0)."""
    return v / jnp.maximum(jnp.sqrt(jnp.sum(v**2)), 1e-9)


def _walked_on(params: Params, sim: Sim, here, velocity, heading, horizon: int):
    """The person from `here` (2,) at `velocity` (2,) and the others at theirs over `horizon`
    periods: where the person is now (2,), their positions (H, 2), `heading` (2,) (where
    trailing's point behind them lies) and the others' positions (H, N, 2) or None."""
    t = (jnp.arange(horizon) + 1.0) * params.robot.dt
    others = None if sim.crowd is None else sim.crowd.xy + t[:, None, None] * sim.crowd.velocity
    return here, here + t[:, None] * velocity, heading, others


def _manoeuvres(oracle: OracleConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Targets (M, 2) v, w, how many steps each is held (M,) and what follows it (M,): 0
    pursuit of the person, 1 trailing along their route, 2 the PD's law (`with_pd`); the first
    two (three) are those from the start (held 0 steps)."""
    v, w = jnp.meshgrid(jnp.asarray(oracle.v_targets), jnp.asarray(oracle.w_targets), indexing="ij")
    grid = jnp.stack([v.ravel(), w.ravel()], -1)
    m = grid.shape[0] * len(oracle.holds)
    targets = jnp.concatenate([jnp.zeros((2, 2))] + [grid] * (2 * len(oracle.holds)))
    holds = jnp.concatenate([jnp.zeros(2, jnp.int32)]
                            + [jnp.full(grid.shape[0], n, jnp.int32) for n in oracle.holds] * 2)
    then = jnp.concatenate([jnp.array([0, 1]), jnp.zeros(m, jnp.int32), jnp.ones(m, jnp.int32)])
    if oracle.with_pd:
        targets, holds, then = (jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)]) for x in (targets, holds, then))
        then = then.at[-1].set(2)
    return targets, holds, then


def pursuit(params: Params, oracle: OracleConfig, pose, person_xy, person_speed, toward=None) -> jnp.ndarray:
    """Target speeds (2,) v, w that keep the task's distance to the person at `person_xy`,
    facing them, or steering for the point `toward` (2,) (trailing along their route)."""
    px, py = lidar.to_frame(person_xy[0], person_xy[1], pose)
    gap = jnp.sqrt(px * px + py * py) - params.person.ped_radius - params.task.d_target
    if toward is not None:
        px, py = lidar.to_frame(toward[0], toward[1], pose)
    bearing = jnp.arctan2(py, px)
    v = jnp.clip(person_speed + oracle.k_gap * gap, 0.0, params.robot.v_max) * jnp.maximum(jnp.cos(bearing), 0.0)
    return jnp.stack([v, jnp.clip(oracle.k_turn * bearing, -params.robot.w_max, params.robot.w_max)])


def pd_on_truth(params: Params, pose, vel, person_xy) -> jnp.ndarray:
    """Target speeds (2,) v, w of the PD's law (`jaxnav.policies.PDGains`' defaults, without its
    obstacle rule) at speeds `vel` on the person's true box column and distance from `pose`."""
    px, py = lidar.to_frame(person_xy[0], person_xy[1], pose)
    box, _ = camera.project_body(params, px, py)
    x_box = 0.5 * (box[0] + box[2])
    d_ped = jnp.sqrt(px * px + py * py) - params.person.ped_radius
    return jnp.stack(_pd_targets(PDGains(), params, jnp.stack([vel[0], vel[1], x_box, d_ped])))


def plan(params: Params, config: EnvConfig, oracle: OracleConfig, sim: Sim) -> jnp.ndarray:
    """The oracle's action (2,) for one episode in state `sim` (vmap for a batch)."""
    params = _on_map(params, sim.world_id)
    h = oracle.horizon
    if oracle.forecast not in FORECASTS:
        raise ValueError(f"forecast: expected one of {', '.join(FORECASTS)}, got {oracle.forecast!r}")
    if oracle.forecast == "track" and sim.track is None:
        raise ValueError("forecast 'track': expected an env that keeps the person's track (make_env(..., track=True))")
    here = sim.ped_xy
    if oracle.forecast == "script":
        s = person_ahead(params, config, sim, h)
        ped = _on_route(params, s)
        ped_xy, at_end = ped.xy, ped.at_end
        others = None if sim.crowd is None else crowd_ahead(params, sim, ped_xy, h)
        carrots = _on_route(params, s - oracle.carrot).xy
    else:  # the route's end unforeseen: every check counts
        ahead = constant_ahead if oracle.forecast == "constant" else track_ahead
        here, ped_xy, heading, others = ahead(params, sim, h)
        at_end = jnp.zeros(h, bool)
        carrots = ped_xy - oracle.carrot * heading
    checks = jnp.arange(oracle.check_every - 1, h, oracle.check_every)  # (K,) step indices checked
    task, cam = params.task, params.camera
    half_fov = math.atan2(cam.davis.width - cam.davis.cx, cam.davis.fx) - oracle.view_margin
    lo, hi = task.d_ped_min, task.d_ped_max
    lost_limit = int(round(task.lost_time / params.robot.dt)) - oracle.lost_margin

    walking = jnp.concatenate([jnp.sqrt(jnp.sum((ped_xy[:1] - here) ** 2, -1)),
                               jnp.sqrt(jnp.sum(jnp.diff(ped_xy, axis=0) ** 2, -1))]) / params.robot.dt
    before = jnp.concatenate([here[None], ped_xy[:-1]])  # where the person is when each step's action is chosen

    carrots = jnp.concatenate([carrots[:1], carrots[:-1]])

    def drive(target, hold, then):
        def one(carry, k):
            pose, vel = carry
            chase = jnp.where(then == 0, pursuit(params, oracle, pose, before[k], walking[k]),
                              pursuit(params, oracle, pose, before[k], walking[k], carrots[k]))
            if oracle.with_pd:
                chase = jnp.where(then == 2, pd_on_truth(params, pose, vel, before[k]), chase)
            aim = jnp.where(k < hold, target, chase)
            vel = robot.apply_action(vel, toward(params, vel, aim), params.robot)
            pose = robot.integrate(pose, vel, params.robot.dt)
            return (pose, vel), (pose, aim)

        return jax.lax.scan(one, (sim.pose, sim.vel), jnp.arange(h))[1]  # (H, 3), (H, 2)

    segs, circs = cells(params.world, *cell_index(params.world, sim.pose[0], sim.pose[1]))  # within sensor range of it
    if others is not None:
        body = jnp.full(others.shape[:2] + (1,), params.others.crowd_radius)
        crowd_circles = jnp.concatenate([others, body], -1)[checks]  # (K, N, 3)
    else:
        crowd_circles = jnp.zeros((checks.shape[0], 0, 3))

    def judge(poses):
        xy, heading, person = poses[checks, :2], poses[checks, 2], ped_xy[checks]
        rel = person - xy
        distance = jnp.sqrt(jnp.sum(rel**2, -1)) - params.person.ped_radius
        bearing = robot.wrap_angle(jnp.arctan2(rel[:, 1], rel[:, 0]) - heading)
        circles = jnp.concatenate([jnp.broadcast_to(circs, (checks.shape[0],) + circs.shape), crowd_circles], 1)
        clear = jnp.minimum(jnp.min(_to_segments(xy[:, None], segs[None]), -1),
                            jnp.min(jnp.sqrt(jnp.sum((xy[:, None] - circles[..., :2]) ** 2, -1)) - circles[..., 2], -1))
        seen = (jnp.abs(bearing) < half_fov) & (distance > cam.cam_near) & ~_blocked(xy, person, segs, circles)
        bad = (distance < lo) | (distance > hi) | (clear <= task.d_col_min)
        m = oracle.band_margin
        inside = (jnp.maximum(lo + m - distance, 0.0) + jnp.maximum(distance - hi + m, 0.0)
                  + jnp.maximum(task.d_col_min + oracle.body_margin - clear, 0.0))
        live = ~at_end[checks]  # the episode is won once the person reaches the route's end
        # Steps unseen in a row at each check, counting the steps already lost before the plan.
        def streak(run, s):
            run = jnp.where(s, 0, run + oracle.check_every)
            return run, run

        _, unseen = jax.lax.scan(streak, sim.lost_steps, seen)
        bad = live & (bad | (unseen > lost_limit))
        first = jnp.min(jnp.where(bad, jnp.arange(checks.shape[0]), checks.shape[0]))
        track = (task.k_dist * (distance - task.d_target) ** 2 + oracle.k_bearing * bearing**2
                 + oracle.k_unseen * ~seen + oracle.k_margin * inside**2)
        cost = jnp.sum(jnp.where(live, track, 0.0))
        return jnp.where(first < checks.shape[0], BIG * (2.0 - first / checks.shape[0]), 0.0) + cost

    targets, holds, then = _manoeuvres(oracle)
    costs, first_aim = jax.vmap(lambda *m: _judged(judge, drive(*m)))(targets, holds, then)
    return toward(params, sim.vel, first_aim[jnp.argmin(costs)])


def _to_segments(p, segs):
    """Distances (...) from points p (..., 2) to segments (..., 4)."""
    a, e = segs[..., :2], segs[..., 2:] - segs[..., :2]
    t = jnp.clip(jnp.sum((p - a) * e, -1) / jnp.maximum(jnp.sum(e * e, -1), 1e-12), 0.0, 1.0)
    return jnp.sqrt(jnp.sum((a + t[..., None] * e - p) ** 2, -1))


def _blocked(a, b, segs, circles):
    """Whether each sight line from a (K, 2) to b (K, 2) crosses a segment (S, 4) or passes
    through a circle (K, C, 3)."""
    d = (b - a)[:, None]  # (K, 1, 2)
    p, e = segs[None, :, :2], segs[None, :, 2:] - segs[None, :, :2]
    cross = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    q = p - a[:, None]
    t = (q[..., 0] * e[..., 1] - q[..., 1] * e[..., 0]) / jnp.where(cross == 0, 1.0, cross)
    u = (q[..., 0] * d[..., 1] - q[..., 1] * d[..., 0]) / jnp.where(cross == 0, 1.0, cross)
    by_seg = (cross != 0) & (t > 0) & (t < 1) & (u >= 0) & (u <= 1)
    c = circles[..., :2] - a[:, None]
    s = jnp.clip(jnp.sum(c * d, -1) / jnp.maximum(jnp.sum(d * d, -1), 1e-12), 0.0, 1.0)
    by_circ = jnp.sum((c - s[..., None] * d) ** 2, -1) < circles[..., 2] ** 2
    return jnp.any(by_seg, -1) | jnp.any(by_circ, -1)


def _judged(judge, driven):
    poses, aims = driven
    return judge(poses), aims[0]


def episodes(env, key: jax.Array, num_episodes: int, max_steps: int | None = None,
             oracle: OracleConfig | None = None) -> Episodes:
    """The oracle's episodes from the starts `key` seeds (those of `train.evaluate.run_episodes`
    with the same key), as NumPy arrays."""
    max_steps = max_steps or int(round(env.params.task.time_limit / env.params.robot.dt))
    run = run_episodes(env, functools.partial(_act, env), key, num_episodes, max_steps,
                           params=oracle or OracleConfig(), reads="state")
    return Episodes(*(np.asarray(x) for x in run))


def _act(env, oracle, sim, key):
    return plan(env.params, env.config, oracle, sim)


def failures_won(cause: np.ndarray, oracle_cause: np.ndarray) -> dict[str, tuple[int, int]]:
    """Per cause of a controller's failed episodes (`cause` (N,)): how many failed, and of those
    how many the oracle won from the same start (`oracle_cause` (N,))."""
    won = oracle_cause == Cause.PATH_END
    return {Cause(c).name.lower(): (int(np.sum(cause == c)), int(np.sum((cause == c) & won)))
            for c in sorted(set(cause.tolist()) - {int(Cause.PATH_END)})}


PERCEPTIONS = ("ideal", "shipped")  # --perception


@dataclasses.dataclass(frozen=True)
class OracleRun:
    """Settings of `python -m jaxnav.oracle` (each is a flag of the same name, `_` written `-`)."""

    scenario: str = "heldout"
    """Built-in scenario name (paper), procedural:SEED, a scenario JSON path, or a pool of maps: procedural (the 64 training maps), heldout (100 others), procedural:LOW-HIGH."""
    crowd: int = 0
    """Other pedestrians walking in every episode."""
    policies: str = "pd"
    """Comma-separated controllers whose failures are looked up: pd (the PD expert), pd-ideal (the PD with the ideal detector), pd-track (the PD with its box associated by the person's track, as in the main job), baseline (jaxnav.baseline on the track and 8 LIDAR sectors) or an actor checkpoint directory."""
    episodes: int = 1000
    """Episodes, one per env (evaluation stream)."""
    seed: int = 0
    """Seed of the evaluation stream."""
    json: str = ""
    """Also write the table to this JSON file; empty: none."""
    perception: str = "ideal"
    """What makes the oracle's own boxes, depth reads and association, and so its lost, too_far and too_close: 'ideal' (the ideal detector, the box always the person's) or 'shipped' (the controllers' perception: the shipped noise model, the box associated by the person's track, as in the main job)."""
    k_bearing: float = OracleConfig().k_bearing
    """The oracle's cost per rad^2 of the person's bearing: how hard it keeps them centred (the shipped noise model boxes a person off-centre less often)."""
    view_margin: float = OracleConfig().view_margin
    """rad inside the camera's half field of view where the oracle counts the person as seen."""
    with_pd: bool = False
    """Also try the PD's law on the true box and distance as a manoeuvre (the oracle then drives as the PD does unless it foresees the PD's course breaking a rule sooner, or costing more)."""
    forecast: str = "script"
    """What the oracle foresees: 'script' (the person's scripted walk, the others by the crowd's own model), 'constant' (everyone walking on at their present velocity: what perfect perception of the present allows, knowing nothing of where anyone goes) or 'track' (as 'constant', the person where the robot's track puts them; with --perception shipped)."""

    def __post_init__(self):
        flags.integer("episodes", self.episodes, 1)
        flags.require("perception", self.perception, self.perception in PERCEPTIONS, " or ".join(map(repr, PERCEPTIONS)))
        flags.require("forecast", self.forecast, self.forecast in FORECASTS,
                      ", ".join(map(repr, FORECASTS[:-1])) + f" or {FORECASTS[-1]!r}")
        flags.require("forecast", self.forecast, self.forecast != "track" or self.perception == "shipped",
                      "'track' only with --perception shipped (the env that keeps the person's track)")
        flags.require("k_bearing", self.k_bearing, flags.finite(self.k_bearing) and self.k_bearing >= 0, "a number >= 0")
        flags.require("view_margin", self.view_margin, flags.finite(self.view_margin) and 0 <= self.view_margin < 0.5,
                      "a number in [0, 0.5) rad (the camera's half field of view is 0.53 rad)")
        flags.integer("seed", self.seed, 0)
        flags.integer("crowd", self.crowd, 0)
        names = flags.items(self.policies)
        flags.require("policies", self.policies, len(names) == len(set(names)) and names, "a comma-separated list without repeats")
        if self.json:
            flags.output_file("json", self.json, (".json",))


def _controller(name: str, env_of):
    """(env, policy) of a controller named on the command line."""
    if name in ("pd", "pd-ideal"):
        env = env_of(None if name == "pd" else GaussianDetector())
        return env, make_pd_policy(env.params)
    if name in ("baseline", "pd-track"):
        env = env_of(None, **baseline.OBSERVATION)
        return env, baseline.make_baseline(env) if name == "baseline" else make_pd_policy(env.params)
    from train.checkpoint import load_actor

    policy, _, settings = load_actor(name)
    return env_of(None, **settings["observation"]), policy


def main(argv=None) -> None:
    from train.checkpoint import CheckpointError
    from train.evaluate import run_episodes

    args = flags.parse(OracleRun, argv, "python -m jaxnav.oracle", __doc__.splitlines()[0])

    def env_of(detector, **observation):
        extra = {} if detector is None else {"detector": detector}
        return make_env(args.scenario, crowd=args.crowd, **extra, **observation)

    try:
        controllers = {name: _controller(name, env_of) for name in flags.items(args.policies)}
        env = (env_of(GaussianDetector(), association="truth") if args.perception == "ideal"
               else env_of(None, **baseline.OBSERVATION))
    except (ScenarioError, ValueError) as e:
        sys.exit(f"error: {e}")
    except CheckpointError as e:
        sys.exit(f"error: --policies: expected pd, pd-ideal, pd-track, baseline or a checkpoint directory: {e}")
    key = seeds.stream(args.seed, "evaluation")
    t0 = time.perf_counter()
    searched = OracleConfig(k_bearing=args.k_bearing, view_margin=args.view_margin, with_pd=args.with_pd,
                            forecast=args.forecast)
    oracle_cause = episodes(env, key, args.episodes, oracle=searched).cause
    won = oracle_cause == Cause.PATH_END
    ends = {c.name.lower(): int(np.sum(oracle_cause == c)) for c in Cause if np.any(oracle_cause == c)}
    seen_by = ("" if args.perception == "ideal" else ", the controllers' perception") + {
        "script": "", "constant": ", foreseeing constant velocities",
        "track": ", foreseeing the track's person and the others at constant velocities"}[args.forecast]
    print(f"oracle on {args.scenario}, {args.crowd} others{seen_by}: {won.mean():.1%} of {args.episodes} "
          f"({time.perf_counter() - t0:.0f} s); ends: " + ", ".join(f"{c} {n}" for c, n in ends.items()))
    table = {"scenario": args.scenario, "crowd": args.crowd, "episodes": args.episodes, "perception": args.perception,
             "k_bearing": args.k_bearing, "view_margin": args.view_margin, "with_pd": args.with_pd,
             "forecast": args.forecast, "oracle": ends,
             "controllers": {}, "oracle_causes": [Cause(int(c)).name.lower() for c in oracle_cause]}
    width = max(len("controller"), *(len(name) for name in controllers))
    print(f"  {'controller':<{width}} {'cause':<17} {'failed':>7} {'oracle wins':>12}")
    for name, (cenv, policy) in controllers.items():
        cause = run_episodes(cenv, policy, key, args.episodes).cause
        rows = failures_won(cause, oracle_cause)
        table["controllers"][name] = {"success": float(np.mean(cause == Cause.PATH_END)), "failures": rows,
                                      "causes": [Cause(int(c)).name.lower() for c in cause]}
        for c, (failed, wins) in rows.items():
            print(f"  {name:<{width}} {c:<17} {failed:>7} {wins:>6} ({wins / failed:4.0%})")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
