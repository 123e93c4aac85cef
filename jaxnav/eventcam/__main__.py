"""Events and SAE frames: simulated along an episode, or read from real recordings.

`python -m jaxnav.eventcam --out runs/events_demo` drives the PD expert through a few seconds of a
scenario, renders the DAVIS346 view at `--subframes` sub-frames per 10 ms window, turns them into
events (preset `--preset clean|noisy`) and writes each window's SAE (paper Eq. 1, composite
0.5 ON + 0.5 OFF) as a PNG with the pedestrian's tight box, an MP4 of them, the events as a
PEDRo-layout `events.npy` and the boxes as `boxes.json`. `--aedat4 FILE` or `--pedro DIR` turns
real recordings into SAE frames through the same SAE code; `--bench` times rendering, events
and SAE per window.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time

import jax
import numpy as np

from jaxnav import extras, flags
from jaxnav.eventcam import WINDOW_US, demo, dvs, recordings, sae
from jaxnav.flags import integer, require
from jaxnav.policies import make_pd_policy
from jaxnav.scenario import ScenarioError


@dataclasses.dataclass(frozen=True)
class EventsConfig:
    """Settings of `python -m jaxnav.eventcam` (each is a flag of the same name, `_` written `-`)."""

    out: str = "runs/events_demo"
    """Output directory: sae_*.png, sae.mp4, events.npy (t [us], x, y, p), boxes.json."""
    scenario: str = "paper"
    """Built-in scenario name, procedural:SEED, or a scenario JSON path."""
    seconds: float = 3.0
    """Simulated time [s] of the demo."""
    preset: str = "clean"
    """DVS pixel preset: clean, or noisy (more threshold spread, shot noise and leak)."""
    subframes: int = 4
    """Rendered sub-frames per 10 ms window (fewer drop events, with a warning)."""
    seed: int = 0
    """Seeds the drive and the pixels."""
    aedat4: str = ""
    """Instead of the demo: an AEDAT4 recording to turn into SAE frames (one per 10 ms)."""
    pedro: str = ""
    """Instead of the demo: a PEDRo directory (events .npy, labels .txt or .xml) to turn into SAE PNGs."""
    bench: bool = False
    """Instead of the demo: time rendering, events and SAE per window [ms]."""

    def __post_init__(self):
        require("seconds", self.seconds, flags.finite(self.seconds) and self.seconds > 0, "a positive number")
        integer("subframes", self.subframes, 1)
        integer("seed", self.seed, 0)
        require("preset", self.preset, self.preset in dvs.PRESETS, f"one of {', '.join(sorted(dvs.PRESETS))}")
        given = [name for name in ("aedat4", "pedro") if getattr(self, name)] + (["bench"] if self.bench else [])
        require("aedat4, pedro, bench", ", ".join(given), len(given) <= 1, "at most one of them")
        flags.output_dir("out", self.out)


def convert(config: EventsConfig) -> None:
    """A recording (AEDAT4 or PEDRo) into SAE frames in `config.out`."""
    out = pathlib.Path(config.out)
    if config.aedat4:
        events, (width, height) = recordings.read_aedat4(config.aedat4)
        images = recordings.windows_of(events, width, height)
        video = demo.write_frames(out, images, [None] * len(images), 1e6 / WINDOW_US)
        print(f"{config.aedat4}: {len(events)} events -> {len(images)} SAE frames in {out} ({video.name})")
        return
    samples = recordings.pedro_samples(config.pedro)
    if not samples:
        raise recordings.EventFileError(f"{config.pedro}: no .npy samples under it")
    out.mkdir(parents=True, exist_ok=True)
    cv2 = extras.load("cv2", __name__)

    for path, label in samples:
        events = recordings.read_pedro_events(path)
        picture = demo.composite_png(recordings.last_window(events, sae.WIDTH, sae.HEIGHT))
        for box in recordings.read_labels(label) if label else []:
            cv2.rectangle(picture, (int(box.x0), int(box.y0)), (int(box.x1), int(box.y1)), (0, 0, 255), 1)
        cv2.imwrite(str(out / f"{path.stem}.png"), picture)
    print(f"{config.pedro}: {len(samples)} samples -> SAE PNGs in {out}")


def main(argv=None) -> None:
    config = flags.parse(EventsConfig, argv, "python -m jaxnav.eventcam", __doc__.splitlines()[0])
    if config.aedat4 or config.pedro:
        try:
            convert(config)
        except recordings.EventFileError as e:
            sys.exit(f"error: {e}")
        return
    from jaxnav.env import make_env

    try:
        env = make_env(config.scenario)
    except ScenarioError as e:
        sys.exit(f"error: --scenario: {e}")
    if config.bench:
        demo.bench(env)
        return
    t0 = time.perf_counter()
    out = pathlib.Path(config.out)
    windows = int(round(config.seconds * 1e6 / WINDOW_US))
    steps = math.ceil(config.seconds / env.params.robot.dt) + 1
    key_drive, key_events = jax.random.split(jax.random.key(config.seed))
    run = demo.drive(env, make_pd_policy(env.params), key_drive, steps)
    images, boxes, events, dropped = demo.record(env, run, key_events, windows, dvs.PRESETS[config.preset],
                                                 config.subframes)
    video = demo.write_frames(out, images, boxes, 1e6 / WINDOW_US)
    np.save(out / "events.npy", events)
    (out / "boxes.json").write_text(json.dumps(boxes.tolist()) + "\n")
    rate = len(events) / config.seconds
    lost = sum(dropped.values())
    print(f"{windows} windows of {WINDOW_US / 1000:g} ms, {len(events)} events ({rate / 1e6:.2f} Mev/s, preset "
          f"{config.preset}{f', {lost} dropped' if lost else ''}) -> {out}: sae_*.png, {video.name}, events.npy, "
          f"boxes.json ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
