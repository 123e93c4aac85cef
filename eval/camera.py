"""The event camera in the closed loop: the motion adapter of `jaxnav.eventcam` for 10 Hz steps.

The robot moves at constant (v, w) within a control step and the pedestrian walks the path at
the step's speed (the env's walk: constant, or varied from step to step), so the scene at any instant of a step is a pure function of the step's start
(pose, previous and new velocity, arc length, walking speed). The window that the detector reads ends `latency`
before the control instant (the box arrives that much later, as the noise model assumes).

`history="shortcut"` (the default) powers the pixels on 2 windows before the read one (13 renders
per step); `"full"` runs them without a break through every 10 ms window of every step (40 renders
per step), their state carried from step to step (`jaxnav.eventcam.camera` says more, and
`python -m eval.history` measures the difference).

`make_camera(params, world, scene, ...)` returns the camera's jitted stages (render, events, SAE),
kept apart so that `python -m eval` can say where the time goes; each takes a batch of episodes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxnav import eventcam, pedestrian, robot
from jaxnav.eventcam import dvs
from jaxnav.world import build_world

HISTORIES = eventcam.HISTORIES
WINDOWS = ("time", "count", "adaptive")


def scene_of(scenario) -> eventcam.Scene:
    """The whole map of `scenario` (no culling: the camera sees the far walls too)."""
    return eventcam.scene_of(build_world(scenario, sensor_radius=1e3))


class Step(NamedTuple):
    """One episode's motion over a control step (batched: a leading axis)."""

    pose: jnp.ndarray  # (3,) at the step's start t_k
    vel_before: jnp.ndarray  # (2,) the velocity that brought the robot to `pose`
    vel: jnp.ndarray  # (2,) the velocity of this step
    ped_s: jnp.ndarray  # () the pedestrian's arc length at t_k
    ped_v: jnp.ndarray  # () m/s, the pedestrian's speed over this step (and the step before)
    crowd: Any = None  # jaxnav.crowd.Crowd at the step's start, or None: nobody else


def step_scene(params, world) -> eventcam.SceneAt:
    """Robot pose and people at `t` s after a `Step`'s start (t < 0: the previous step). The others
    keep the velocity of their last step through the step (their next one is not known yet:
    0.1 s of it)."""
    def at(step: Step, t):
        pose = robot.integrate(step.pose, jnp.where(t < 0, step.vel_before, step.vel), t)
        ped = pedestrian.locate(world, step.ped_s + step.ped_v * t, step.ped_v, params.person.ped_stride)
        person = eventcam.Person(ped.xy, ped.heading, ped.gait_phase)
        if step.crowd is None:
            return pose, person
        c = step.crowd
        speed = jnp.sqrt(jnp.sum(c.velocity**2, -1))
        others = eventcam.Person(c.xy + c.velocity * t, jnp.arctan2(c.velocity[:, 1], c.velocity[:, 0]),
                                 c.gait_phase + 2 * jnp.pi * speed * t / params.person.ped_stride)
        return pose, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), person, others)

    return at


def make_camera(params, world, scene: eventcam.Scene, preset: str = "clean", history: str = "shortcut",
                window: str = "time", count: int = 2_500, latency_s: float = 0.0,
                warmup: int = eventcam.WARMUP) -> eventcam.Camera:
    """The batched stages (an `eventcam.Camera` whose shot has no read-window axis) for `params`
    (the env's) and `world` (its `World`). `window`: "adaptive" reads like "time" (the loop decides
    when to call the detector). `warmup`: windows the pixels see before the read one in the
    shortcut (the data set's 2)."""
    if window not in WINDOWS:
        raise ValueError(f"window: expected one of {', '.join(WINDOWS)}, got {window!r}")
    per_step = int(round(params.robot.dt / (eventcam.WINDOW_US * 1e-6)))
    camera = eventcam.batched(eventcam.make_camera(
        params, scene, step_scene(params, world), params.robot.dt - latency_s, history=history,
        warmup=per_step - 1 if history == "full" else warmup, preset=dvs.PRESETS[preset],
        window="count" if window == "count" else "time", count=count))
    shot = jax.jit(lambda dense, boxes: jax.tree.map(lambda x: x[:, 0], camera.shot(dense, boxes)))
    return camera._replace(shot=shot)
