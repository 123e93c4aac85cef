"""`python -m eval`: the controllers on the paper scenario with the real detector in the loop.

Every controller runs `--episodes` episodes from the same starts (the evaluation stream of
`--seed`), side by side in one batch: per 10 Hz control step the renderer and the DVS make the
events (`eval.camera`), the SAE of the window ending at that step (less the detector's latency)
goes through the shipped YOLOv5s, the best box's centre column is x_box, the depth camera is read
at that column, the LIDAR scans, and the controller acts (`eval.loop`). `--detection
noise-model` runs the same starts with the distilled noise model instead; with both, fidelity.md
compares them. Outputs (in `--out`): summary.json, table.md, trajectories.png,
timeseries_CONTROLLER.png, CONTROLLER.mp4, fidelity.md (and CONTROLLER.mcap with `--mcap`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from eval import camera as cam
from eval import loop, plots, report
from eval.config import EvalConfig
from jaxnav.detection import ExternalDetector
from jaxnav.env import default_detector, make_env
from jaxnav.policies import PDGains, make_pd_policy
from jaxnav.record import record_episode
from jaxnav.scenario import ScenarioError
from jaxnav import seeds
from train.checkpoint import CheckpointError, load_actor
from train.evaluate import run_episodes


def load_controllers(config: EvalConfig, params) -> dict:
    """name -> policy (obs (6,), key) -> action (2,), every checkpoint read before any work."""
    out = {}
    for name in config.controller_names:
        if name == "pd":
            out[name] = make_pd_policy(params, PDGains.load(config.pd_gains) if config.pd_gains else PDGains())
        else:
            try:
                out[name] = load_actor(getattr(config, name))[0]
            except CheckpointError as e:
                raise CheckpointError(f"{name}: {e}") from e
    return out


def _max_steps(config: EvalConfig, env) -> int:
    return config.max_steps or int(round(env.params.time_limit / env.params.dt))


def batched_policy(policies: list, episodes: int):
    """One traceable (obs (B, 6)) -> action (B, 2) for B = len(policies) x episodes, controller-major."""
    which = jnp.repeat(jnp.arange(len(policies)), episodes)

    def act(obs):
        actions = jnp.stack([jax.vmap(lambda o, p=p: p(o, None))(obs) for p in policies])  # (C, B, 2)
        return jnp.take_along_axis(actions, which[None, :, None], 0)[0]

    return act


def with_detector(config: EvalConfig, env, policies: dict, out: pathlib.Path, log) -> tuple[dict, dict]:
    """The detector-in-the-loop run: per controller its metrics and detector figures, and timing."""
    from detector import yolo
    from detector.detector import Detector

    latency = default_detector().latency_s if config.latency_ms < 0 else config.latency_ms * 1e-3
    model = yolo.load_weights(config.weights, expect_classes=("person",))
    detector = Detector(model, config.image_size, score_threshold=config.score, threads=config.threads)
    camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), config.preset,
                             config.history, config.window, config.count, latency)
    names = list(policies)
    e = config.episodes
    state = loop.starts(env, seeds.stream(config.seed, "evaluation"), e, len(names))
    videos = {}
    if config.video:
        videos = {i * e: plots.Video(out / f"{name}.mp4", env.scenario, fps=1.0 / env.params.dt)
                  for i, name in enumerate(names)}

    frames = {i * e: [] for i in range(len(names))} if config.mcap else {}

    def on_step(t, sae, true_box, det_box, pose, ped_xy, alive):
        for row, video in videos.items():
            if alive[row]:
                video.add(sae[row], true_box[row], det_box[row], pose[row], ped_xy[row])
        for row, kept in frames.items():
            if alive[row]:
                kept.append(np.clip(0.5 * sae[row, 0] + 0.5 * sae[row, 1], 0, 255).astype(np.uint8))

    max_steps = _max_steps(config, env)
    log(f"detector in the loop: {', '.join(names)} x {e} episodes side by side ({len(names) * e} in the batch), "
        f"window {config.window}, history {config.history}, latency {1e3 * latency:.1f} ms")
    result = loop.run(env, batched_policy(list(policies.values()), e), state, camera, detector,
                      window=config.window, adaptive_change=config.adaptive_change,
                      adaptive_hold=config.adaptive_hold, max_steps=max_steps,
                      key=jax.random.fold_in(seeds.stream(config.seed, "evaluation"), 1), on_step=on_step)
    wall = sum(result.seconds.values())
    for video in videos.values():
        video.close()
    results = {}
    for i, name in enumerate(names):
        ep, rec = loop.take(result.episodes, result.record, slice(i * e, (i + 1) * e))
        m = report.metrics(ep, env.params)
        share = rec.called.sum() / max(result.record.called.sum(), 1)
        m["detector"] = report.detector_figures(ep, rec, env.params, share * result.seconds["detector"],
                                                int(rec.called.sum()), result.detector_batches)
        results[name] = m
        plots.timeseries(out / f"timeseries_{name}.png", name, env.params, ep)
        results[name]["_episodes"] = ep
        if config.mcap:
            alive = ep.alive[:, 0]
            record_episode(out / f"{name}.mcap", env.scenario, env.params.world, env.params.dt, ep.pose[alive, 0],
                           plots.pedestrian_xy(env.params, ep.ped_s[alive, 0]), ep.obs[alive, 0],
                           ep.detected[alive, 0], ep.reward[alive, 0], sae=np.stack(frames[i * e]),
                           det_box=rec.det_box[alive, 0], true_box=rec.true_box[alive, 0])
    simulated = result.episodes.alive.sum() * env.params.dt
    timing = {
        "wall_s": round(wall, 2),
        "compile_s": round(result.compile_s, 2),
        "batch": len(names) * e,
        "simulated_episode_s": round(float(simulated), 1),
        "wall_s_per_100_s_episode": round(float(100.0 * wall / simulated), 2),
        "ms_per_episode_step": {k: round(1e3 * v / (simulated / env.params.dt), 2) for k, v in result.seconds.items()},
        "detector_calls": result.detector_calls,
        "detector_batches": result.detector_batches,
        "latency_s": latency,
    }
    return results, timing


def with_noise_model(config: EvalConfig, scenario, policies: dict) -> dict:
    """The same starts with the distilled noise model (the training env), per controller."""
    env = make_env(scenario)
    max_steps = _max_steps(config, env)
    results = {}
    for name, policy in policies.items():
        ep = run_episodes(env, policy, seeds.stream(config.seed, "evaluation"), config.episodes, max_steps)
        results[name] = {**report.metrics(ep, env.params), "_episodes": ep}
    return results


def _public(m: dict) -> dict:
    return {k: v for k, v in m.items() if not k.startswith("_")}


def evaluate(config: EvalConfig, log=print) -> dict:
    """The whole of `python -m eval`; returns what summary.json holds."""
    try:
        env = make_env(config.scenario, detector=ExternalDetector())
    except (ScenarioError, OSError, ValueError) as e:
        raise ScenarioError(f"scenario: {e}") from e
    policies = load_controllers(config, env.params)
    out = pathlib.Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"config": dataclasses.asdict(config), "controllers": {}, "noise_model": {}}
    loop_results = {}
    if "yolo" in config.detection_modes:
        loop_results, timing = with_detector(config, env, policies, out, log)
        summary["controllers"] = {k: _public(v) for k, v in loop_results.items()}
        summary["timing"] = timing
        (out / "table.md").write_text(
            f"# Table 2: {config.episodes} episodes per controller, detector in the loop ({config.scenario})\n\n"
            + report.table2(summary["controllers"]))
        plots.trajectories(out / "trajectories.png", env.scenario, env.params,
                           {k: v["_episodes"] for k, v in loop_results.items()})
    model_results = {}
    if "noise-model" in config.detection_modes:
        model_results = with_noise_model(config, env.scenario, policies)
        summary["noise_model"] = {k: _public(v) for k, v in model_results.items()}
        if not loop_results:
            (out / "table.md").write_text(
                f"# Table 2: {config.episodes} episodes per controller, noise model ({config.scenario})\n\n"
                + report.table2(summary["noise_model"]))
    if loop_results and summary["noise_model"]:
        text, data = report.fidelity(summary["controllers"], summary["noise_model"])
        summary["fidelity"] = data
        (out / "fidelity.md").write_text(
            f"# Noise model against the detector in the loop ({config.episodes} episodes per controller, same "
            f"starts)\n\n(model - loop) / |loop|; goal: within 10 %.\n\n" + text)
    summary["intervals"] = {title: report.bootstrap({k: v["_episodes"] for k, v in results.items()}, env.params,
                                                    config.seed, config.resamples)
                            for title, results in (("controllers", loop_results), ("noise_model", model_results))
                            if results}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for line in summary_lines(summary):
        log(line)
    log(f"wrote {out}")
    return summary


def summary_lines(summary: dict) -> list[str]:
    lines = []
    for key, title in (("controllers", "detector in the loop"), ("noise_model", "noise model")):
        results = summary[key]
        if not results:
            continue
        lines.append(f"{title}:")
        lines.append("  controller  success    return  mean |e_x| px  mean |e_d| m  detected  lost s/episode")
        for name, m in results.items():
            lines.append(f"  {report.NAMES.get(name, name):10s} {m['success_rate']:7.1%}  {m['mean_return']:8.0f}  "
                         f"{m['mean_abs_e_x_px']:13.2f}  {m['mean_abs_e_d_m']:12.4f}  {m['detection_rate']:8.1%}  "
                         f"{m['lost_s_per_episode']:14.2f}")
        if key in summary.get("intervals", {}):
            lines += report.interval_lines(summary["intervals"][key])
    if "timing" in summary:
        t = summary["timing"]
        parts = ", ".join(f"{k} {v:.1f}" for k, v in t["ms_per_episode_step"].items())
        lines.append(f"speed: {t['wall_s_per_100_s_episode']:.1f} s per 100 s episode ({t['batch']} episodes side "
                     f"by side, {t['wall_s']:.0f} s wall after {t['compile_s']:.0f} s compiling); ms per episode-step: {parts}")
    return lines


def main(argv=None) -> None:
    from jaxnav import flags

    argv = sys.argv[1:] if argv is None else argv
    config = flags.parse(EvalConfig, argv, "python -m eval", __doc__.splitlines()[0])
    try:
        evaluate(config)
    except (CheckpointError, ScenarioError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted: {config.out} holds only what was written before (summary.json is written last); "
                 f"run it again with --overwrite")
