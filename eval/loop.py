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
from typing import Callable, NamedTuple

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
    frames, events, shot, power_on, history = camera.frames, camera.events, camera.shot, camera.power_on, camera.history
    batch = OneEpisode(env, 1)  # stepping only; the batch size comes from `state`
    def stepped(s, a, g):  # the env's step with the given detection, and its ideal view after it
        s = batch.step(s.replace(pipeline_state=s.pipeline_state.replace(tracker=g)), a)
        return s, jax.vmap(lambda sim: people_of(env.params, sim))(s.pipeline_state)

    step_fn = jax.jit(stepped)
    gap = jax.jit(jax.vmap(functools.partial(person_gap, env.params)))

    def walking(sim):  # the env's walking speed over the coming step (env.step's)
        return jax.vmap(lambda w, k: pedestrian.walk_speed(w, k * env.params.dt))(sim.walk, sim.steps)

    @jax.jit
    def prepare(s, key):  # the controller's action and the step's motion, in one call
        sim = s.pipeline_state
        a = act(s.obs, key)
        vel = jax.vmap(lambda v, u: robot.apply_action(v, u, env.params))(sim.vel, a)
        return a, cam.Step(sim.pose, sim.vel, vel, sim.ped_s, walking(sim), sim.crowd), sim.cause == Cause.RUNNING

    size = state.obs.shape[0]
    seconds = dict.fromkeys(STAGES, 0.0)
    sim0 = state.pipeline_state
    start_obs, start_pose, start_ped_s = (np.asarray(x) for x in (state.obs, sim0.pose, sim0.ped_s))
    pixels = None
    if history == "full":
        key, key_on = jax.random.split(key)
        zero = jnp.zeros((size, 2))
        pixels = power_on(cam.Step(sim0.pose, zero, zero, sim0.ped_s, walking(sim0), sim0.crowd),
                          jax.random.split(key_on, size))

    def camera_of(rows, step, pixels, keys):
        """The camera's stages on the episodes `rows` (all of them unless `compact`), padded to a
        bucket: (rows, their pixels after the step, (sae, box, active, others' boxes) of each row, stage times)."""
        rows = rows if compact else np.arange(size)
        picked = np.concatenate([rows, np.full(bucket(len(rows), size) - len(rows), rows[0])])
        pick = lambda tree: jax.tree.map(lambda x: x[picked], tree)  # noqa: E731
        intensity, boxes = jax.block_until_ready(frames(pick(step)))
        t_frames = time.perf_counter()
        pixels_next, dense = jax.block_until_ready(events(None if pixels is None else pick(pixels), intensity,
                                                          keys[picked]))
        t_events = time.perf_counter()
        got = jax.block_until_ready(shot(dense, boxes))
        n = len(rows)
        return rows, jax.tree.map(lambda x: x[:n], pixels_next), tuple(np.asarray(x)[:n] for x in got), \
            (t_frames, t_events)

    # Compile every stage (each bucket when it first occurs) and warm the detector up off the clock.
    t_compile = time.perf_counter()
    action, step, _ = prepare(state, key)
    _, _, (warm, _, _, warm_others), _ = camera_of(np.arange(size), step, pixels, jax.random.split(key, size))
    if detect is not None:
        detect(warm[:1])
    boxes = env.params.detector.boxes  # with a crowd, every box up to this many is a candidate
    shape = (size, boxes) if boxes else (size,)
    jax.block_until_ready(step_fn(state, action, given_of(np.zeros(shape, bool), np.zeros(shape), np.full(shape, -1))))
    compiled = {size}
    compile_s = time.perf_counter() - t_compile
    sae_np = np.zeros_like(warm, shape=(size, *warm.shape[1:]))
    true_box = np.full((size, 4), -1.0, np.float32)
    others_box = np.full(warm_others.shape, -1.0, np.float32)
    active = np.zeros(size, np.int32)
    last_det = np.zeros(shape, bool)
    last_x = np.zeros(shape, np.float32)
    last_on = np.full(shape, -1, np.int32)
    last_boxes = np.full((*shape, 4), np.nan, np.float32) if boxes else None
    last_box = np.full((size, 4), np.nan, np.float32)
    last_score = np.full(size, np.nan, np.float32)
    last_active = np.full(size, -1.0)
    since = np.zeros(size, np.int64)
    kept, calls, batches = [], 0, 0
    t_start = time.perf_counter()
    for t in range(max_steps):
        t0 = time.perf_counter()
        key, key_dvs, key_act = jax.random.split(key, 3)
        action, step, alive = prepare(state, key_act)
        alive = np.asarray(alive)
        if not alive.any():
            break
        rows = np.flatnonzero(alive)
        keys = jax.random.split(key_dvs, size)  # each episode's own, whichever of them run
        if compact and bucket(len(rows), size) not in compiled:  # off the stages' clock
            t_compile = time.perf_counter()
            camera_of(rows, step, pixels, keys)
            compiled.add(bucket(len(rows), size))
            spent = time.perf_counter() - t_compile
            compile_s += spent
            t0 += spent
        t1 = time.perf_counter()
        rendered, pixels_next, (sae_rows, box_rows, active_rows, others_rows), (t2, t3) = camera_of(rows, step, pixels,
                                                                                                    keys)
        sae_np[rendered], true_box[rendered], active[rendered] = sae_rows, box_rows, active_rows
        others_box[rendered] = others_rows
        t4 = time.perf_counter()
        if window == "adaptive":
            change = np.abs(active - last_active) > adaptive_change * np.maximum(last_active, 1.0)
            run_now = alive & ((last_active < 0) | change | (since + 1 >= adaptive_hold))
        else:
            run_now = alive
        found = detect(sae_np[run_now]) if run_now.any() else []
        t5 = time.perf_counter()
        for i, boxes_i in zip(np.flatnonzero(run_now), found):
            hit = len(boxes_i.score) > 0
            last_box[i] = boxes_i.xyxy[0] if hit else np.nan
            last_score[i] = boxes_i.score[0] if hit else np.nan
            centres = 0.5 * (boxes_i.xyxy[:, 0] + boxes_i.xyxy[:, 2])
            if boxes:  # every box a candidate, and whom each is on
                m = min(len(centres), boxes)
                last_det[i], last_x[i], last_on[i] = np.arange(boxes) < m, 0.0, -1
                last_x[i, :m] = centres[:m]
                last_boxes[i], last_boxes[i, :m] = np.nan, boxes_i.xyxy[:m]
                last_on[i, :m] = whom(boxes_i.xyxy[:m], np.concatenate([true_box[i][None], others_box[i]]))
            else:
                last_det[i], last_x[i] = hit, centres[0] if hit else 0.0
            last_active[i], since[i] = active[i], 0
        since[~run_now] += 1
        calls += int(run_now.sum())
        batches += int(run_now.any())
        state, (target, views) = step_fn(state, action, given_of(last_det, last_x, last_on))
        if history == "full":  # the running episodes' pixels move on
            pixels = jax.tree.map(lambda p, q: p.at[rendered].set(q), pixels, pixels_next)
        sim = state.pipeline_state
        kept.append((state.obs, action, state.reward, sim.detected, alive, sim.pose, sim.ped_s, sim.box_on,
                     gap(sim), true_box.copy(), last_box.copy(), last_score.copy(), run_now, active.copy(), target,
                     others_box.copy(), views, None if last_boxes is None else last_boxes.copy(),
                     last_on.copy() if boxes else None, sim.unassociated if boxes else None))
        t6 = time.perf_counter()
        if on_step is not None:
            crowd = None if sim.crowd is None else np.asarray(sim.crowd.xy)
            on_step(t, sae_np, true_box, last_box, np.asarray(sim.pose), np.asarray(sim.ped_xy), alive,
                    People(others_box, crowd, np.asarray(state.obs[:, 2]), np.asarray(sim.box_on)))
        t7 = time.perf_counter()
        for name, dt in zip(STAGES, (t2 - t1, t3 - t2, t4 - t3, t5 - t4, t7 - t6, (t1 - t0) + (t6 - t5))):
            seconds[name] += dt
        if progress and (t + 1) % 50 == 0:
            elapsed = time.perf_counter() - t_start
            print(f"\r  step {t + 1:5d}  {int(alive.sum()):3d} of {size} running  {elapsed:6.1f} s  "
                  f"({1e3 * elapsed / (t + 1):5.1f} ms per step of the batch)", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    cols = [jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *[r[i] for r in kept])
            for i in range(len(kept[0]))]
    obs, action, reward, detected, alive, pose, ped_s, box_on, gaps, true_box, det_box, det_score, called, active, \
        target, others_box, views, given_boxes, given_on, unassociated = cols
    sim = state.pipeline_state
    episodes = Episodes(obs, action, reward, detected, alive, pose, ped_s, box_on, gaps, start_obs, start_pose,
                        start_ped_s, np.asarray(sim.cause), np.asarray(sim.steps))
    record = Record(true_box, det_box, det_score, called, active, target, others_box, views, given_boxes, given_on,
                    unassociated)
    return Run(episodes, record, seconds, compile_s, calls, batches)


def take(episodes: Episodes, record: Record, rows: slice) -> tuple[Episodes, Record]:
    """The episodes `rows` of a batch (one controller's)."""
    return episodes.select(rows), jax.tree.map(lambda x: x[:, rows], record)
