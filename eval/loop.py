"""Closed-loop episodes with the real detector: per control step the controller acts, the camera
makes the SAE of the read window (`eval.camera`), the YOLOv5s finds the box, and the env steps
with that detection (`jaxnav.detection.ExternalDetector`: the depth read at the box's column,
the LIDAR, reward and termination are the env's own code).

Every controller's episodes run side by side in one batch: one vmapped render and one batched
detector call per step serve them all. The camera renders only the episodes still running, gathered
into a batch padded to a power of two (one compilation per size that occurs), so that a batch whose
episodes end at different times costs what its running episodes cost.
"""

from __future__ import annotations

import functools
import sys
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from eval import camera as cam
from jaxnav import pedestrian, robot
from jaxnav.camera import Target
from jaxnav.detection import Given
from jaxnav.env import people_of, person_gap
from jaxnav.reward import Cause
from jaxnav.rollout import Episodes
from jaxnav.wrappers import OneEpisode

STAGES = ("render", "events", "sae", "detector", "video", "rest")


class Record(NamedTuple):
    """Per step of the batch (T, B, ...), beside the env's `Episodes`."""

    true_box: np.ndarray  # (T, B, 4) the renderer's box of the person at the read window's end; -1 if unseen
    det_box: np.ndarray  # (T, B, 4) the detector's best box; nan if none
    det_score: np.ndarray  # (T, B) its score; nan if none
    called: np.ndarray  # (T, B) bool, the detector ran on this step's window
    active: np.ndarray  # (T, B) pixels with an event in the read window
    target: Target  # (T, B) the env's ideal view after the step: the conditions a noise model looks up
    others_box: np.ndarray  # (T, B, N, 4) the renderer's boxes of the others (N = 0 without a crowd)
    # With a crowd (None without): the others' ideal views after the step ((T, B, N) fields), the
    # boxes the step was given (T, B, M, 4) (nan: none) and whom each is on (T, B, M), and the
    # association's count of steps without a box after the step (T, B).
    others: Target | None = None
    boxes: np.ndarray | None = None
    boxes_on: np.ndarray | None = None
    unassociated: np.ndarray | None = None


class People(NamedTuple):
    """Who is where in the batch's step (what a video draws beside the boxes)."""

    others_box: np.ndarray  # (B, N, 4) the renderer's boxes of the others
    others_xy: np.ndarray | None  # (B, N, 2) m, their positions; None without a crowd
    x_box: np.ndarray  # (B,) px, the robot's box centre (observed)
    box_on: np.ndarray  # (B,) whom it is on: 0 the followed person, k other k, -1 no one


class Run(NamedTuple):
    episodes: Episodes  # (T, B) the batch's episodes (numpy)
    record: Record
    seconds: dict  # per stage (STAGES), wall time over the whole run, compilation excluded
    compile_s: float  # compiling the stages and warming the detector up, before the run
    detector_calls: int  # frames the detector ran on
    detector_batches: int  # its batched calls


def starts(env, key: jax.Array, episodes: int, copies: int):
    """The same `episodes` starts (OneEpisode's, from `key`) repeated for `copies` controllers:
    a brax State batch (copies * episodes, ...), controller-major."""
    key_reset, _ = jax.random.split(key)
    state = OneEpisode(env, episodes).reset(key_reset)
    return jax.tree.map(lambda x: jnp.concatenate([x] * copies), state)


def whom(boxes: np.ndarray, people: np.ndarray, least_iou: float = 0.3) -> np.ndarray:
    """(M,) int32, whom each detected box (M, 4) is on: the index of the person (P, 4) boxes (the
    renderer's: the followed person first, -1 rows unseen) it overlaps most, if by IoU >=
    `least_iou`; -1 otherwise (a box on no one)."""
    lo = np.maximum(boxes[:, None, :2], people[None, :, :2])
    hi = np.minimum(boxes[:, None, 2:], people[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0.0, None), -1)
    area = lambda b: np.prod(np.clip(b[..., 2:] - b[..., :2], 0.0, None), -1)  # noqa: E731
    iou = inter / np.maximum(area(boxes)[:, None] + area(people)[None, :] - inter, 1e-9)
    iou = np.where(people[None, :, 0] >= 0, iou, 0.0)
    best = np.argmax(iou, 1)
    return np.where(iou[np.arange(len(boxes)), best] >= least_iou, best, -1).astype(np.int32)


