"""The detector's synthetic data set: `python -m detector.dataset --out DIR --images N`.

Each clip draws, from its own seed: a scene (the paper map, or a procedural room with boxes and
pillars, its wall and floor shades and contrast), a person (height 1.5-1.95 m, build, clothing
shades, gait speed 0-1.5 m/s with standing still included, walking direction), where the person
stands relative to the robot (0.8-6 m, bearings across the field of view and past its edges;
one clip in ten with nobody in view), the robot's motion (still, driving up to 1 m/s, turning up
to 0.5 rad/s) and the DVS preset (`clean` or `noisy`). The clip is rendered,
turned into events and SAE frames (`jaxnav.eventcam`, paper Eq. 1, 10 ms windows); after
`WARMUP` windows each of the next `frames_per_clip` windows is a frame.

A frame's label is the renderer's tight box of the person wherever at least half the body's
width is in the image and unoccluded; otherwise the frame has no label (nothing to find). With
`--crowd K` each clip also has 1 to K others in view (each its own look, place, direction and
walking speed), and every one of them that is at least half in view and unoccluded is labelled too
(the manifest's `others`).

Layout (ultralytics'): `images/{train,val,test}/NAME.png` (the 8-bit SAE composite, 0.5 ON +
0.5 OFF), `labels/{split}/NAME.txt` (`0 cx cy w h`, normalised; empty: no person),
`data.yaml` for upstream's trainer, and `manifest.json` with every frame's clip seed, split and
conditions (distance, bearing, speeds, preset, events in the box). Splits are by clip, so no
test frame shares a clip with a training frame.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time
import zlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import eventcam, extras, flags, robot
from jaxnav.detection import GaussianDetector
from jaxnav.env import MAX_CROWD, make_env
from jaxnav.eventcam import dvs, render, sae
from jaxnav.flags import integer, require
from jaxnav.scenario import paper_scenario
from jaxnav.world import build_world

WINDOW_US, SUBFRAMES, WARMUP = eventcam.WINDOW_US, eventcam.SUBFRAMES, eventcam.WARMUP
MAX_SEGMENTS, MAX_CIRCLES = 64, 8  # scenes are padded to these, so one compiled clip serves all
SPLITS = {"train": 0.8, "val": 0.1, "test": 0.1}
_FAR = 1e4  # m, where padding segments and circles sit


class Clip(NamedTuple):
    """A clip's conditions (one draw); arrays are what the jitted renderer takes."""

    segments: np.ndarray  # (MAX_SEGMENTS, 4) m
    circles: np.ndarray  # (MAX_CIRCLES, 3) m
    view: render.View
    look: render.Look
    pose: np.ndarray  # (3,) robot x, y, theta at the clip's start
    robot_vel: np.ndarray  # (2,) v [m/s], w [rad/s]
    person_xy: np.ndarray  # (2,) m at the clip's start
    person_heading: float  # rad, walking direction
    person_speed: float  # m/s
    preset: str
    conditions: dict  # what the manifest records
    others: tuple | None = None  # a crowd clip's others: xy (K, 2) m, heading (K,) rad, speed (K,) m/s, Look of (K,)


def split_of(seed: int) -> str:
    """A clip's split, from its seed alone (so it never changes with the data set's size)."""
    u = (zlib.crc32(f"clip-{seed}".encode()) % 10_000) / 10_000
    edges = np.cumsum(list(SPLITS.values()))
    return list(SPLITS)[int(np.searchsorted(edges, u, side="right"))]


def _room(rng) -> tuple[list, list]:
    """A procedural room: outer walls of 6-20 x 5-12 m, up to 5 boxes and 3 pillars inside."""
    w, h = rng.uniform(6, 20), rng.uniform(5, 12)
    segments = [(0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)]
    for _ in range(rng.integers(0, 6)):
        x, y = rng.uniform(0.5, w - 1.5), rng.uniform(0.5, h - 1.5)
        bw, bh = rng.uniform(0.3, min(3.0, w - x)), rng.uniform(0.3, min(3.0, h - y))
        segments += [(x, y, x + bw, y), (x + bw, y, x + bw, y + bh), (x + bw, y + bh, x, y + bh), (x, y + bh, x, y)]
    circles = [(rng.uniform(1, w - 1), rng.uniform(1, h - 1), rng.uniform(0.1, 0.4)) for _ in range(rng.integers(0, 4))]
    return segments, circles


