"""The one event-camera pipeline: where robot and person are at any instant -> SAE frames.

A caller describes the motion as a pytree `motion` and a function `scene_at(motion, t)` that
gives the robot's pose (3,) and the person (`Person`) at `t` seconds after the motion's origin
(t < 0 reaches before it). `make_camera` renders that scene at the sub-frame times of the read
windows, turns the renders into events (`dvs`) and reads each window's SAE (paper Eq. 1). The data
set's clips, the distillation's sequences, the events demo and the closed loop are motion
adapters of it: they differ only in `scene_at` and in when their windows end.

Timing: windows are `WINDOW_US` (10 ms) long, rendered at `subframes` sub-frames each; the
`reads` windows that are read end `end` s after the motion's origin, back to back. Two ways to
give the pixels their past (`history`):
- "shortcut": the pixels power on `warmup` windows before the first read window and see only
  those windows and the read ones (`python -m eval.history` measures how far 2 warm-up windows
  are from the full simulation). The detector's training frames, the noise model's records and
  the closed loop's default are made this way.
- "full": the pixels run on from call to call (`power_on` once, then carry `Pixels`); each call
  simulates its `warmup` windows and its read ones, so that back-to-back calls cover all time.

The stages stay apart (`Camera`: frames, events, shot, power_on), so that a caller can time them
or batch them; each is written for one motion, and `batched` vmaps and jits them in one place.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.eventcam import dvs, render, sae

WINDOW_US = sae.WINDOW_US  # us, one SAE window (paper Sec. 4.4)
SUBFRAMES = 4  # rendered sub-frames per window: with a 1 ms refractory period every event is kept
WARMUP = 2  # windows the pixels see before the first read one, in the shortcut
HISTORIES = ("shortcut", "full")
WINDOWS = ("time", "count")


class Scene(NamedTuple):
    """What the camera can see besides the person, and how it all looks."""

    segments: jnp.ndarray  # (S, 4) walls and box edges, m
    circles: jnp.ndarray  # (C, 3) pillars: x, y, radius [m]; at least one (pad far away)
    view: render.View
    look: render.Look
    others_look: render.Look | None = None  # a crowd's looks, (N,) arrays; None: render.crowd_looks


class Person(NamedTuple):
    """The person at one instant; with a crowd, everyone: a leading axis (1 + N,), the followed
    person first, then the others (drawn with `Scene.others_look`, by default `render.crowd_looks`)."""

    xy: jnp.ndarray  # (2,) m, world frame
    heading: jnp.ndarray  # () rad, walking direction
    gait_phase: jnp.ndarray  # () rad


SceneAt = Callable[[Any, jax.Array], tuple[jax.Array, Person]]  # (motion, t [s]) -> robot pose (3,), person


def scene_of(world, view: render.View = render.View(), look: render.Look = render.Look()) -> Scene:
    """The `Scene` of a compiled world's walls and pillars (a map without pillars gets one far away)."""
    segments = jnp.asarray(world.segments, jnp.float32)
    circles = jnp.asarray(world.circles, jnp.float32)
    if circles.shape[0] == 0:
        circles = jnp.array([[1e4, 1e4, 1e-3]], jnp.float32)
    return Scene(segments, circles, view, look)


class Shot(NamedTuple):
    """What the camera made of its read windows (R of them, in time order)."""

    sae: jnp.ndarray  # (R, 2, H, W) SAE of each read window (a count window: its latest `count` events)
    box: jnp.ndarray  # (R, 4) the renderer's tight box of the person at each window's end; -1 if unseen
    active: jnp.ndarray  # (R,) pixels with an event in the window (the adaptive trigger's measure)
    others_box: jnp.ndarray  # (R, N, 4) the others' boxes, as `box` (N = 0 without a crowd)


