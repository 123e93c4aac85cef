"""The settings of `python -m eval`: one frozen dataclass, every field a flag; checked before work."""

from __future__ import annotations

import dataclasses
import pathlib

from jaxnav.eventcam import dvs
from eval.camera import HISTORIES, WINDOWS
from jaxnav.maps import file_crowd, pool_seeds
from jaxnav.env import MAX_CROWD
from jaxnav.flags import choices, distinct, finite, integer, items, output_dir, require

ACTORS = pathlib.Path(__file__).parent / "actors"
WEIGHTS = pathlib.Path(__file__).parents[1] / "detector" / "weights" / "yolov5s_sae.pt"
CONTROLLERS = ("pd", "baseline", "il", "rl")
DETECTIONS = ("yolo", "noise-model")
MOTIONS = ("auto", "constant", "varied")
RUNTIMES = ("onnxruntime", "torch")  # detector.detector.RUNTIMES (not imported: torch loads only with yolo)


def check_latency(name: str, value) -> None:
    """ValueError naming `name` unless `value` is -1 (the shipped noise model's latency) or in [0, 60) ms."""
    require(name, value, finite(value) and (value >= 0 or value == -1.0) and value < 60, "-1 or a number in [0, 60)")


def map_dir(spec: str) -> str:
    """The directory name of map `spec` in a run's OUT (with several maps)."""
    return pathlib.Path(spec).stem if spec.endswith(".json") else spec.replace(":", "_")


def check_maps(name: str, text: str) -> None:
    """ValueError naming `name` unless `text` lists distinct single maps, comma-separated, each
    with a directory name (`map_dir`) of its own."""
    maps = items(text)
    require(name, text, bool(maps) and all(pool_seeds(m) is None for m in maps),
            "a comma-separated list of maps (paper, procedural:SEED or JSON paths), no pool")
    distinct(name, text, maps)
    dirs = [map_dir(m) for m in maps]
    for i, d in enumerate(dirs):
        if d in dirs[:i]:
            raise ValueError(f"{name}: {maps[dirs.index(d)]} and {maps[i]} would share the directory OUT/{d}; "
                             f"give the files distinct names")


def check_controllers(config, actors) -> None:
    """ValueError naming the flag unless each of `actors` (il, rl) names an actor checkpoint
    directory and `pd_gains` is '' or an existing file: the checks `python -m eval` and
    `python -m eval.record` share."""
    for name in ("il", "rl"):
        if name in actors:
            path = pathlib.Path(getattr(config, name))
            require(name, str(path), (path / "network.json").is_file(), "an actor checkpoint directory (with network.json)")
    if config.pd_gains:
        require("pd_gains", config.pd_gains, pathlib.Path(config.pd_gains).is_file(), "an existing JSON file")


def crowd_on(crowd: int, spec: str) -> int:
    """`crowd` others on map `spec`; -1: the map's own (a scenario file's "crowd", else 0)."""
    return crowd if crowd >= 0 else (file_crowd(spec) or 0)


class ControllersOnMaps:
    """The lists a config of controllers on maps reads from its `controllers` and `scenario` flags."""

    @property
    def controller_names(self) -> tuple[str, ...]:
        return items(self.controllers)

    @property
    def scenarios(self) -> tuple[str, ...]:
        return items(self.scenario)