def _clear(point, segments, circles, margin: float) -> bool:
    """Whether `point` is at least `margin` from every segment and circle (and inside no box)."""
    p = np.asarray(point, np.float64)
    s = np.asarray(segments, np.float64)
    a, e = s[:, :2], s[:, 2:] - s[:, :2]
    t = np.clip(((p - a) * e).sum(1) / np.maximum((e * e).sum(1), 1e-12), 0, 1)
    if np.linalg.norm(a + t[:, None] * e - p, axis=1).min() < margin:
        return False
    crossings = ((a[:, 1] > p[1]) != (s[:, 3] > p[1])) & (
        p[0] < a[:, 0] + (p[1] - a[:, 1]) * e[:, 0] / np.where(e[:, 1] == 0, 1e-12, e[:, 1]))
    if crossings[4:].sum() % 2:  # inside a box (the first four segments are the outer walls)
        return False
    return all(math.hypot(p[0] - x, p[1] - y) >= r + margin for x, y, r in circles)


def draw_clip(seed: int, frames_per_clip: int, crowd: int = 0) -> Clip:
    """The conditions of clip `seed` (numpy's generator seeded by it: reproducible); with `crowd`,
    up to that many others too (drawn after everything else: the clip is otherwise the same)."""
    rng = np.random.default_rng(seed)
    if rng.uniform() < 0.3:
        world = build_world(paper_scenario(), sensor_radius=100.0)
        segments, circles, scene = np.asarray(world.segments).tolist(), np.asarray(world.circles).tolist(), "paper"
    else:
        segments, circles = _room(rng)
        scene = "room"
    xs = [c for s in segments[:4] for c in (s[0], s[2])]  # both scenes list their four outer walls first
    ys = [c for s in segments[:4] for c in (s[1], s[3])]
    for _ in range(200):
        pose = np.array([rng.uniform(min(xs) + 0.6, max(xs) - 0.6), rng.uniform(min(ys) + 0.6, max(ys) - 0.6),
                         rng.uniform(-np.pi, np.pi)])
        nobody = rng.uniform() < 0.1
        distance = rng.uniform(0.8, 6.0)
        bearing = np.pi + rng.uniform(-1, 1) if nobody else rng.uniform(-0.75, 0.75)  # FOV half-width 0.53 rad
        person = pose[:2] + distance * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
        inside = min(xs) + 0.35 < person[0] < max(xs) - 0.35 and min(ys) + 0.35 < person[1] < max(ys) - 0.35
        if inside and _clear(pose[:2], segments, circles, 0.5) and _clear(person, segments, circles, 0.35):
            break
    moving = rng.uniform() < 0.8
    speed = float(rng.uniform(0.2, 1.5)) if moving else 0.0
    v = 0.0 if rng.uniform() < 0.3 else float(rng.uniform(0, 1.0))
    w = 0.0 if rng.uniform() < 0.4 else float(rng.uniform(-0.5, 0.5))
    view = render.View(wall_mean=float(rng.uniform(0.4, 0.8)), wall_contrast=float(rng.uniform(0.05, 0.3)),
                       floor_mean=float(rng.uniform(0.3, 0.6)), floor_contrast=float(rng.uniform(0.0, 0.2)),
                       ceiling=float(rng.uniform(0.2, 0.5)))
    look = _look(rng)
    preset = "noisy" if rng.uniform() < 0.5 else "clean"
    heading = float(rng.uniform(-np.pi, np.pi))
    segs = np.full((MAX_SEGMENTS, 4), _FAR, np.float32)
    segs[:, 2] += 1e-3
    segs[:len(segments)] = np.asarray(segments, np.float32).reshape(-1, 4)[:MAX_SEGMENTS]
    circ = np.tile(np.array([[_FAR, _FAR, 1e-3]], np.float32), (MAX_CIRCLES, 1))
    circ[:len(circles)] = np.asarray(circles, np.float32).reshape(-1, 3)[:MAX_CIRCLES]
    conditions = {"scene": scene, "distance_m": round(float(distance), 3), "bearing_rad": round(float(bearing), 4),
                  "person_speed_mps": round(speed, 3), "robot_v_mps": round(v, 3), "robot_w_radps": round(w, 3),
                  "preset": preset, "height_m": round(look.height, 3), "nobody_in_view": bool(nobody)}
    others = _others(rng, crowd, pose, segments, circles, xs, ys) if crowd else None
    if others is not None:
        conditions["others"] = int(np.sum(others[0][:, 0] < _FAR / 2))
    return Clip(segs, circ, view, look, pose.astype(np.float32), np.array([v, w], np.float32),
                person.astype(np.float32), heading, speed, preset, conditions, others)