def given_of(detected, x_box, on) -> Given:
    """The detections handed to the env's step: with a crowd (M,) boxes per episode and whom each is on."""
    if np.ndim(detected) == 1:
        return Given(jnp.asarray(detected), jnp.asarray(x_box))
    return Given(jnp.asarray(detected), jnp.asarray(x_box), jnp.asarray(on, jnp.int32))


def bucket(n: int, size: int) -> int:
    """The camera's batch for `n` running episodes of `size`: the next power of two, at most `size`."""
    return min(size, 1 << max(n - 1, 0).bit_length())


class Stopwatch:
    """Wall time per stage: `lap(stage)` adds the time since the last lap to that stage."""

    def __init__(self):
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self.seconds["compile"] = 0.0
        self._last = time.perf_counter()

    def lap(self, stage: str | None) -> None:
        """None: the time since the last lap counts nowhere."""
        now = time.perf_counter()
        if stage is not None:
            self.seconds[stage] += now - self._last
        self._last = now


class LoopState(NamedTuple):
    """The loop's state between two control steps: the env's batch and, host side, what the camera
    and the detector last gave each episode (rows of ended episodes keep their last values)."""

    env: Any  # brax State (B, ...)
    key: jax.Array
    pixels: Any  # the DVS pixels (B, ...) with the "full" history; None with the shortcut
    sae: np.ndarray  # (B, 2, H, W) the SAE of each episode's read window
    true_box: np.ndarray  # (B, 4) the renderer's box of the person; -1 if unseen
    others_box: np.ndarray  # (B, N, 4) the renderer's boxes of the others
    active: np.ndarray  # (B,) pixels with an event in the read window
    given: Given  # (B,) or (B, M) the detections the env is handed: reported, centre column [px], whom on
    boxes: np.ndarray | None  # (B, M, 4) the boxes behind them (with a crowd; nan: none)
    det_box: np.ndarray  # (B, 4) the detector's best box at its last call; nan if none
    det_score: np.ndarray  # (B,) its score
    last_active: np.ndarray  # (B,) active pixels at the detector's last call (-1: none yet)
    since: np.ndarray  # (B,) steps since the detector's last call


class Row(NamedTuple):
    """One control step of the batch, after the env's step (B, ...): what `Run` stacks over time."""

    obs: Any  # (B, 6) the observation after the step
    action: Any  # (B, 2) the controller's action
    reward: Any  # (B,)
    detected: Any  # (B,) bool, the robot took a box
    alive: np.ndarray  # (B,) bool, running before the step
    pose: Any  # (B, 3) the robot's pose after the step
    ped_s: Any  # (B,) m, the person's arc length
    box_on: Any  # (B,) int32, whom the robot's box is on (0 the followed person, -1 no one)
    gap: Any  # (B,) m to the nearest other (jaxnav.env.person_gap)
    true_box: np.ndarray  # (B, 4) the renderer's box of the person; -1 if unseen
    det_box: np.ndarray  # (B, 4) the detector's best box; nan if none
    det_score: np.ndarray  # (B,) its score
    called: np.ndarray  # (B,) bool, the detector ran on this step's window
    active: np.ndarray  # (B,) pixels with an event in the read window
    target: Target  # (B,) the env's ideal view of the person after the step
    others_box: np.ndarray  # (B, N, 4) the renderer's boxes of the others
    others: Target | None  # (B, N) their ideal views (None without a crowd)
    boxes: np.ndarray | None  # (B, M, 4) the boxes the step was given (with a crowd)
    boxes_on: np.ndarray | None  # (B, M) whom each is on (with a crowd)
    unassociated: Any  # (B,) the association's steps without a box (with a crowd; else None)


