"""The event camera in the closed loop: the SAE frame the detector sees at each control step.

The robot moves at constant (v, w) within a control step and the pedestrian walks the path at
constant speed, so the scene at any instant of a step is a pure function of the step's start
(pose, previous and new velocity, arc length). The window that the detector reads ends `latency`
before the control instant (the box arrives that much later, as the noise model assumes).

Two ways to make its events (`history`):
- "shortcut" (the default): the pixels power on `dataset.WARMUP` windows (20 ms) before the
  read window and see only those 30 ms: 13 renders per step (`python -m eval.history` measures
  how far it is from the full simulation, and with how much warm-up). The detector's training frames and
  the noise model's records were made this way.
- "full": the pixels run without a break through every 10 ms window of every step (40 renders
  per step), their state carried from step to step.

`make_camera(params, scene, ...)` returns jitted stages (render, events, SAE), kept apart so that
`python -m eval` can say where the time goes; each takes a batch of episodes.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from detector import dataset, dvs, render
from jaxnav import pedestrian, robot
from jaxnav.scenario import build_world

WINDOW_S = dataset.WINDOW_US * 1e-6
SUBFRAMES = dataset.SUBFRAMES
HISTORIES = ("shortcut", "full")
WINDOWS = ("time", "count", "adaptive")


class Scene(NamedTuple):
    segments: jnp.ndarray  # (S, 4) walls, m
    circles: jnp.ndarray  # (C, 3) obstacles, m
    view: render.View
    look: render.Look


def scene_of(scenario) -> Scene:
    """The whole map of `scenario` (no culling: the camera sees the far walls too)."""
    world = build_world(scenario, sensor_radius=1e3)
    segments = jnp.asarray(world.segments, jnp.float32)
    circles = jnp.asarray(world.circles, jnp.float32)
    if circles.shape[0] == 0:
        circles = jnp.array([[1e4, 1e4, 1e-3]], jnp.float32)
    return Scene(segments, circles, render.View(), render.Look())


class Step(NamedTuple):
    """One episode's motion over a control step (batched: a leading axis)."""

    pose: jnp.ndarray  # (3,) at the step's start t_k
    vel_before: jnp.ndarray  # (2,) the velocity that brought the robot to `pose`
    vel: jnp.ndarray  # (2,) the velocity of this step
    ped_s: jnp.ndarray  # () the pedestrian's arc length at t_k


class Shot(NamedTuple):
    """What the camera made for one step (batched)."""

    sae: jnp.ndarray  # (2, H, W) the SAE of the read window (time window, or count window)
    box: jnp.ndarray  # (4,) the renderer's tight box of the person at the window's end; -1 if unseen
    active: jnp.ndarray  # () pixels with an event in the read window (the adaptive trigger's measure)


def count_window(dense, count: int, steps: int = 32) -> jnp.ndarray:
    """(2, H, W) SAE of the latest `count` events of `dense` (every event kept), as
    `detector.sae.fixed_count` makes it from a sorted list: each pixel's latest event after the
    window's start, scaled from the start to the last event. Instead of a sort: events per
    sub-frame interval find the interval where the window starts, and `steps` thresholds inside
    it place the start to 1/steps of an interval."""
    valid = dense.dt >= 0  # (S, K + 1, H, W)
    per = jnp.sum(valid, axis=(1, 2, 3))
    later = jnp.cumsum(per[::-1])[::-1]  # events in interval s or after it
    s = jnp.clip(jnp.sum(later > count) - 1, 0, per.shape[0] - 1)  # the interval holding the start
    after = later[s] - per[s]  # events after interval s
    slab = dense.dt[s]
    lo = jnp.max(jnp.where(jnp.arange(per.shape[0]) < s, jnp.max(dense.dt, axis=(1, 2, 3)), 0.0))
    hi = jnp.max(slab)
    candidates = lo + (hi - lo) * jnp.arange(steps + 1) / steps
    inside = jnp.sum(slab[None] > candidates[:, None, None, None], axis=(1, 2, 3))
    start = jnp.where(later[0] <= count, 0.0, candidates[jnp.argmax(after + inside <= count)])
    last = jnp.max(dense.dt)

    def channel(latest):
        return jnp.where((latest >= start) & (latest >= 0), 255.0 * (latest - start) / jnp.maximum(last - start, 1.0), 0.0)

    return jnp.stack([channel(dense.last_off), channel(dense.last_on)])


class Camera(NamedTuple):
    frames: Callable  # (Step batch) -> (intensity (B, N, H, W), boxes (B, N, 4))
    events: Callable  # (Pixels batch or None, intensity, keys (B,)) -> (Pixels, Dense)
    shot: Callable  # (Dense, boxes) -> Shot
    power_on: Callable  # (Step batch, keys (B,)) -> Pixels ("full")
    history: str


