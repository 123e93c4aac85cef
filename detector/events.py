"""Events and SAE frames: simulated from a scenario, or read from real recordings.

`python -m detector.events --out runs/events_demo` drives the PD expert through a few seconds
of a scenario (`--scenario`, the paper map by default), renders the DAVIS346 view at
`--subframes` sub-frames per 10 ms window (`detector.render`), turns them into events (`detector.dvs`, preset `--preset clean|noisy`) and
writes each window's SAE (paper Eq. 1, composite 0.5 ON + 0.5 OFF) as a PNG with the pedestrian's
tight box, an MP4 of them, and the events as a PEDRo-layout `events.npy`.
`python -m detector.events --aedat4 FILE` or `--pedro DIR` turns real recordings into SAE frames
through the same SAE code. `--bench` times rendering, events and SAE per window.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from detector import dvs, recordings, render, sae
from jaxnav import pedestrian
from jaxnav.policies import make_pd_policy
from jaxnav.rollout import episodes
from jaxnav.scenario import ScenarioError

WINDOW_US = sae.WINDOW_US


class Drive(NamedTuple):
    """One episode, per control step: robot pose and pedestrian arc length."""

    pose: np.ndarray  # (T + 1, 3) x [m], y [m], theta [rad]
    ped_s: np.ndarray  # (T + 1,) m
    dt: float  # s per control step


def drive(env, policy, key: jax.Array, num_steps: int) -> Drive:
    """Runs `policy` (obs, key) -> action for `num_steps` steps of one episode
    (`jaxnav.rollout.episodes`; if it ends early, the last state is held)."""
    run = episodes(env, policy, key, 1, num_steps)
    pose = np.concatenate([np.asarray(run.start_pose), np.asarray(run.pose[:, 0])])
    ped_s = np.concatenate([np.asarray(run.start_ped_s), np.asarray(run.ped_s[:, 0])])
    return Drive(pose, ped_s, float(env.params.dt))


def scene_at(drive: Drive, times_us: np.ndarray):
    """Robot pose (N, 3) and pedestrian arc length (N,) at `times_us`, linearly interpolated."""
    f = np.clip(np.asarray(times_us) * 1e-6 / drive.dt, 0, len(drive.ped_s) - 1 - 1e-9)
    i = np.floor(f).astype(int)
    a = (f - i)[:, None]
    p0, p1 = drive.pose[i], drive.pose[i + 1]
    turn = (p1[:, 2] - p0[:, 2] + np.pi) % (2 * np.pi) - np.pi
    pose = np.concatenate([p0[:, :2] * (1 - a) + p1[:, :2] * a, (p0[:, 2] + a[:, 0] * turn)[:, None]], 1)
    s = drive.ped_s[i] * (1 - a[:, 0]) + drive.ped_s[i + 1] * a[:, 0]
    return pose.astype(np.float32), s.astype(np.float32)


class Camera:
    """The event camera on the robot in `env`'s world: renders sub-frames and makes events."""

    def __init__(self, env, dvs_params: dvs.DVSParams = dvs.PRESETS["clean"], subframes: int = 4,
                 window_us: int = WINDOW_US, view: render.View = render.View()):
        if subframes < 1:
            raise ValueError(f"subframes: expected a positive integer, got {subframes}")
        p = env.params
        self.view, self.size = view, render.image_size(p)
        self.params, self.subframes, self.window_us = dvs_params, subframes, window_us
        self._env_params = p
        self._segments, self._circles = jnp.asarray(p.world.segments), jnp.asarray(p.world.circles)
        self._step = jax.jit(self._window_and_list, static_argnums=5)
        self._power_on = jax.jit(lambda key, pose, s, t: dvs.power_on(self.params, key, self.frame(pose, s).intensity, t))

    def frame(self, pose, s) -> render.Frame:
        """The view from robot `pose` (3,) with the pedestrian at arc length `s` [m]."""
        p = self._env_params
        ped = pedestrian.locate(p.world, s, p.ped_speed, p.ped_stride)
        return render.render(p, self.view, self._segments, self._circles, pose,
                             render.figure(ped.xy, ped.heading, ped.gait_phase))

    def window(self, pixels: dvs.Pixels, intensities, times_us, key, every_event: bool = True):
        """Events and SAE (2, H, W) of one window, whose sub-frames are given."""
        pixels, dense = dvs.simulate(self.params, pixels, intensities, times_us, key, every_event)
        return pixels, dense, dvs.sae_of(dense, times_us[-1] - self.window_us, float(self.window_us))

    def run(self, drive: Drive, key: jax.Array, num_windows: int, event_capacity: int = 1 << 14, log=None):
        """SAE frames (W, 2, H, W), boxes (W, 4), the events of `num_windows` windows and how many
        events were made but not listed.

        At most `event_capacity` events per window are listed; and with sub-frames further apart
        than `max_per_interval` refractory periods a pixel can fire more events per interval than
        it keeps (`dvs.slots_needed`). The SAE sees every pixel's latest event either way. `log`
        (default: stderr) is told once per run when any were dropped.
        """
        sub = self.window_us / self.subframes
        key_on, key = jax.random.split(key)
        pose0, s0 = scene_at(drive, np.zeros(1))
        pixels = self._power_on(key_on, pose0[0], s0[0], 0.0)
        frames, boxes, events = [], [], []
        over_capacity = over_slots = 0
        for w in range(num_windows):  # host loop: gathers each window's outputs
            times = (w * self.window_us + sub * np.arange(1, self.subframes + 1)).astype(np.float32)
            pose, s = scene_at(drive, times)
            key, key_w = jax.random.split(key)
            pixels, image, box, (listed, count), slots_dropped = self._step(pixels, pose, s, times, key_w,
                                                                            event_capacity)
            n = int(listed.valid.sum())
            over_capacity += int(count) - n
            over_slots += int(slots_dropped)
            events.append(np.stack([np.asarray(a[:n]) for a in (listed.t, listed.x, listed.y, listed.p)], 1))
            frames.append(np.asarray(image))
            boxes.append(np.asarray(box))
        log = log or (lambda line: print(line, file=sys.stderr))
        if over_slots:
            log(f"warning: {over_slots} events dropped: {self.subframes} sub-frames per window leave "
                f"{sub:g} us between sub-frames, where a pixel can fire "
                f"{dvs.slots_needed(self.params, sub)} events but keeps {self.params.max_per_interval}; "
                f"use more sub-frames (4 keep all)")
        if over_capacity:
            log(f"warning: {over_capacity} events made but not listed (more than event_capacity "
                f"{event_capacity} in a window)")
        dropped = {"slots": over_slots, "capacity": over_capacity}
        return np.stack(frames), np.stack(boxes), np.concatenate(events).astype(np.int64), dropped

    def _window_and_list(self, pixels, pose, s, times, key, capacity: int):
        rendered = jax.vmap(self.frame)(pose, s)
        pixels, dense, image = self.window(pixels, rendered.intensity, times, key)
        return pixels, image, rendered.box[-1], dvs.events_of(dense, capacity), dense.dropped


