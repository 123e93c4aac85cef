"""Closed-loop records of the YOLOv5s for the noise model: `python -m eval.record`.

The controllers drive with the shipped detector in the loop (`eval.loop`, as `python -m eval`
runs it) on each map of `--scenario` in turn, with varied walks: the PD, the BC actor (il), the
DDPG actor (rl) and that actor exploring (rl-explore: Gaussian noise of `--explore-sigma` on its
normalised action each step, clipped to [-1, 1]). Per step it keeps what the noise model's fit
needs: the env's ideal view after the step (`jaxnav.env.target_of`: visibility, box column,
offset, range, image speed, walking speed; the conditions the model looks up there), the
detector's best box and score, the renderer's box of the person in the read window and the
robot's velocity and pose. Episodes are cut into sequences of `--chunk` steps (`jaxnav.noise.fit.Records`,
(S, T)); one episode in five is held out. The file has the layout of `detector.distill`'s records:
`python -m detector.distill --refit --records OPEN.npz,LOOP.npz` fits the union.

With `--crowd N` others walk too, and the file also keeps what the crowd's part of the model is
fitted on (`jaxnav.noise.crowd_fit.CrowdRecords`, the `crowd_` arrays): every person's ideal view
with their place among the rest (`jaxnav.camera.crowding`), every box the detector gave (up to
N + 2) and whom each is on, the association's state at each sequence's start and whom the
robot's box was on.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from detector import metrics
from jaxnav.noise import crowd_fit
from jaxnav.noise import fit as noise_fit
from eval import loop
from eval import camera as cam
from eval.config import (ACTORS, MAX_CROWD, RUNTIMES, WEIGHTS, ControllersOnMaps, check_controllers, check_latency,
                         check_maps, crowd_on)
from eval.run import batched_policy, latency_s, load_controllers, make_detector, shared_observation
from jaxnav import flags, seeds
from jaxnav.detection import ExternalDetector
from jaxnav.env import make_env, with_config
from jaxnav.flags import choices, finite, integer, require
from train.checkpoint import CheckpointError

CONTROLLERS = ("pd", "il", "rl", "rl-explore")
EXTRA = ("turn_rate", "pose", "controller", "scene")  # kept beside the Records fields


@dataclasses.dataclass(frozen=True)
class RecordConfig(ControllersOnMaps):
    """Settings of `python -m eval.record` (each is a flag of the same name, `_` written `-`)."""

    controllers: str = "pd,il,rl,rl-explore"
    """Comma-separated: pd, il (the BC actor, --il), rl (the DDPG actor, --rl), rl-explore (it, with exploration noise)."""
    scenario: str = "paper,procedural:0,procedural:1,procedural:2"
    """Comma-separated maps, run in turn (paper, procedural:SEED, a JSON path; not a pool)."""
    episodes: int = 4
    """Episodes per controller and map (side by side in one batch per map)."""
    max_steps: int = 400
    """Steps per episode at most (10 Hz)."""
    chunk: int = 20
    """Steps per recorded sequence (an episode's last partial sequence is dropped)."""
    motion: str = "varied"
    """The walk: varied (a speed profile per episode, jaxnav.pedestrian) or constant (the map's speed)."""
    explore_sigma: tuple[float, ...] = (0.2, 0.3)
    """rl-explore: the noise's std on the normalised (dv, dw) action (DDPG's OU sigmas)."""
    seed: int = 0
    """Seeds the starts (jaxnav.seeds' recording stream), the walks, the DVS pixels and the exploration."""
    out: str = "runs/loop/records.npz"
    """The records file."""
    il: str = str(ACTORS / "il")
    """The BC actor's checkpoint directory."""
    rl: str = str(ACTORS / "rl")
    """The DDPG actor's checkpoint directory."""
    pd_gains: str = ""
    """The PD's gains: a JSON file of python -m train.pd, '' for the built-in gains."""
    weights: str = str(WEIGHTS)
    """Detector weights."""
    image_size: int = 256
    """Detector input's longest side [px]."""
    score: float = 0.25
    """Score threshold of a detection."""
    runtime: str = "onnxruntime"
    """The detector's runtime: onnxruntime or torch (the same boxes)."""
    threads: int = 2
    """The detector runtime's CPU threads."""
    latency_ms: float = -1.0
    """The read window ends this long before the control instant; -1: the shipped noise model's."""
    crowd: int = -1
    """Others walking in every episode (jaxnav.crowd); with some, the records of every person and box as well (python -m jaxnav.noise.crowd_fit). -1: the maps' own (a scenario file's "crowd", else 0; the same on every map)."""
    overwrite: bool = False
    """Replace OUT if it exists."""

    def __post_init__(self):
        names = self.controller_names
        choices("controllers", self.controllers, CONTROLLERS)
        check_maps("scenario", self.scenario)
        for name in ("episodes", "chunk", "image_size", "threads"):
            integer(name, getattr(self, name), 1)
        integer("max_steps", self.max_steps, self.chunk)
        integer("seed", self.seed, 0)
        integer("crowd", self.crowd, -1)
        require("crowd", self.crowd, self.crowd <= MAX_CROWD, f"at most {MAX_CROWD} others")
        own = {spec: crowd_on(self.crowd, spec) for spec in self.scenarios}
        require("crowd", self.crowd, len(set(own.values())) == 1, "a number of others for every map (the maps' own "
                f"differ: {', '.join(f'{k} {v}' for k, v in own.items())}; the records of all must have one shape)")
        object.__setattr__(self, "crowd", next(iter(own.values())))  # frozen: resolved once, as it is built
        require("motion", self.motion, self.motion in ("varied", "constant"), "varied or constant")
        require("explore_sigma", self.explore_sigma, len(self.explore_sigma) == 2
                and all(finite(x) and x >= 0 for x in self.explore_sigma), "two non-negative numbers")
        require("score", self.score, finite(self.score) and 0 < self.score < 1, "a number in (0, 1)")
        require("runtime", self.runtime, self.runtime in RUNTIMES, f"one of {', '.join(RUNTIMES)}")
        check_latency("latency_ms", self.latency_ms)
        require("weights", self.weights, pathlib.Path(self.weights).is_file(), "an existing weights file")
        check_controllers(self, {"rl" if name == "rl-explore" else name for name in names})
        flags.output_file("out", self.out, (".npz",), self.overwrite)


def explore(policy, sigma):
    """`policy` with N(0, sigma^2) added to its action, clipped to [-1, 1]."""
    sigma = jnp.asarray(sigma, jnp.float32)

    def act(obs, key):
        k_policy, k_noise = jax.random.split(key)
        return jnp.clip(policy(obs, k_policy) + sigma * jax.random.normal(k_noise, (2,)), -1.0, 1.0)

    return act


def controllers(config: RecordConfig, params) -> tuple[dict, dict]:
    """name -> policy (obs, key) -> action (2,), every checkpoint read before any work
    (`eval.run.load_controllers`; rl-explore is the rl actor with `explore`), and the
    observation they share (`eval.run.shared_observation`)."""
    base = {name: "rl" if name == "rl-explore" else name for name in config.controller_names}
    observations = {}
    loaded = load_controllers(config, params, names=dict.fromkeys(base.values()), observations=observations)
    return ({name: explore(loaded[b], config.explore_sigma) if name == "rl-explore" else loaded[b]
             for name, b in base.items()}, shared_observation(config, observations))


def to_records(run: loop.Run, latency_s: float, cx: float, chunk: int) -> tuple[noise_fit.Records, np.ndarray,
                                                                               np.ndarray]:
    """The run's episodes cut into sequences of `chunk` steps: `Records` (S, chunk), each
    sequence's episode (S,) (row of the batch) and its steps (S, chunk) in the episode. The box
    column the model perturbs is where the body was when the read window ended (the env's column
    less image speed x latency), as the model applies its latency."""
    rec, ep = run.record, run.episodes
    rows, starts = [], []
    for b, length in enumerate(np.asarray(ep.length)):
        for j in range(int(length) // chunk):
            rows.append(b)
            starts.append(j * chunk)
    t = np.asarray(starts, np.int64)[:, None] + np.arange(chunk)
    b = np.asarray(rows, np.int64)[:, None]
    target = jax.tree.map(lambda x: np.asarray(x)[t, b], rec.target)
    det_box, true_box = rec.det_box[t, b], rec.true_box[t, b]
    detected = np.isfinite(rec.det_score[t, b])
    x_top = np.where(detected, 0.5 * (det_box[..., 0] + det_box[..., 2]), np.nan)
    seen = (true_box[..., 0] >= 0) & detected
    iou = np.zeros(t.shape)
    if seen.any():
        a, c = det_box[seen], true_box[seen]
        iou[seen] = np.array([metrics.box_iou(x[None], y[None])[0, 0] for x, y in zip(a, c)])
    x_true = target.x_box - target.image_speed * latency_s
    records = noise_fit.Records(
        visible=np.asarray(target.visible, bool), x_true=x_true.astype(np.float32),
        offset=np.abs(x_true - cx).astype(np.float32) / cx, range_m=target.range, image_speed=target.image_speed,
        walk_speed=target.walk_speed, behind=target.behind, detected=detected, x_top=x_top.astype(np.float32), iou_top=iou)
    return records, b[:, 0], t


def crowd_records(run: loop.Run, latency_s: float, rows: np.ndarray, steps: np.ndarray):
    """The crowd's part of the run's sequences (`to_records`' rows and steps): a
    `jaxnav.noise.crowd_fit.CrowdRecords`, the followed person first among the people; the columns of
    where the bodies were when the read window ended (the offsets, which pick a bin, of the env's)."""
    rec, ep = run.record, run.episodes
    t, b = steps, rows[:, None]
    def people(field):  # (S, T, P)
        return np.concatenate([np.asarray(getattr(rec.target, field))[t, b][..., None],
                               np.asarray(getattr(rec.others, field))[t, b]], -1)

    before = t[:, 0] - 1  # the association's state when the sequence begins: after the step before it
    held_x = np.where(before >= 0, ep.obs[np.maximum(before, 0), rows, 2], ep.start_obs[rows, 2])
    waited = np.where(before >= 0, rec.unassociated[np.maximum(before, 0), rows], 0)
    x_true = people("x_box") - people("image_speed") * latency_s
    return crowd_fit.CrowdRecords(
        visible=people("visible").astype(bool), x_true=x_true.astype(np.float32), offset=people("offset"),
        range_m=people("range"), image_speed=people("image_speed"), walk_speed=people("walk_speed"),
        behind=people("behind"), covered=people("covered"), apart=people("apart"), neighbour_x=people("neighbour_x"),
        boxes=rec.boxes[t, b], boxes_on=rec.boxes_on[t, b], start_x=held_x.astype(np.float32),
        start_unassociated=waited.astype(np.int32), box_on=ep.box_on[t, b])


def record(config: RecordConfig, command: str, log=print) -> dict:
    """The whole of `python -m eval.record`; returns the counts written."""
    envs = {}
    for spec in config.scenarios:  # every map read before any work
        try:
            envs[spec] = make_env(spec, detector=ExternalDetector(boxes=config.crowd + 2 if config.crowd else 0),
                                  motion=config.motion, crowd=config.crowd)
        except (OSError, ValueError) as e:
            raise ValueError(f"scenario: {spec}: {e}") from e
    first = next(iter(envs.values()))
    policies, observation = controllers(config, first.params)
    envs = {spec: with_config(env, **observation) for spec, env in envs.items()}  # what the actors read
    latency = latency_s(config.latency_ms)
    detector = make_detector(config)
    names, e = list(policies), config.episodes
    parts, extra, held, t0 = [], {k: [] for k in EXTRA}, [], time.perf_counter()
    key = seeds.stream(config.seed, "recording")
    for m, (spec, env) in enumerate(envs.items()):
        key_map = jax.random.fold_in(key, m)
        camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), latency_s=latency)
        state = loop.starts(env, key_map, e, len(names))
        log(f"{spec}: {', '.join(names)} x {e} episodes side by side, at most {config.max_steps} steps")
        run = loop.run(env, batched_policy(list(policies.values()), e), state, camera, detector,
                       max_steps=config.max_steps, key=jax.random.fold_in(key_map, 1))
        records, rows, steps = to_records(run, latency, env.params.camera.davis.cx, config.chunk)
        parts.append(records)
        if config.crowd:
            for name, value in crowd_records(run, latency, rows, steps)._asdict().items():
                extra.setdefault(f"crowd_{name}", []).append(value)
        extra["turn_rate"].append(run.episodes.obs[steps, rows[:, None], 1])
        extra["pose"].append(run.episodes.pose[steps, rows[:, None]])
        extra["controller"].append(rows // e)
        extra["scene"].append(np.full(len(rows), m))
        held.append((m * len(names) * e + rows) % 5 == 0)  # by episode: its sequences stay together
        speed = sum(run.seconds.values()) / max(float(run.episodes.alive.sum()), 1) * 1e3
        log(f"  {len(rows)} sequences of {config.chunk} steps, {speed:.1f} ms per episode-step "
            f"({', '.join(f'{k} {1e3 * v / run.episodes.alive.sum():.1f}' for k, v in run.seconds.items())})")
    records = noise_fit.union(parts)
    if not len(records.visible):
        raise ValueError(f"chunk: no episode lasted {config.chunk} steps: nothing to record")
    info = {"controllers": names, "scenarios": list(envs), "seconds": round(time.perf_counter() - t0, 1)}
    out = pathlib.Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, held_out=np.concatenate(held), timing=json.dumps(info), command=command,
                        **{k: np.concatenate(v) for k, v in extra.items()}, **records._asdict())
    log(f"wrote {out}: {records.visible.shape[0]} sequences, {int(records.visible.sum())} steps with the person "
        f"visible, detected on {records.detected[records.visible].mean():.1%} of them")
    return {"sequences": int(records.visible.shape[0]), "visible_steps": int(records.visible.sum())}


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    config = flags.parse(RecordConfig, argv, "python -m eval.record", __doc__.splitlines()[0])
    try:
        record(config, " ".join(["python -m eval.record", *argv]))
    except (CheckpointError, ValueError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted: {config.out} is written only at the end; nothing was kept")


if __name__ == "__main__":
    main()