def _others(rng, crowd: int, pose, segments, circles, xs, ys) -> tuple:
    """1 to `crowd` others in view, 0.8-6 m away, clear of obstacles (a slot whose 50 tries all
    fail, and the slots beyond the count, stand far away), each its own look and walk."""
    count = int(rng.integers(1, crowd + 1))
    xy = np.full((crowd, 2), _FAR, np.float32)
    for k in range(count):
        for _ in range(50):
            distance, bearing = rng.uniform(0.8, 6.0), rng.uniform(-0.75, 0.75)
            p = pose[:2] + distance * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
            inside = min(xs) + 0.35 < p[0] < max(xs) - 0.35 and min(ys) + 0.35 < p[1] < max(ys) - 0.35
            if inside and _clear(p, segments, circles, 0.35):
                xy[k] = p
                break
    heading = rng.uniform(-np.pi, np.pi, crowd).astype(np.float32)
    speed = np.where(rng.uniform(size=crowd) < 0.8, rng.uniform(0.2, 1.5, crowd), 0.0).astype(np.float32)
    return xy, heading, speed, _look(rng, crowd)


LOOKS = {"height": (1.5, 1.95), "build": (0.85, 1.2), "legs": (0.05, 0.9), "arms": (0.05, 0.9),
         "torso": (0.05, 0.9), "head": (0.4, 0.9)}  # the ranges a person's look is drawn from (render.Look's fields)


def _look(rng, count: int | None = None) -> render.Look:
    """A look drawn from LOOKS, field by field in that order: floats, or (count,) arrays."""
    if count is None:
        return render.Look(**{name: float(rng.uniform(lo, hi)) for name, (lo, hi) in LOOKS.items()})
    return render.Look(**{name: rng.uniform(lo, hi, count).astype(np.float32) for name, (lo, hi) in LOOKS.items()})


class Line(NamedTuple):
    """A clip's motion: the robot at constant (v, w), the person walking straight, from the clip's
    start (t0 s into that motion)."""

    pose: jnp.ndarray  # (3,) robot x, y, theta at the clip's start
    vel: jnp.ndarray  # (2,) v [m/s], w [rad/s]
    xy: jnp.ndarray  # (2,) the person at the clip's start, m
    heading: jnp.ndarray  # () rad, walking direction
    speed: jnp.ndarray  # () m/s
    t0: jnp.ndarray  # () s
    others: tuple | None = None  # a crowd's xy (K, 2), heading (K,), speed (K,), each walking straight too


def line_scene(params) -> eventcam.SceneAt:
    """Where a `Line`'s robot and person (and others) are `t` s after its origin."""
    def walk(xy, heading, speed, t):
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1)
        return eventcam.Person(xy + (speed * t)[..., None] * direction, heading,
                               2 * jnp.pi * speed * t / params.person.ped_stride)

    def at(line: Line, t):
        t = line.t0 + t
        person = walk(line.xy, line.heading, line.speed, t)
        if line.others is not None:
            others = walk(*line.others, t)
            person = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), person, others)
        return robot.integrate(line.pose, line.vel, t), person

    return at