def composite_png(image: np.ndarray, box=None) -> np.ndarray:
    """An 8-bit BGR picture of an SAE (2, H, W): the composite, and the box in red if given."""
    import cv2

    gray = np.asarray(sae.composite(image)).round().clip(0, 255).astype(np.uint8)
    picture = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    if box is not None and box[0] >= 0:
        u0, v0, u1, v1 = (int(round(float(c))) for c in box)
        cv2.rectangle(picture, (u0, v0), (max(u1 - 1, u0), max(v1 - 1, v0)), (0, 0, 255), 1)
    return picture


def write_frames(out: pathlib.Path, images, boxes, fps: float, prefix: str = "sae") -> pathlib.Path:
    """PNGs `prefix_00000.png` ... and `prefix.mp4` of SAE frames; returns the video's path."""
    import cv2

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


def windows_of(events: np.ndarray, width: int, height: int, window_us: int = WINDOW_US) -> np.ndarray:
    """Fixed-time SAE frames (F, 2, H, W) of consecutive windows over a recording's events."""
    if len(events) == 0:
        return np.zeros((0, 2, height, width), np.float32)
    t = events[:, 0] - events[0, 0]
    ends = np.arange(window_us, t[-1] + window_us, window_us)
    starts = np.searchsorted(t, ends - window_us, side="right")
    stops = np.searchsorted(t, ends, side="right")
    frames = []
    for end, a, b in zip(ends, starts, stops):
        chunk = events[a:b]
        capacity = 1 << max(10, int(np.ceil(np.log2(max(len(chunk), 1)))))  # few shapes, few compiles
        padded = sae.pad(t[a:b] - (end - window_us), chunk[:, 1], chunk[:, 2], chunk[:, 3], capacity)
        frames.append(np.asarray(sae.fixed_time_jit(padded, window_us, window_us, width=width, height=height)))
    return np.stack(frames)


def last_window(events: np.ndarray, width: int, height: int, window_us: int = WINDOW_US) -> np.ndarray:
    """The SAE (2, H, W) of a sample's last `window_us` of events."""
    t = events[:, 0] - events[0, 0]
    return np.asarray(sae.fixed_time_jit(sae.pad(t, *events[:, 1:].T), int(t[-1]), window_us,
                                         width=width, height=height))


