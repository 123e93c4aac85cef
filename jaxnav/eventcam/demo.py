"""The events demo: the event camera along an episode of the env, as event lists and SAE frames.

`python -m jaxnav.eventcam` drives the PD expert through a few seconds of a scenario, records the
robot's pose and the pedestrian's arc length per control step (`drive`), and runs the camera
along that drive with the pixels carried from window to window (`record`: the full history, one
10 ms window per call, every event listed). The drive between control steps is interpolated
linearly (`drive_scene`).
"""

from __future__ import annotations

import pathlib
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import eventcam, extras, pedestrian
from jaxnav.eventcam import dvs, render, sae
from jaxnav.policies import make_pd_policy
from jaxnav.rollout import episodes

WINDOW_S = eventcam.WINDOW_US * 1e-6


class Drive(NamedTuple):
    """One episode, per control step, and the instant a call of the camera starts at."""

    pose: jnp.ndarray  # (T + 1, 3) x [m], y [m], theta [rad]
    ped_s: jnp.ndarray  # (T + 1,) m
    t0: jnp.ndarray  # () s, the motion's origin for the camera


def drive(env, policy, key: jax.Array, num_steps: int) -> Drive:
    """Runs `policy` (obs, key) -> action for `num_steps` steps of one episode
    (`jaxnav.rollout.episodes`; if it ends early, the last state is held)."""
    run = episodes(env, policy, key, 1, num_steps)
    pose = np.concatenate([np.asarray(run.start_pose), np.asarray(run.pose[:, 0])])
    ped_s = np.concatenate([np.asarray(run.start_ped_s), np.asarray(run.ped_s[:, 0])])
    return Drive(jnp.asarray(pose, jnp.float32), jnp.asarray(ped_s, jnp.float32), jnp.zeros((), jnp.float32))


def drive_scene(params) -> eventcam.SceneAt:
    """Robot pose and person `t` s after a `Drive`'s t0, linearly interpolated between its steps."""
    def at(d: Drive, t):
        last = d.ped_s.shape[0] - 1
        f = jnp.clip((d.t0 + t) / params.robot.dt, 0.0, last)
        i = jnp.minimum(jnp.floor(f).astype(jnp.int32), last - 1)
        a = f - i
        p0, p1 = d.pose[i], d.pose[i + 1]
        turn = (p1[2] - p0[2] + jnp.pi) % (2 * jnp.pi) - jnp.pi
        pose = jnp.concatenate([p0[:2] * (1 - a) + p1[:2] * a, (p0[2] + a * turn)[None]])
        ped = pedestrian.locate(params.world, d.ped_s[i] * (1 - a) + d.ped_s[i + 1] * a, params.person.ped_speed,
                                params.person.ped_stride)
        return pose, eventcam.Person(ped.xy, ped.heading, ped.gait_phase)

    return at


def make_window_camera(env, preset: dvs.DVSParams, subframes: int, every_event: bool) -> eventcam.Camera:
    """One 10 ms window per call, the pixels carried between calls, along a `Drive` of `env`."""
    return eventcam.make_camera(env.params, eventcam.scene_of(env.params.world), drive_scene(env.params), WINDOW_S,
                                history="full", warmup=0, subframes=subframes, preset=preset, every_event=every_event)


def record(env, run: Drive, key: jax.Array, num_windows: int, preset: dvs.DVSParams = dvs.PRESETS["clean"],
           subframes: int = eventcam.SUBFRAMES, event_capacity: int = 1 << 14, log=None):
    """SAE frames (F, 2, H, W), boxes (F, 4), the events (N, 4: t [us], x, y, p) of `num_windows`
    windows along `run`, and how many events were made but not listed.

    At most `event_capacity` events per window are listed; and with sub-frames further apart than
    `max_per_interval` refractory periods a pixel can fire more events per interval than it keeps
    (`dvs.slots_needed`). The SAE sees every pixel's latest event either way. `log` (default:
    stderr) is told once per run when any were dropped.
    """
    if subframes < 1:
        raise ValueError(f"subframes: expected a positive integer, got {subframes}")
    camera = make_window_camera(env, preset, subframes, every_event=True)

    @jax.jit
    def window(pixels, t0, key):
        motion = run._replace(t0=t0)
        intensity, boxes = camera.frames(motion)
        pixels, dense = camera.events(pixels, intensity, key)
        shot = camera.shot(dense, boxes)
        one = jax.tree.map(lambda x: x[0], dense)
        return pixels, shot.sae[0], shot.box[0], dvs.events_of(one, event_capacity), one.dropped

    key_on, key = jax.random.split(key)
    pixels = jax.jit(camera.power_on)(run, key_on)
    frames, boxes, events = [], [], []
    over_capacity = over_slots = 0
    for w in range(num_windows):  # host loop: gathers each window's outputs
        key, key_w = jax.random.split(key)
        pixels, image, box, (listed, count), slots_dropped = window(pixels, jnp.float32(w * WINDOW_S), key_w)
        n = int(listed.valid.sum())
        over_capacity += int(count) - n
        over_slots += int(slots_dropped)
        t = np.asarray(listed.t[:n]).astype(np.int64) + w * eventcam.WINDOW_US  # the call's times start at 0
        events.append(np.stack([t] + [np.asarray(a[:n]) for a in (listed.x, listed.y, listed.p)], 1))
        frames.append(np.asarray(image))
        boxes.append(np.asarray(box))
    log = log or (lambda line: print(line, file=sys.stderr))
    sub = eventcam.WINDOW_US / subframes
    if over_slots:
        log(f"warning: {over_slots} events dropped: {subframes} sub-frames per window leave "
            f"{sub:g} us between sub-frames, where a pixel can fire "
            f"{dvs.slots_needed(preset, sub)} events but keeps {preset.max_per_interval}; "
            f"use more sub-frames (4 keep all)")
    if over_capacity:
        log(f"warning: {over_capacity} events made but not listed (more than event_capacity "
            f"{event_capacity} in a window)")
    dropped = {"slots": over_slots, "capacity": over_capacity}
    return np.stack(frames), np.stack(boxes), np.concatenate(events).astype(np.int64), dropped