def make_clip_renderer(params, frames_per_clip: int, dvs_params: dict[str, dvs.DVSParams] = dvs.PRESETS,
                       jit: bool = True):
    """A jitted function of a clip's arrays -> SAE frames (F, 2, H, W), tight boxes (F, 4), the
    body's unclipped width [px] (F,) and the events inside each box (F,); one per preset. Its
    argument `t0` [s] (default 0) starts the clip that far into the same straight motion
    (the pixels power on at t0); `others` (a crowd clip's `Clip.others`) draws them too and adds
    their boxes (F, K, 4) and unclipped widths (F, K). `jit=False` returns the plain functions
    (to vmap)."""
    scene_at = line_scene(params)
    end = (WARMUP + frames_per_clip) * WINDOW_US * 1e-6  # s after power-on

    def build(preset: dvs.DVSParams):
        def run(segments, circles, view, look, pose0, vel, xy0, heading, speed, key, t0=0.0, others=None):
            motion = Line(pose0, vel, xy0, heading, speed, t0, None if others is None else others[:3])
            scene = eventcam.Scene(segments, circles, view, look, None if others is None else others[3])
            camera = eventcam.make_camera(params, scene, scene_at, end, reads=frames_per_clip, preset=preset,
                                          every_event=True)
            intensity, boxes = camera.frames(motion)
            _, dense = camera.events(None, intensity, key)
            shot = camera.shot(dense, boxes)
            pose, person = jax.vmap(lambda t: scene_at(motion, t))(jnp.asarray(camera.ends, jnp.float32))

            def widths(xy, build):  # the bodies' unclipped widths [px] (0 behind the camera)
                ahead = jnp.cos(pose[:, 2, None]) * (xy[..., 0] - pose[:, 0, None]) + \
                    jnp.sin(pose[:, 2, None]) * (xy[..., 1] - pose[:, 1, None])
                near = jnp.maximum(ahead, params.camera.cam_near)
                w = params.camera.davis.fx * 2 * params.person.ped_half_width * build / near
                return jnp.where(ahead > 0, w, 0.0)

            main = person.xy if others is None else person.xy[:, 0]  # (F, 2) the clip's person
            width = widths(main[:, None], look.build)[:, 0]
            counts = jnp.sum(dense.dt >= 0, axis=(1, 2))  # (F, H, W) events per pixel
            u = jnp.arange(counts.shape[-1])[None, None, :]
            v = jnp.arange(counts.shape[-2])[None, :, None]
            b = shot.box
            inside = (u >= b[:, 0, None, None]) & (u < b[:, 2, None, None]) & \
                     (v >= b[:, 1, None, None]) & (v < b[:, 3, None, None])
            in_box = jnp.sum(jnp.where(inside, counts, 0), axis=(1, 2))
            if others is None:
                return shot.sae, b, width, in_box
            return shot.sae, b, width, in_box, shot.others_box, widths(person.xy[:, 1:], others[3].build)

        return jax.jit(run) if jit else run

    return {name: build(p) for name, p in dvs_params.items()}