def bench(env, batch: int = 16, repeats: int = 20, log=print) -> dict:
    """ms per window: rendering its sub-frames, events plus SAE from them, both; batch 1 and vmapped."""
    camera = Camera(env)
    w, h = camera.size
    drive_ = drive(env, make_pd_policy(env.params), jax.random.key(0), 20)
    times = (camera.window_us / camera.subframes * np.arange(1, camera.subframes + 1)).astype(np.float32)
    pose, s = scene_at(drive_, times + 500_000)
    results = {}
    for b in (1, batch):
        poses = jnp.tile(jnp.asarray(pose)[None], (b, 1, 1))
        ss = jnp.tile(jnp.asarray(s)[None], (b, 1))
        render_b = jax.jit(jax.vmap(jax.vmap(lambda p, x: camera.frame(p, x).intensity)))
        pixels = jax.vmap(lambda k: dvs.power_on(camera.params, k, jnp.full((h, w), 0.5), 0.0))(
            jax.random.split(jax.random.key(1), b))
        events_b = jax.jit(jax.vmap(lambda px, img, k: camera.window(px, img, jnp.asarray(times), k, False)[2]))
        keys = jax.random.split(jax.random.key(2), b)
        images = jax.block_until_ready(render_b(poses, ss))
        jax.block_until_ready(events_b(pixels, images, keys))
        t0 = time.perf_counter()
        for _ in range(repeats):
            images = render_b(poses, ss)
        jax.block_until_ready(images)
        t1 = time.perf_counter()
        for _ in range(repeats):
            out = events_b(pixels, images, keys)
        jax.block_until_ready(out)
        t2 = time.perf_counter()
        per = lambda dt: dt / repeats / b * 1e3  # noqa: E731
        results[b] = {"render_ms": per(t1 - t0), "events_sae_ms": per(t2 - t1), "total_ms": per(t2 - t0)}
        log(f"batch {b:3d}: per 10 ms window ({camera.subframes} sub-frames, {w} x {h}): render "
            f"{results[b]['render_ms']:.2f} ms, events + SAE {results[b]['events_sae_ms']:.2f} ms, "
            f"total {results[b]['total_ms']:.2f} ms")
    return results


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m detector.events", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--aedat4", help="an AEDAT4 recording to turn into SAE frames")
    source.add_argument("--pedro", help="a PEDRo directory (events .npy, labels .txt or .xml)")
    source.add_argument("--bench", action="store_true", help="time rendering, events and SAE per window")
    parser.add_argument("--out", default="runs/events_demo", help="output directory")
    parser.add_argument("--scenario", default="paper", help="built-in scenario name or scenario JSON path")
    parser.add_argument("--seconds", type=float, default=3.0, help="simulated seconds (default: 3)")
    parser.add_argument("--preset", choices=sorted(dvs.PRESETS), default="clean", help="DVS pixel preset")
    parser.add_argument("--subframes", type=int, default=4,
                        help="rendered sub-frames per 10 ms window (default: 4; fewer drop events, with a warning)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the drive and the pixels (default: 0)")
    args = parser.parse_args(argv)
    if not args.seconds > 0:
        parser.error(f"--seconds: expected a positive number, got {args.seconds}")
    if args.subframes < 1:
        parser.error(f"--subframes: expected a positive integer, got {args.subframes}")
    out = pathlib.Path(args.out)
    if out.exists() and not out.is_dir():
        parser.error(f"--out: expected a directory, got the file {out}")
    try:
        if args.aedat4:
            events, (width, height) = recordings.read_aedat4(args.aedat4)
            images = windows_of(events, width, height)
            video = write_frames(out, images, [None] * len(images), 1e6 / WINDOW_US)
            print(f"{args.aedat4}: {len(events)} events -> {len(images)} SAE frames in {out} ({video.name})")
            return
        if args.pedro:
            samples = recordings.pedro_samples(args.pedro)
            if not samples:
                parser.error(f"--pedro: no .npy samples under {args.pedro}")
            out.mkdir(parents=True, exist_ok=True)
            import cv2

            for path, label in samples:
                events = recordings.read_pedro_events(path)
                picture = composite_png(last_window(events, sae.WIDTH, sae.HEIGHT))
                for box in recordings.read_labels(label) if label else []:
                    cv2.rectangle(picture, (int(box.x0), int(box.y0)), (int(box.x1), int(box.y1)), (0, 0, 255), 1)
                cv2.imwrite(str(out / f"{path.stem}.png"), picture)
            print(f"{args.pedro}: {len(samples)} samples -> SAE PNGs in {out}")
            return
    except recordings.EventFileError as e:
        sys.exit(f"error: {e}")

    from jaxnav.env import make_env

    try:
        env = make_env(args.scenario)
    except ScenarioError as e:
        parser.error(f"--scenario: {e}")
    if args.bench:
        bench(env)
        return
    t0 = time.perf_counter()
    windows = int(round(args.seconds * 1e6 / WINDOW_US))
    steps = int(np.ceil(args.seconds / env.params.dt)) + 1
    camera = Camera(env, dvs.PRESETS[args.preset], args.subframes)
    key_drive, key_events = jax.random.split(jax.random.key(args.seed))
    images, boxes, events, dropped = camera.run(drive(env, make_pd_policy(env.params), key_drive, steps), key_events,
                                                windows)
    video = write_frames(out, images, boxes, 1e6 / WINDOW_US)
    np.save(out / "events.npy", events)
    (out / "boxes.json").write_text(json.dumps(boxes.tolist()) + "\n")
    rate = len(events) / args.seconds
    lost = sum(dropped.values())
    print(f"{windows} windows of {WINDOW_US / 1000:g} ms, {len(events)} events ({rate / 1e6:.2f} Mev/s, preset "
          f"{args.preset}{f', {lost} dropped' if lost else ''}) -> {out}: sae_*.png, {video.name}, events.npy, "
          f"boxes.json ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