def _scene_at(params, world, step: Step, t):
    """Robot pose and pedestrian figure at `t` s after the step's start (t < 0: the previous step)."""
    pose = robot.integrate(step.pose, jnp.where(t < 0, step.vel_before, step.vel), t)
    ped = pedestrian.locate(world, step.ped_s + params.ped_speed * t, params.ped_speed, params.ped_stride)
    return pose, ped


def make_camera(params, world, scene: Scene, preset: str = "clean", history: str = "shortcut",
                window: str = "time", count: int = 2_500, latency_s: float = 0.0, warmup: int = dataset.WARMUP):
    """The jitted, batched stages of the camera (a `Camera`) for `params` (the env's) and `world`
    (its `World`): the renders of each step (N = 13 or 40 per step), the DVS over them (pixels
    carried between steps in "full"), the read window's SAE with the true box and the activity,
    and a fresh sensor at an episode's start ("full"). `warmup`: windows the pixels see before the
    read one in "shortcut" (the data set's 2)."""
    if history not in HISTORIES:
        raise ValueError(f"history: expected one of {', '.join(HISTORIES)}, got {history!r}")
    if window not in WINDOWS:
        raise ValueError(f"window: expected one of {', '.join(WINDOWS)}, got {window!r}")
    dvs_params = dvs.PRESETS[preset]
    end = params.dt - latency_s  # the read window's end, s after the step's start
    sub = WINDOW_S / SUBFRAMES
    if history == "shortcut":
        windows = warmup + 1
        times = end - windows * WINDOW_S + sub * np.arange(0, windows * SUBFRAMES + 1)  # power-on frame first
    else:
        windows = int(round(params.dt / WINDOW_S))
        times = end - params.dt + sub * np.arange(1, windows * SUBFRAMES + 1)
    times = jnp.asarray(times, jnp.float32)
    every_event = window == "count"

    def frames_one(step: Step):
        def one(t):
            pose, ped = _scene_at(params, world, step, t)
            fig = render.figure(ped.xy, ped.heading, ped.gait_phase, scene.look)
            frame = render.render(params, scene.view, scene.segments, scene.circles, pose, fig)
            return frame.intensity, frame.box

        return jax.vmap(one)(times)

    def events_one(pixels, intensity, key):
        if history == "shortcut":
            key_on, key = jax.random.split(key)
            pixels = dvs.power_on(dvs_params, key_on, intensity[0], 0.0)
            intensity = intensity[1:]
        else:  # times restart at 0 each step: float32 microseconds stay exact over any episode
            pixels = pixels.replace(t=jnp.zeros_like(pixels.t), last_event=pixels.last_event - pixels.t)
        t_us = sub * 1e6 * jnp.arange(1, windows * SUBFRAMES + 1, dtype=jnp.float32)
        if every_event:  # a count window may reach back over every simulated window
            return dvs.simulate(dvs_params, pixels, intensity, t_us, key, True)
        per = intensity.reshape(windows, SUBFRAMES, *intensity.shape[1:])
        t_us = t_us.reshape(windows, SUBFRAMES)
        keys = jax.random.split(key, windows)
        # Every window but the read one only moves the pixels on; the read one keeps its events.
        pixels, _ = jax.lax.scan(lambda p, xs: (dvs.simulate(dvs_params, p, xs[0], xs[1], xs[2], False)[0], None),
                                 pixels, (per[:-1], t_us[:-1], keys[:-1]))
        return dvs.simulate(dvs_params, pixels, per[-1], t_us[-1], keys[-1], False)

    def shot_one(dense, boxes):
        span = (windows if every_event else 1) * dataset.WINDOW_US  # us that `dense` covers
        t_read = dense.t0 + span - dataset.WINDOW_US  # the read window's start
        if every_event:
            image = count_window(dense, count)
        else:
            image = dvs.sae_of(dense, t_read, float(dataset.WINDOW_US))
        recent = lambda latest: (latest >= 0) & (latest + dense.t0 > t_read)  # noqa: E731
        active = jnp.sum(recent(dense.last_on) | recent(dense.last_off))
        return Shot(image, boxes[-1], active)

    def power_on_one(step: Step, key):
        pose, ped = _scene_at(params, world, step, times[0] - sub)
        fig = render.figure(ped.xy, ped.heading, ped.gait_phase, scene.look)
        frame = render.render(params, scene.view, scene.segments, scene.circles, pose, fig)
        return dvs.power_on(dvs_params, key, frame.intensity, 0.0)

    return Camera(jax.jit(jax.vmap(frames_one)), jax.jit(jax.vmap(events_one)), jax.jit(jax.vmap(shot_one)),
                  jax.jit(jax.vmap(power_on_one)), history)
