"""How much history the DVS pixels need: `python -m eval.history`.

One PD episode (noise-model env, evaluation stream) gives the robot's and the pedestrian's
motion. Along it, at every control step, the read window's SAE is made by the full simulation
(the pixels run through every 10 ms window of the episode), by a second full simulation with
other random pixel thresholds (how far two equally right simulations differ), and by the
shortcut with 0, 1, 2 and 4 warm-up windows after power-on; each goes through the detector. Printed per variant: the
active-pixel IoU with the full simulation's read window, the detector's rate and on-person rate
with the person in view, and how often it agrees with the detector on the full simulation's
frame (both find the person within 10 px, or both miss), with the time per step.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import jax
import numpy as np

from eval import camera as cam
from jaxnav import flags, seeds
from jaxnav.env import default_detector, make_env
from jaxnav.flags import integer
from jaxnav.policies import make_pd_policy
from train.evaluate import run_episodes

WARMUPS = (0, 1, 2, 4)


def motion(ep, steps: int, dt: float) -> cam.Step:
    """The (T, 1) camera steps of episode 0 of `ep` (numpy Episodes, steps of `dt` s), at most
    `steps` long."""
    n = min(int(ep.length[0]), steps)
    pose = np.concatenate([ep.start_pose[None, 0], ep.pose[:n - 1, 0]])
    vel_before = np.concatenate([ep.start_obs[None, 0, :2], ep.obs[:n - 1, 0, :2]])
    ped_s = np.concatenate([ep.start_ped_s[None, 0], ep.ped_s[:n - 1, 0]])
    ped_v = (ep.ped_s[:n, 0] - ped_s) / dt
    return cam.Step(pose[:, None], vel_before[:, None], ep.obs[:n, 0, :2][:, None], ped_s[:, None], ped_v[:, None])


def compare(steps: int = 300, seed: int = 0, weights: str | None = None, log=print) -> dict:
    from detector import yolo
    from detector.detector import Detector
    from eval.config import WEIGHTS

    env = make_env("paper")
    ep = run_episodes(env, make_pd_policy(env.params), seeds.stream(seed, "evaluation"), 1)
    track = motion(ep, steps, env.params.robot.dt)
    latency = default_detector().latency_s
    scene = cam.scene_of(env.scenario)
    full = cam.make_camera(env.params, env.params.world, scene, history="full", latency_s=latency)
    variants = {"full": full, "full, another seed": full}
    for w in WARMUPS:
        variants[f"shortcut, {w} warm-up"] = cam.make_camera(env.params, env.params.world, scene, latency_s=latency,
                                                           warmup=w)
    detector = Detector(yolo.load_weights(weights or str(WEIGHTS), expect_classes=("person",)), 256, threads=2)
    key = jax.random.key(seed)
    first = jax.tree.map(lambda x: x[0], track)
    pixels = {name: full.power_on(first, jax.random.split(jax.random.fold_in(key, i), 1))
              for i, name in enumerate(("full", "full, another seed"))}
    stats = {name: {"iou": [], "found": [], "x": [], "seconds": 0.0} for name in variants}
    in_view, true_x = [], []
    for t in range(track.pose.shape[0]):
        step = jax.tree.map(lambda x: x[t], track)
        key, k = jax.random.split(key)
        actives, frames_sae = {}, {}
        for i, (name, camera) in enumerate(variants.items()):
            t0 = time.perf_counter()
            intensity, boxes = camera.frames(step)
            p, dense = camera.events(pixels.get(name), intensity, jax.random.split(jax.random.fold_in(k, i), 1))
            shot = jax.block_until_ready(camera.shot(dense, boxes))
            stats[name]["seconds"] += time.perf_counter() - t0 if t else 0.0
            if name in pixels:
                pixels[name] = p
            if name == "full":
                box = np.asarray(shot.box[0])
                in_view.append(box[0] >= 0 and box[2] - box[0] >= 4)
                true_x.append((box[0], box[2]))
            actives[name] = np.asarray((dense.last_on[0] >= 0) | (dense.last_off[0] >= 0))
            frames_sae[name] = np.asarray(shot.sae[0])
        found = detector(np.stack(list(frames_sae.values())))
        for (name, s), f in zip(stats.items(), found):
            a, b = actives[name], actives["full"]
            s["iou"].append((a & b).sum() / max((a | b).sum(), 1))
            s["found"].append(len(f.score) > 0)
            s["x"].append(0.5 * (f.xyxy[0, 0] + f.xyxy[0, 2]) if len(f.score) else np.nan)
        if (t + 1) % 50 == 0:
            print(f"\r  step {t + 1} of {track.pose.shape[0]}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    view = np.asarray(in_view)
    lo, hi = np.asarray(true_x).T
    full_x, full_found = np.asarray(stats["full"]["x"]), np.asarray(stats["full"]["found"])
    result = {}
    for name, s in stats.items():
        found, x = np.asarray(s["found"]), np.asarray(s["x"])
        on = found & (x >= lo) & (x <= hi)
        agree = (found & full_found & (np.abs(x - full_x) <= 10)) | (~found & ~full_found)
        result[name] = {"active_iou": float(np.mean(s["iou"])),
                        "detection_rate_in_view": float(found[view].mean()),
                        "on_person_rate_in_view": float(on[view].mean()),
                        "agrees_with_full": float(agree.mean()),
                        "ms_per_step": 1e3 * s["seconds"] / max(len(found) - 1, 1)}
    log(f"{len(view)} steps of one PD episode ({int(view.sum())} with the person in view), seed {seed}")
    log("  variant                active IoU  detected  on person  agrees with full  render+events ms")
    for name, r in result.items():
        log(f"  {name:22s} {r['active_iou']:10.3f}  {r['detection_rate_in_view']:8.1%}  "
            f"{r['on_person_rate_in_view']:9.1%}  {r['agrees_with_full']:16.1%}  {r['ms_per_step']:16.1f}")
    return result


@dataclasses.dataclass(frozen=True)
class HistoryConfig:
    """Settings of `python -m eval.history` (each is a flag of the same name, `_` written `-`)."""

    steps: int = 300
    """Control steps (0.1 s) of the PD episode whose read windows are compared."""
    seed: int = 0
    """Seeds the episode (evaluation stream) and the pixels."""

    def __post_init__(self):
        integer("steps", self.steps, 2)
        integer("seed", self.seed, 0)


def main(argv=None) -> None:
    args = flags.parse(HistoryConfig, argv, "python -m eval.history", __doc__.splitlines()[0])
    compare(args.steps, args.seed)


if __name__ == "__main__":
    main()