def run(env, act: Callable, state, camera, detect: Callable | None, *, window: str = "time",
        adaptive_change: float = 0.3, adaptive_hold: int = 5, max_steps: int, key: jax.Array,
        on_step: Callable | None = None, progress: bool = True, compact: bool = True) -> Run:
    """Steps the batch `state` until every episode ends (at most `max_steps`).

    Args:
      env: the env with an `ExternalDetector`.
      act: (obs (B, 6), key) -> action (B, 2), traceable (the key changes every step).
      camera: the batched stages of `eval.camera.make_camera` (frames, events, shot, power_on).
      detect: (SAE frames (N, 2, H, W) numpy) -> list of `detector.detector.Boxes`.
      window: "time" or "count" run the detector on every step; "adaptive" only where the read
        window's active pixels changed by more than `adaptive_change` (relative) since the
        episode's last call, or `adaptive_hold` steps have passed; otherwise the last box stays.
      on_step: called as on_step(t, sae (B, 2, H, W), true_box, det_box, pose, ped_xy, alive, People);
        the rows of ended episodes hold their last values.
      compact: render only the running episodes (`bucket`); False renders the whole batch every
        step (the same episodes: every episode keeps its own random stream).
    """
    watch = Stopwatch()  # from here on
    first, step = make_step(env, act, camera, detect, window=window, adaptive_change=adaptive_change,
                            adaptive_hold=adaptive_hold, compact=compact, watch=watch)
    loop = first(state, key)  # compiles every stage and warms the detector up
    sim0 = state.pipeline_state
    start_obs, start_pose, start_ped_s = (np.asarray(x) for x in (state.obs, sim0.pose, sim0.ped_s))
    rows = []
    t_start = time.perf_counter()
    for t in range(max_steps):
        stepped = step(loop)
        if stepped is None:  # every episode has ended
            break
        loop, row = stepped
        rows.append(row)
        if on_step is not None:
            sim = loop.env.pipeline_state
            crowd = None if sim.crowd is None else np.asarray(sim.crowd.xy)
            on_step(t, loop.sae, loop.true_box, loop.det_box, np.asarray(sim.pose), np.asarray(sim.ped_xy), row.alive,
                    People(loop.others_box, crowd, np.asarray(loop.env.obs[:, 2]), np.asarray(sim.box_on)))
            watch.lap("video")
        if progress and (t + 1) % 50 == 0:
            elapsed = time.perf_counter() - t_start
            print(f"\r  step {t + 1:5d}  {int(row.alive.sum()):3d} of {len(row.alive)} running  {elapsed:6.1f} s  "
                  f"({1e3 * elapsed / (t + 1):5.1f} ms per step of the batch)", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    r = Row._make(jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *column) for column in zip(*rows))
    sim = loop.env.pipeline_state
    episodes = Episodes(obs=r.obs, action=r.action, reward=r.reward, detected=r.detected, alive=r.alive, pose=r.pose,
                        ped_s=r.ped_s, box_on=r.box_on, person_gap=r.gap, start_obs=start_obs, start_pose=start_pose,
                        start_ped_s=start_ped_s, cause=np.asarray(sim.cause), length=np.asarray(sim.steps))
    record = Record(true_box=r.true_box, det_box=r.det_box, det_score=r.det_score, called=r.called, active=r.active,
                    target=r.target, others_box=r.others_box, others=r.others, boxes=r.boxes, boxes_on=r.boxes_on,
                    unassociated=r.unassociated)
    seconds = {name: watch.seconds[name] for name in STAGES}
    return Run(episodes, record, seconds, watch.seconds["compile"], int(r.called.sum()), int(r.called.any(1).sum()))