@dataclasses.dataclass(frozen=True)
class EvalConfig(ControllersOnMaps):
    """Settings of `python -m eval` (each is a flag of the same name, `_` written `-`)."""

    controllers: str = "pd,il,rl"
    """Comma-separated: pd (the PD expert), baseline (jaxnav.baseline: the PD on the track, stopping
    for someone ahead; it reads the track and 8 sectors, as the main job's actor does), il (the BC
    actor, --il), rl (the DDPG actor, --rl)."""
    episodes: int = 3
    """Episodes per controller, from the evaluation stream's starts (the same for every controller)."""
    seed: int = 0
    """Seeds the starts (jaxnav.seeds' evaluation stream), the DVS pixels and the sensor noise."""
    scenario: str = "paper"
    """Comma-separated maps, run in turn: paper, procedural:SEED (e.g. the held-out maps
    procedural:1000000 ...) or scenario JSON paths; with several, each gets its own directory in OUT."""
    crowd: int = -1
    """Others walking in every episode (jaxnav.crowd), drawn by the renderer each with its own look
    and gait; the detector's boxes (up to crowd + 2 per step) are all candidates of the robot's
    association, and the video shows whom its box is on. -1: each map's own (a scenario file's
    "crowd", else 0)."""
    motion: str = "auto"
    """The walk: constant (the map's speed), varied (a speed profile per episode, never above
    ped_speed_max) or auto (varied on procedural maps, constant on the others)."""
    out: str = "runs/eval/default"
    """Output directory: summary.json, table.md, plots, videos, fidelity.md."""
    detection: str = "yolo"
    """Comma-separated: yolo (the shipped YOLOv5s on rendered events) and/or noise-model (the
    distilled table the training env uses); both give fidelity.md."""
    il: str = str(ACTORS / "il")
    """The IL (behaviour-cloned) actor's checkpoint directory."""
    rl: str = str(ACTORS / "rl")
    """The RL (DDPG) actor's checkpoint directory."""
    pd_gains: str = ""
    """The PD's gains: a JSON file of python -m train.pd, '' for the built-in gains."""
    weights: str = str(WEIGHTS)
    """Detector weights (torch state_dict)."""
    runtime: str = "onnxruntime"
    """The detector's runtime: onnxruntime (the faster here) or torch; the same boxes."""
    noise_model: str = ""
    """With --detection noise-model: the noise-model file ('' for the shipped one)."""
    loop_from: str = ""
    """An earlier run's OUT: the controllers it ran in the loop with these settings (the same
    checkpoint contents, by hash) are read from it instead of run again, e.g. to compare another
    noise model or a retrained actor against the same loop episodes."""
    image_size: int = 256
    """Detector input's longest side [px] (the shipped weights were trained at 256)."""
    score: float = 0.25
    """Score threshold of a detection."""
    window: str = "time"
    """time (the SAE of the 10 ms window), count (of the last --count events),
    adaptive (time windows; the detector runs only when the activity changed, else the last box
    is kept)."""
    count: int = 2_500
    """Events in a fixed-count window (window count): about the median of a 10 ms window along a
    PD episode (2400; 220-11000). The window reaches back over the simulated 30 ms at most."""
    adaptive_change: float = 0.3
    """Adaptive: run the detector when the window's active pixels differ from those at the last
    call by more than this fraction."""
    adaptive_hold: int = 5
    """Adaptive: run the detector at least every this many steps."""
    history: str = "shortcut"
    """shortcut: the pixels power on 20 ms before the read window (13 renders per step, as the
    detector's data and the noise model); full: every 10 ms window of the episode (40 renders)."""
    preset: str = "clean"
    """DVS pixel preset (jaxnav.eventcam.dvs.PRESETS)."""
    latency_ms: float = -1.0
    """The read window ends this long before the control instant; -1: the shipped noise model's
    measured detector latency."""
    max_steps: int = 0
    """Steps per episode at most; 0: the env's time limit."""
    video: bool = True
    """Write CONTROLLER.mp4 of each controller's first episode."""
    mcap: bool = False
    """Write CONTROLLER.mcap of each controller's first episode for Foxglove (jaxnav.record)."""
    threads: int = 2
    """The detector runtime's CPU threads (JAX renders, then the detector runs: they take turns)."""
    resamples: int = 1000
    """Episode resamples of the bootstrap that gives every figure its 95 % interval (and RL - PD, RL - IL theirs)."""
    overwrite: bool = False
    """Replace a run already in OUT (its summary.json); without it such an OUT is refused."""

    def __post_init__(self):
        names, modes = self.controller_names, self.detection_modes
        choices("controllers", self.controllers, CONTROLLERS)
        choices("detection", self.detection, DETECTIONS)
        for name in ("episodes", "image_size", "count", "adaptive_hold", "threads"):
            integer(name, getattr(self, name), 1)
        integer("seed", self.seed, 0)
        integer("max_steps", self.max_steps, 0)
        integer("crowd", self.crowd, -1)
        require("crowd", self.crowd, self.crowd <= MAX_CROWD, f"at most {MAX_CROWD} others")
        require("image_size", self.image_size, self.image_size % 32 == 0, "a multiple of 32")
        require("score", self.score, finite(self.score) and 0 < self.score < 1, "a number in (0, 1)")
        require("adaptive_change", self.adaptive_change, finite(self.adaptive_change) and self.adaptive_change > 0,
                "a positive number")
        check_latency("latency_ms", self.latency_ms)
        check_maps("scenario", self.scenario)
        require("motion", self.motion, self.motion in MOTIONS, f"one of {', '.join(MOTIONS)}")
        require("runtime", self.runtime, self.runtime in RUNTIMES, f"one of {', '.join(RUNTIMES)}")
        if self.loop_from:
            require("loop_from", self.loop_from, pathlib.Path(self.loop_from).is_dir(), "an earlier run's directory")
        if self.noise_model:
            require("noise_model", self.noise_model, "noise-model" in modes,
                    f"no file: it is read only with --detection noise-model (detection is {self.detection!r})")
            require("noise_model", self.noise_model, pathlib.Path(self.noise_model).is_file(), "an existing noise-model file")
            from jaxnav.detection import load_noise_model  # NoiseModelError (a ValueError) naming the file

            load_noise_model(self.noise_model)
        require("window", self.window, self.window in WINDOWS, f"one of {', '.join(WINDOWS)}")
        require("history", self.history, self.history in HISTORIES, f"one of {', '.join(HISTORIES)}")
        require("preset", self.preset, self.preset in dvs.PRESETS, f"one of {', '.join(dvs.PRESETS)}")
        if "yolo" in modes:
            require("weights", self.weights, pathlib.Path(self.weights).is_file(), "an existing weights file")
        check_controllers(self, names)
        integer("resamples", self.resamples, 10)
        output_dir("out", self.out, ("summary.json",), self.overwrite)

    def crowd_on(self, spec: str) -> int:
        """Others on map `spec` (`crowd`, with -1 resolved: a scenario file's own)."""
        return crowd_on(self.crowd, spec)

    def motion_on(self, spec: str) -> str:
        """The walk on map `spec` (`motion`, with auto resolved)."""
        if self.motion != "auto":
            return self.motion
        return "varied" if spec.startswith("procedural:") else "constant"

    @property
    def detection_modes(self) -> tuple[str, ...]:
        return items(self.detection)