class Camera(NamedTuple):
    """The stages, each for one motion (`batched` vmaps them)."""

    frames: Callable  # (motion) -> (intensity (N, H, W), boxes: (N, 4) and the others' (N, P, 4)) at `times`
    events: Callable  # (Pixels or None, intensity, key) -> (Pixels, Dense of each read window, stacked (R, ...))
    shot: Callable  # (Dense (R, ...), boxes) -> Shot
    power_on: Callable  # (motion, key) -> Pixels, a fresh sensor just before `times` ("full")
    times: np.ndarray  # (N,) s after the motion's origin of the renders (shortcut: the power-on one first)
    ends: np.ndarray  # (R,) s after the motion's origin where the read windows end
    history: str


def count_window(dense: dvs.Dense, count: int, steps: int = 32) -> jnp.ndarray:
    """(2, H, W) SAE of the latest `count` events of `dense` (every event kept), as
    `sae.fixed_count` makes it from a sorted list: each pixel's latest event after the window's
    start, scaled from the start to the last event. Instead of a sort: events per sub-frame
    interval find the interval where the window starts, and `steps` thresholds inside it place
    the start to 1/steps of an interval."""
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


def make_camera(params, scene: Scene, scene_at: SceneAt, end: float, *, reads: int = 1, history: str = "shortcut",
                warmup: int = WARMUP, subframes: int = SUBFRAMES, preset: dvs.DVSParams = dvs.PRESETS["clean"],
                window: str = "time", count: int = 2_500, every_event: bool = False) -> Camera:
    """The camera's stages for the env's `params` (intrinsics and mount) and `scene`.

    Args:
      scene_at: (motion, t [s]) -> (robot pose (3,), `Person`): the motion adapter.
      end: s after the motion's origin where the last read window ends.
      reads: read windows per call, back to back.
      history: "shortcut" (a fresh sensor each call) or "full" (`Pixels` carried between calls).
      warmup: windows simulated before the read ones in each call: after power-on in the
        shortcut; in "full", the rest of the call's span (9 for 10 Hz steps that read 1 window).
      subframes: renders per window.
      window: "time" (each read window's SAE) or "count" (the latest `count` events over every
        simulated window, reads = 1): a count window may reach back over the warm-up.
      every_event: also keep every event of the read windows in their `Dense` (to list or count
        them; a count window keeps them anyway).
    """
    if history not in HISTORIES:
        raise ValueError(f"history: expected one of {', '.join(HISTORIES)}, got {history!r}")
    if window not in WINDOWS:
        raise ValueError(f"window: expected one of {', '.join(WINDOWS)}, got {window!r}")
    if window == "count" and reads != 1:
        raise ValueError(f"reads: a count window reads one window, got {reads}")
    for name, value, least in (("reads", reads, 1), ("warmup", warmup, 0), ("subframes", subframes, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name}: expected an integer >= {least}, got {value!r}")
    window_s, sub = WINDOW_US * 1e-6, WINDOW_US * 1e-6 / subframes
    shortcut, counting = history == "shortcut", window == "count"
    windows = warmup + reads  # simulated per call
    first = 0 if shortcut else 1  # the shortcut renders its power-on frame first
    times = end - windows * window_s + sub * np.arange(first, windows * subframes + 1)
    ends = end - window_s * np.arange(reads - 1, -1, -1)
    t_us = WINDOW_US / subframes * jnp.arange(1, windows * subframes + 1, dtype=jnp.float32)  # after power-on
    last_frames = first + subframes * np.arange(windows - reads + 1, windows + 1) - 1  # each read window's last render

    def draw(motion, t):
        pose, person = scene_at(motion, t)
        others = None
        if person.xy.ndim == 2:  # everyone: the followed person first
            looks = render.crowd_looks(person.xy.shape[0] - 1) if scene.others_look is None else scene.others_look
            others = jax.vmap(render.figure)(person.xy[1:], person.heading[1:], person.gait_phase[1:], looks)
            person = jax.tree.map(lambda a: a[0], person)
        figure = render.figure(person.xy, person.heading, person.gait_phase, scene.look)
        return render.render(params, scene.view, scene.segments, scene.circles, pose, figure, others)

    def frames(motion):
        rendered = jax.vmap(lambda t: draw(motion, t))(jnp.asarray(times, jnp.float32))
        return rendered.intensity, (rendered.box, rendered.others_box)

    def events(pixels, intensity, key):
        if shortcut:
            key_on, key = jax.random.split(key)
            pixels = dvs.power_on(preset, key_on, intensity[0], 0.0)
            intensity = intensity[1:]
        else:  # times restart at 0 each call: float32 microseconds stay exact over any episode
            pixels = pixels.replace(t=jnp.zeros_like(pixels.t), last_event=pixels.last_event - pixels.t)
        if counting:  # every event of every simulated window, as one
            pixels, dense = dvs.simulate(preset, pixels, intensity, t_us, key, True)
            return pixels, jax.tree.map(lambda x: x[None], dense)
        per = intensity.reshape(windows, subframes, *intensity.shape[1:])
        per_t = t_us.reshape(windows, subframes)
        keys = jax.random.split(key, windows)

        def run(every: bool):
            return lambda p, xs: dvs.simulate(preset, p, xs[0], xs[1], xs[2], every)

        warm = windows - reads  # these only move the pixels on
        pixels, _ = jax.lax.scan(lambda p, xs: (run(False)(p, xs)[0], None), pixels,
                                 (per[:warm], per_t[:warm], keys[:warm]))
        return jax.lax.scan(run(every_event), pixels, (per[warm:], per_t[warm:], keys[warm:]))

    def shot(dense, boxes):
        def one(d):
            span = windows * WINDOW_US if counting else WINDOW_US  # us that `d` covers
            t_read = d.t0 + span - WINDOW_US  # the window's start
            image = count_window(d, count) if counting else dvs.sae_of(d, t_read, float(WINDOW_US))
            recent = lambda latest: (latest >= 0) & (latest + d.t0 > t_read)  # noqa: E731
            return image, jnp.sum(recent(d.last_on) | recent(d.last_off))

        image, active = jax.vmap(one)(dense)
        box, others_box = (b[jnp.asarray(last_frames)] for b in boxes)
        return Shot(image, box, active, others_box)

    def power_on(motion, key):
        return dvs.power_on(preset, key, draw(motion, times[0] - sub).intensity, 0.0)

    return Camera(frames, events, shot, power_on, times, ends, history)


_FULL_OPTIMISATION = {"xla_backend_optimization_level": 3}  # XLA's default


def one_after_another(f):
    """`f` of one episode over a leading batch axis of its arguments, one episode after the other
    (`lax.map`; a batch of one is vmapped, with no loop around it)."""
    def each(*args):
        if jax.tree.leaves(args)[0].shape[0] == 1:
            return jax.vmap(f)(*args)
        return jax.lax.map(lambda xs: f(*xs), args)

    return each


def batched(camera: Camera) -> Camera:
    """The stages over a leading batch axis of motions (pixels, keys), jitted; rendering and events
    at XLA's default backend optimisation (3) even where the process asks for less (the test
    suite's level 0): their runs, not their compiles, are what costs. Rendering and the power-on
    are vmapped; the events run one episode after the other (`lax.map`): a batch's pixel arrays
    outgrow the cache, and one episode's do not (the same events bit for bit, 2.2-2.8x faster per
    episode at 16: docs/eventcam.md)."""
    frames, power_on = (jax.jit(jax.vmap(f), compiler_options=_FULL_OPTIMISATION)
                        for f in (camera.frames, camera.power_on))
    events = jax.jit(one_after_another(camera.events), compiler_options=_FULL_OPTIMISATION)
    shot = jax.jit(jax.vmap(camera.shot))
    return camera._replace(frames=frames, events=events, shot=shot, power_on=power_on)