def composite_png(image: np.ndarray, box=None) -> np.ndarray:
    """An 8-bit BGR picture of an SAE (2, H, W): the composite, and the box in red if given."""
    cv2 = extras.load("cv2", __name__)
    gray = np.asarray(sae.composite(image)).round().clip(0, 255).astype(np.uint8)
    picture = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if box is not None and box[0] >= 0:
        u0, v0, u1, v1 = (int(round(float(c))) for c in box)
        cv2.rectangle(picture, (u0, v0), (max(u1 - 1, u0), max(v1 - 1, v0)), (0, 0, 255), 1)
    return picture


def write_frames(out: pathlib.Path, images, boxes, fps: float, prefix: str = "sae") -> pathlib.Path:
    """PNGs `prefix_00000.png` ... and `prefix.mp4` of SAE frames; returns the video's path."""
    cv2 = extras.load("cv2", __name__)
    out.mkdir(parents=True, exist_ok=True)
    height, width = images[0].shape[1:]
    video = out / f"{prefix}.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for i, (image, box) in enumerate(zip(images, boxes)):
        picture = composite_png(image, box)
        cv2.imwrite(str(out / f"{prefix}_{i:05d}.png"), picture)
        writer.write(picture)
    writer.release()
    return video


def bench(env, batch: int = 16, repeats: int = 20, rounds: int = 5, log=print) -> dict:
    """ms per window: rendering its sub-frames, events plus SAE from them, both; at batch 1 and
    `batch`, as the loop runs a batch (`eventcam.batched`: rendering vmapped, events one episode
    after the other, `eventcam.one_after_another`).

    Each stage runs a round of `repeats` calls untimed first: the first calls after a compile run
    up to twice as slow as the rest (its buffers are new), and the loop (eval) makes thousands.
    Then each stage's `rounds` rounds of `repeats` calls are timed in turn, and the median round
    is reported."""
    camera = make_window_camera(env, dvs.PRESETS["clean"], eventcam.SUBFRAMES, every_event=False)
    run = drive(env, make_pd_policy(env.params), jax.random.key(0), 20)._replace(t0=jnp.float32(0.5))
    w, h = render.image_size(env.params)
    render_b = jax.jit(jax.vmap(lambda m: camera.frames(m)[0]))
    events_b = jax.jit(eventcam.one_after_another(lambda px, img, k, bx: camera.shot(camera.events(px, img, k)[1], bx).sae))
    results = {}
    for b in (1, batch):
        motions = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + x.shape), run)
        boxes = (jnp.full((b, eventcam.SUBFRAMES, 4), -1.0), jnp.zeros((b, eventcam.SUBFRAMES, 0, 4)))  # nobody else
        pixels = jax.vmap(lambda k: dvs.power_on(dvs.PRESETS["clean"], k, jnp.full((h, w), 0.5), 0.0))(
            jax.random.split(jax.random.key(1), b))
        keys = jax.random.split(jax.random.key(2), b)
        images = jax.block_until_ready(render_b(motions))
        stages = {"render_ms": lambda: render_b(motions), "events_sae_ms": lambda: events_b(pixels, images, keys, boxes)}

        def one_round(call) -> float:
            t = time.perf_counter()
            for _ in range(repeats):
                out = call()
            jax.block_until_ready(out)
            return time.perf_counter() - t

        for call in stages.values():
            one_round(call)  # the warm-up round
        times = {name: [] for name in stages}
        for _ in range(rounds):
            for name, call in stages.items():
                times[name].append(one_round(call))
        per = {name: float(np.median(t)) / repeats / b * 1e3 for name, t in times.items()}
        results[b] = {**per, "total_ms": per["render_ms"] + per["events_sae_ms"]}
        log(f"batch {b:3d}: per 10 ms window ({eventcam.SUBFRAMES} sub-frames, {w} x {h}): render "
            f"{results[b]['render_ms']:.2f} ms, events + SAE {results[b]['events_sae_ms']:.2f} ms, "
            f"total {results[b]['total_ms']:.2f} ms (the median of {rounds} rounds of {repeats})")
    return results