def label_of(box: np.ndarray, body_width_px: float) -> np.ndarray | None:
    """The frame's label (x0, y0, x1, y1) [px], or None: a box counts where its width is at least
    half the body's unclipped width (at least half the body is in the image, unoccluded)."""
    if box[0] < 0 or body_width_px <= 0 or (box[2] - box[0]) < 0.5 * body_width_px:
        return None
    return box


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def write(out: pathlib.Path, num_images: int, frames_per_clip: int = 2, seed: int = 0, log=_stderr,
          crowd: int = 0) -> dict:
    """Renders clips until `num_images` frames are written into `out` (see the module docstring);
    `crowd`: up to that many others per clip."""
    params = make_env("paper", detector=GaussianDetector()).params  # the camera's geometry; no noise model
    renderers = make_clip_renderer(params, frames_per_clip)
    for split in SPLITS:
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    cv2 = extras.load("cv2", __name__)

    frames, counts = [], {s: 0 for s in SPLITS}
    t0 = time.perf_counter()
    clip_seed = seed * 1_000_003
    width, height = render.image_size(params)
    while len(frames) < num_images:
        clip = draw_clip(clip_seed, frames_per_clip, crowd)
        rendered = [np.asarray(x) for x in renderers[clip.preset](
            clip.segments, clip.circles, clip.view, clip.look, clip.pose, clip.robot_vel, clip.person_xy,
            clip.person_heading, clip.person_speed, jax.random.key(clip_seed), 0.0, clip.others)]
        images, boxes, body, in_box = rendered[:4]
        split = split_of(clip_seed)
        for k in range(len(images)):
            if len(frames) >= num_images:
                break
            name = f"clip{clip_seed:09d}_{k}"
            gray = np.asarray(sae.composite(images[k])).round().clip(0, 255).astype(np.uint8)
            cv2.imwrite(str(out / "images" / split / f"{name}.png"), gray)
            label = label_of(boxes[k], float(body[k]))
            others = [] if clip.others is None else [
                b for b in (label_of(ob, float(ow)) for ob, ow in zip(rendered[4][k], rendered[5][k])) if b is not None]
            text = ""
            for box in ([] if label is None else [label]) + others:
                x0, y0, x1, y1 = (float(c) for c in box)
                text += f"0 {(x0 + x1) / 2 / width:.6f} {(y0 + y1) / 2 / height:.6f} " \
                        f"{(x1 - x0) / width:.6f} {(y1 - y0) / height:.6f}\n"
            (out / "labels" / split / f"{name}.txt").write_text(text)
            frame = {"name": name, "split": split, "clip_seed": clip_seed, "window": WARMUP + k,
                     "box": None if label is None else [round(float(c), 2) for c in label],
                     "events_in_box": int(in_box[k]) if label is not None else 0, **clip.conditions}
            if crowd:
                frame["others"] = [[round(float(c), 2) for c in b] for b in others]
            frames.append(frame)
            counts[split] += 1
        clip_seed += 1
        if len(frames) % 200 < frames_per_clip or len(frames) == num_images:
            rate = len(frames) / (time.perf_counter() - t0)
            log(f"{len(frames):6d}/{num_images} frames  {rate:5.1f} frames/s")
    (out / "data.yaml").write_text(f"path: {out.resolve()}\ntrain: images/train\nval: images/val\ntest: images/test\n"
                                   f"names:\n  0: person\n")
    manifest = {"command": f"python -m detector.dataset --out {out} --images {num_images} --seed {seed}"
                           + (f" --crowd {crowd}" if crowd else ""),
                "frames_per_clip": frames_per_clip, "window_us": WINDOW_US, "subframes": SUBFRAMES,
                "splits": counts, "seconds": round(time.perf_counter() - t0, 1), "frames": frames}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
    """Settings of `python -m detector.dataset` (each is a flag of the same name, `_` written `-`)."""

    out: str
    """Output directory (ultralytics layout); one that holds a data set is refused."""
    images: int
    """Frames to write."""
    frames_per_clip: int = 2
    """Frames kept per clip (consecutive 10 ms windows after the warm-up)."""
    seed: int = 0
    """Seeds the clips (clip seeds start at seed x 1,000,003)."""
    crowd: int = 0
    """Others per clip: 1 to this many in view besides the person, each labelled where at least
    half in view and unoccluded (0: one person, the shipped weights' data)."""

    def __post_init__(self):
        integer("images", self.images, 1)
        integer("crowd", self.crowd, 0)
        require("crowd", self.crowd, self.crowd <= MAX_CROWD, f"at most {MAX_CROWD} others")
        integer("frames_per_clip", self.frames_per_clip, 1)
        integer("seed", self.seed, 0)
        out = pathlib.Path(self.out)
        flags.output_dir("out", self.out)
        require("out", self.out, not (out / "manifest.json").exists(),
                "a new directory (this one holds a data set already; choose another)")


def main(argv=None) -> None:
    args = flags.parse(DatasetConfig, argv, "python -m detector.dataset", __doc__.splitlines()[0])
    out = pathlib.Path(args.out)
    try:
        manifest = write(out, args.images, args.frames_per_clip, args.seed, crowd=args.crowd)
    except KeyboardInterrupt:
        sys.exit(f"interrupted: the frames written so far stay in {out} without a manifest.json (not a data set "
                 f"for detector.train); delete it or choose another --out")
    labelled = sum(f["box"] is not None for f in manifest["frames"])
    print(f"wrote {len(manifest['frames'])} frames ({labelled} with a person; splits {manifest['splits']}) "
          f"to {out} in {manifest['seconds']:.1f} s")


if __name__ == "__main__":
    main()