def make_step(env, act: Callable, camera, detect: Callable | None, *, window: str, adaptive_change: float,
              adaptive_hold: int, compact: bool, watch: Stopwatch) -> tuple[Callable, Callable]:
    """The loop's two functions: `first(state, key) -> LoopState`, which compiles every stage and
    warms the detector up (into `watch`'s "compile"), and `step(LoopState) -> (LoopState, Row)`,
    one control step of the batch (None once every episode has ended): the controller acts, the
    camera renders the running episodes, the detector runs, the env steps with its boxes. Each
    stage's wall time goes to `watch` (`STAGES`; compiling a new bucket to "compile")."""
    frames, events, shot, power_on, history = camera.frames, camera.events, camera.shot, camera.power_on, camera.history
    batch = OneEpisode(env, 1)  # stepping only; the batch size comes from the state
    max_boxes = env.params.detector.boxes  # with a crowd, every box up to this many is a candidate

    def stepped(s, a, g):  # the env's step with the given detection, and its ideal view after it
        s = batch.step(s.replace(pipeline_state=s.pipeline_state.replace(tracker=g)), a)
        return s, jax.vmap(lambda sim: people_of(env.params, sim))(s.pipeline_state)

    step_fn = jax.jit(stepped)
    gap = jax.jit(jax.vmap(functools.partial(person_gap, env.params)))

    def walking(sim):  # the env's walking speed over the coming step (env.step's)
        return jax.vmap(lambda w, k: pedestrian.walk_speed(w, k * env.params.robot.dt))(sim.walk, sim.steps)

    @jax.jit
    def prepare(s, key):  # the controller's action and the step's motion, in one call
        sim = s.pipeline_state
        a = act(s.obs, key)
        vel = jax.vmap(lambda v, u: robot.apply_action(v, u, env.params.robot))(sim.vel, a)
        return a, cam.Step(sim.pose, sim.vel, vel, sim.ped_s, walking(sim), sim.crowd), sim.cause == Cause.RUNNING

    compiled = set()

    def camera_of(rows, step, pixels, keys, size, timed=True):
        """The camera's stages on the episodes `rows` (all of them unless `compact`), padded to a
        bucket: (rows, their pixels after the step, (sae, box, active, others' boxes) of each row).
        `timed`: render and events each into their stage (else all into the caller's)."""
        lap = watch.lap if timed else lambda stage: None
        rows = rows if compact else np.arange(size)
        picked = np.concatenate([rows, np.full(bucket(len(rows), size) - len(rows), rows[0])])
        pick = lambda tree: jax.tree.map(lambda x: x[picked], tree)  # noqa: E731
        intensity, boxes = jax.block_until_ready(frames(pick(step)))
        lap("render")
        pixels_next, dense = jax.block_until_ready(events(None if pixels is None else pick(pixels), intensity,
                                                          keys[picked]))
        lap("events")
        got = jax.block_until_ready(shot(dense, boxes))
        n = len(rows)
        return rows, jax.tree.map(lambda x: x[:n], pixels_next), tuple(np.asarray(x)[:n] for x in got)

    def first(state, key) -> LoopState:
        size = state.obs.shape[0]
        sim0 = state.pipeline_state
        pixels = None
        if history == "full":
            key, key_on = jax.random.split(key)
            zero = jnp.zeros((size, 2))
            pixels = power_on(cam.Step(sim0.pose, zero, zero, sim0.ped_s, walking(sim0), sim0.crowd),
                              jax.random.split(key_on, size))
        watch.lap(None)  # the pixels' power-on counts nowhere; compiling starts here
        action, step, _ = prepare(state, key)
        _, _, (warm, _, _, warm_others) = camera_of(np.arange(size), step, pixels, jax.random.split(key, size), size,
                                                    timed=False)
        if detect is not None:
            detect(warm[:1])
        shape = (size, max_boxes) if max_boxes else (size,)
        given = Given(np.zeros(shape, bool), np.zeros(shape, np.float32), np.full(shape, -1, np.int32))
        jax.block_until_ready(step_fn(state, action, given_of(*given)))
        compiled.add(size)
        watch.lap("compile")
        return LoopState(
            env=state, key=key, pixels=pixels, sae=np.zeros_like(warm, shape=(size, *warm.shape[1:])),
            true_box=np.full((size, 4), -1.0, np.float32), others_box=np.full(warm_others.shape, -1.0, np.float32),
            active=np.zeros(size, np.int32),
            given=given,
            boxes=np.full((*shape, 4), np.nan, np.float32) if max_boxes else None,
            det_box=np.full((size, 4), np.nan, np.float32), det_score=np.full(size, np.nan, np.float32),
            last_active=np.full(size, -1.0), since=np.zeros(size, np.int64))

    def detections(loop: LoopState, run_now: np.ndarray, found: list) -> None:
        """The detector's boxes into the state's host arrays (in place), for the episodes it ran on."""
        last_det, last_x, last_on = loop.given
        for i, boxes_i in zip(np.flatnonzero(run_now), found):
            hit = len(boxes_i.score) > 0
            loop.det_box[i] = boxes_i.xyxy[0] if hit else np.nan
            loop.det_score[i] = boxes_i.score[0] if hit else np.nan
            centres = 0.5 * (boxes_i.xyxy[:, 0] + boxes_i.xyxy[:, 2])
            if max_boxes:  # every box a candidate, and whom each is on
                m = min(len(centres), max_boxes)
                last_det[i], last_x[i], last_on[i] = np.arange(max_boxes) < m, 0.0, -1
                last_x[i, :m] = centres[:m]
                loop.boxes[i], loop.boxes[i, :m] = np.nan, boxes_i.xyxy[:m]
                last_on[i, :m] = whom(boxes_i.xyxy[:m], np.concatenate([loop.true_box[i][None], loop.others_box[i]]))
            else:
                last_det[i], last_x[i] = hit, centres[0] if hit else 0.0
            loop.last_active[i], loop.since[i] = loop.active[i], 0
        loop.since[~run_now] += 1

    def step(loop: LoopState) -> tuple[LoopState, Row] | None:
        size = loop.active.shape[0]
        key, key_dvs, key_act = jax.random.split(loop.key, 3)
        action, motion, alive = prepare(loop.env, key_act)
        alive = np.asarray(alive)
        if not alive.any():
            return None
        rows = np.flatnonzero(alive)
        keys = jax.random.split(key_dvs, size)  # each episode's own, whichever of them run
        watch.lap("rest")
        if compact and bucket(len(rows), size) not in compiled:  # off the stages' clock
            camera_of(rows, motion, loop.pixels, keys, size, timed=False)
            compiled.add(bucket(len(rows), size))
            watch.lap("compile")
        rendered, pixels_next, (sae_rows, box_rows, active_rows, others_rows) = camera_of(rows, motion, loop.pixels,
                                                                                          keys, size)
        loop.sae[rendered], loop.true_box[rendered], loop.active[rendered] = sae_rows, box_rows, active_rows
        loop.others_box[rendered] = others_rows
        watch.lap("sae")
        if window == "adaptive":
            change = np.abs(loop.active - loop.last_active) > adaptive_change * np.maximum(loop.last_active, 1.0)
            run_now = alive & ((loop.last_active < 0) | change | (loop.since + 1 >= adaptive_hold))
        else:
            run_now = alive
        found = detect(loop.sae[run_now]) if run_now.any() else []
        watch.lap("detector")
        detections(loop, run_now, found)
        state, (target, views) = step_fn(loop.env, action, given_of(*loop.given))
        pixels = loop.pixels
        if history == "full":  # the running episodes' pixels move on
            pixels = jax.tree.map(lambda p, q: p.at[rendered].set(q), pixels, pixels_next)
        sim = state.pipeline_state
        row = Row(obs=state.obs, action=action, reward=state.reward, detected=sim.detected, alive=alive,
                  pose=sim.pose, ped_s=sim.ped_s, box_on=sim.box_on, gap=gap(sim), true_box=loop.true_box.copy(),
                  det_box=loop.det_box.copy(), det_score=loop.det_score.copy(), called=run_now,
                  active=loop.active.copy(), target=target, others_box=loop.others_box.copy(), others=views,
                  boxes=None if loop.boxes is None else loop.boxes.copy(),
                  boxes_on=loop.given.on.copy() if max_boxes else None,
                  unassociated=sim.unassociated if max_boxes else None)
        watch.lap("rest")
        return loop._replace(env=state, key=key, pixels=pixels), row

    return first, step


def take(episodes: Episodes, record: Record, rows: slice) -> tuple[Episodes, Record]:
    """The episodes `rows` of a batch (one controller's)."""
    return episodes.select(rows), jax.tree.map(lambda x: x[:, rows], record)
