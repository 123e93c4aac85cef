"""`python -m eval`: the controllers on a map (or several in turn) with the real detector in the loop.

Every controller runs `--episodes` episodes from the same starts (the evaluation stream of
`--seed`), side by side in one batch: per 10 Hz control step the renderer and the DVS make the
events (`eval.camera`), the SAE of the window ending at that step (less the detector's latency)
goes through the shipped YOLOv5s, the best box's centre column is x_box, the depth camera is read
at that column, the LIDAR scans, and the controller acts (`eval.loop`). `--detection
noise-model` runs the same starts with the distilled noise model instead; with both, fidelity.md
compares them. Outputs (in `--out`, or `--out`/MAP for each of several maps): summary.json,
table.md, trajectories.png, timeseries_CONTROLLER.png, CONTROLLER.mp4, fidelity.md (and
CONTROLLER.mcap with `--mcap`). The detector runs on onnxruntime by default (`--runtime`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from eval import camera as cam
from eval import loop, plots, report
from eval.config import EvalConfig, map_dir
from jaxnav.detection import ExternalDetector, NoiseModelError, load_noise_model
from jaxnav.env import EnvConfig, default_detector, make_env, observation_of, with_config
from jaxnav.policies import PDGains, make_pd_policy
from jaxnav.record import record_episode
from jaxnav.scenario import ScenarioError
from jaxnav import baseline, flags, seeds
from jaxnav.rollout import Episodes
from train.checkpoint import CheckpointError, load_actor
from train.evaluate import run_episodes


class LoopRunError(ValueError):
    """An earlier run (--loop-from) that cannot stand in for this one; the message says why."""


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(part if isinstance(part, bytes) else json.dumps(part, sort_keys=True).encode())
    return h.hexdigest()[:16]


def load_controllers(config: EvalConfig, params, digests: dict | None = None, names=None,
                     observations: dict | None = None) -> dict:
    """name -> policy (obs, key) -> action (2,) for `names` (pd, il, rl; by default the config's
    controllers), every checkpoint read before any work; `digests` (if given) gets name -> a hash
    of what the controller computes (gains, or network settings and weights), `observations`
    (if given) each actor's name -> the observation it reads (`make_env` options; the PD reads
    the paper's six numbers, which every observation begins with). `config` needs `pd_gains`,
    `il` and `rl`. The baseline is made for its env (`with_baseline`): here only its digest and
    observation (`baseline.OBSERVATION`) are given, and it has no policy."""
    out = {}
    for name in config.controller_names if names is None else names:
        if name == "pd":
            gains = PDGains.load_or_default(config.pd_gains)
            out[name] = make_pd_policy(params, gains)
            digest = _digest(dataclasses.asdict(gains))
        elif name == "baseline":  # its own gains, the main job's (train.ddpg.one_run): not --pd-gains
            if observations is not None:
                observations[name] = observation_of(EnvConfig(**baseline.OBSERVATION))
            digest = _digest("baseline", dataclasses.asdict(baseline.BaselineGains()))
        else:
            try:
                out[name], weights, settings = load_actor(getattr(config, name))
            except CheckpointError as e:
                raise CheckpointError(f"{name}: {e}") from e
            if observations is not None:
                observations[name] = settings["observation"]
            digest = _digest(settings, *(np.asarray(x).tobytes() for x in jax.tree.leaves(weights)))
        if digests is not None:
            digests[name] = digest
    return out


def shared_observation(config: EvalConfig, observations: dict) -> dict:
    """The one observation that the actors `observations` (name -> what it reads) share: the
    loop steps every controller in one env batch. The paper's six numbers when no actor runs."""
    paper = observation_of(EnvConfig())
    first = next(iter(observations), None)

    def source(name):
        return "jaxnav.baseline" if name == "baseline" else getattr(config, name)

    for name, observation in observations.items():
        if observation != observations[first]:
            raise CheckpointError(f"{name}: {source(name)} reads {observation} but {first}: "
                                  f"{source(first)} reads {observations[first]}; the controllers of one "
                                  f"run share its env: run them in separate runs")
    return paper if first is None else observations[first]


def with_baseline(policies: dict, names, env) -> dict:
    """`policies` with the baseline made for `env` where `names` (in their order) ask for it."""
    if "baseline" not in names:
        return policies
    made = baseline.make_baseline(env)
    return {name: policies[name] if name != "baseline" else made for name in names}


SAME = ("episodes", "seed", "window", "count", "history", "preset", "latency_ms", "image_size", "score",
        "max_steps", "adaptive_change", "adaptive_hold", "crowd")  # what a reused loop run must share with this one


def reused_loop(config: EvalConfig, source: pathlib.Path, spec: str, env, digests: dict) -> tuple[dict, dict]:
    """The detector-in-the-loop results of the controllers that `source` (an earlier run's
    directory for map `spec`) ran with the same settings and the same controller (by digest):
    name -> metrics with "_episodes", and that run's timing."""
    try:
        saved = json.loads((source / "summary.json").read_text())
        why = flags.not_npz(source / "loop_episodes.npz")
        if why:
            raise ValueError(f"loop_episodes.npz: {why}")
        with np.load(source / "loop_episodes.npz", allow_pickle=False) as stored:
            arrays = dict(stored)
    except (OSError, ValueError) as e:
        raise LoopRunError(f"loop_from: {source}: not a python -m eval run with the detector in the loop ({e})") from None
    theirs = flags.with_defaults(EvalConfig, saved["config"])
    for field in SAME:
        mine = env.config.crowd if field == "crowd" else getattr(config, field)
        if theirs.get(field) != mine:
            raise LoopRunError(f"loop_from: {source} ran with {field} {theirs.get(field)!r}, this run with {mine!r}")
    if saved["config"].get("observation", observation_of(EnvConfig())) != env.observation:
        raise LoopRunError(f"loop_from: {source} ran with the observation {saved['config'].get('observation')}, "
                           f"this run with {env.observation}")
    if theirs.get("scenario") != spec or theirs.get("motion") != env.config.motion:
        raise LoopRunError(f"loop_from: {source} ran on {theirs.get('scenario')} ({theirs.get('motion')} walks), "
                           f"not {spec} ({env.config.motion} walks)")
    results = {}
    for name, digest in digests.items():
        complete = all(f"{name}.{field}" in arrays for field in Episodes._fields)  # older runs lack fields
        if saved.get("digests", {}).get(name) == digest and name in saved["controllers"] and complete:
            episodes = Episodes(*(arrays[f"{name}.{field}"] for field in Episodes._fields))
            results[name] = {**saved["controllers"][name], "_episodes": episodes}
    return results, saved.get("timing", {})


def _max_steps(config: EvalConfig, env) -> int:
    return config.max_steps or int(round(env.params.task.time_limit / env.params.robot.dt))


def batched_policy(policies: list, episodes: int):
    """One traceable (obs (B, 6), key) -> action (B, 2) for B = len(policies) x episodes,
    controller-major; each policy gets its own key per episode."""
    which = jnp.repeat(jnp.arange(len(policies)), episodes)

    def act(obs, key):
        keys = jax.random.split(key, (len(policies), obs.shape[0]))
        actions = jnp.stack([jax.vmap(lambda o, k, p=p: p(o, k))(obs, keys[i]) for i, p in enumerate(policies)])
        return jnp.take_along_axis(actions, which[None, :, None], 0)[0]

    return act


def make_detector(config: EvalConfig):
    """The shipped (or --weights) YOLOv5s on --runtime."""
    from detector import yolo
    from detector.detector import Detector

    model = yolo.load_weights(config.weights, expect_classes=("person",))
    return Detector(model, config.image_size, score_threshold=config.score, threads=config.threads,
                    runtime=config.runtime)


def latency_s(latency_ms: float) -> float:
    """The read window's lead on the control instant [s]: `latency_ms`, or with -1 the shipped
    noise model's latency."""
    return default_detector().latency_s if latency_ms < 0 else latency_ms * 1e-3


def with_detector(config: EvalConfig, env, policies: dict, detector, out: pathlib.Path, log) -> tuple[dict, dict]:
    """The detector-in-the-loop run of `policies`: per controller its metrics and detector figures,
    and timing."""
    latency = latency_s(config.latency_ms)
    camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), config.preset,
                             config.history, config.window, config.count, latency)
    names = list(policies)
    e = config.episodes
    state = loop.starts(env, seeds.stream(config.seed, "evaluation"), e, len(names))
    videos = {}
    if config.video:
        videos = {i * e: plots.Video(out / f"{name}.mp4", env.scenario, fps=1.0 / env.params.robot.dt)
                  for i, name in enumerate(names)}

    frames = {i * e: [] for i in range(len(names))} if config.mcap else {}

    def on_step(t, sae, true_box, det_box, pose, ped_xy, alive, people):
        for row, video in videos.items():
            if alive[row]:
                video.add(sae[row], true_box[row], det_box[row], pose[row], ped_xy[row],
                          jax.tree.map(lambda x: x[row], people))
        for row, kept in frames.items():
            if alive[row]:
                kept.append(np.clip(0.5 * sae[row, 0] + 0.5 * sae[row, 1], 0, 255).astype(np.uint8))

    max_steps = _max_steps(config, env)
    log(f"detector in the loop: {', '.join(names)} x {e} episodes side by side ({len(names) * e} in the batch), "
        f"window {config.window}, history {config.history}, latency {1e3 * latency:.1f} ms, {config.runtime}, "
        f"{env.config.motion} walks")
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
        results[name]["_episodes"] = ep
        if config.mcap:
            alive = ep.alive[:, 0]
            record_episode(out / f"{name}.mcap", env.scenario, env.params.world, env.params.robot.dt, ep.pose[alive, 0],
                           plots.pedestrian_xy(env.params, ep.ped_s[alive, 0]), ep.obs[alive, 0, :6],
                           ep.detected[alive, 0], ep.reward[alive, 0], sae=np.stack(frames[i * e]),
                           det_box=rec.det_box[alive, 0], true_box=rec.true_box[alive, 0])
    simulated = result.episodes.alive.sum() * env.params.robot.dt
    timing = {
        "wall_s": round(wall, 2),
        "compile_s": round(result.compile_s, 2),
        "batch": len(names) * e,
        "simulated_episode_s": round(float(simulated), 1),
        "wall_s_per_100_s_episode": round(float(100.0 * wall / simulated), 2),
        "ms_per_episode_step": {k: round(1e3 * v / (simulated / env.params.robot.dt), 2) for k, v in result.seconds.items()},
        "detector_calls": result.detector_calls,
        "detector_batches": result.detector_batches,
        "latency_s": latency,
    }
    return results, timing


def with_noise_model(config: EvalConfig, loop_env, policies: dict, noise) -> dict:
    """The same starts with the distilled noise model `noise` (the training env), per controller."""
    env = make_env(loop_env.scenario, detector=noise, motion=loop_env.config.motion, crowd=loop_env.config.crowd,
                   **loop_env.observation)
    max_steps = _max_steps(config, env)
    results = {}
    for name, policy in policies.items():
        ep = run_episodes(env, policy, seeds.stream(config.seed, "evaluation"), config.episodes, max_steps)
        results[name] = {**report.metrics(ep, env.params), "_episodes": ep}
    return results


def _public(m: dict) -> dict:
    return {k: v for k, v in m.items() if not k.startswith("_")}


def evaluate(config: EvalConfig, log=print) -> dict:
    """The whole of `python -m eval`; returns what summary.json holds (for several maps:
    {"config", "maps": {spec: that map's summary}}, each map's files in OUT/<map>)."""
    envs = {}
    for spec in config.scenarios:  # every map, checkpoint and model read before any work
        try:
            crowd = config.crowd_on(spec)
            envs[spec] = make_env(spec, detector=ExternalDetector(boxes=crowd + 2 if crowd else 0),
                                  motion=config.motion_on(spec), crowd=crowd)
        except (ScenarioError, OSError, ValueError) as e:
            raise ScenarioError(f"scenario: {spec}: {e}") from e
    digests, observations = {}, {}
    policies = load_controllers(config, next(iter(envs.values())).params, digests, observations=observations)
    observation = shared_observation(config, observations)
    envs = {spec: with_config(env, **observation) for spec, env in envs.items()}  # what the actors read
    policies = with_baseline(policies, config.controller_names, next(iter(envs.values())))
    noise = None
    if "noise-model" in config.detection_modes:
        noise = load_noise_model(config.noise_model) if config.noise_model else default_detector()
    one = len(envs) == 1
    reused = {}  # spec -> (results, timing) of --loop-from, every source read before any work
    if config.loop_from and "yolo" in config.detection_modes:
        for spec, env in envs.items():
            source = pathlib.Path(config.loop_from) / ("" if one else map_dir(spec))
            reused[spec] = reused_loop(config, source, spec, env, digests)
            log(f"from {source}: {', '.join(reused[spec][0]) or 'no controller'} (the same settings and controllers)")
    detector = make_detector(config) if "yolo" in config.detection_modes else None
    out = pathlib.Path(config.out)
    if one:
        spec, env = next(iter(envs.items()))
        return evaluate_map(config, spec, env, policies, digests, detector, noise, out, reused.get(spec), log)
    maps = {}
    for spec, env in envs.items():
        log(f"== {spec} ({env.config.motion} walks)")
        maps[spec] = evaluate_map(config, spec, env, policies, digests, detector, noise, out / map_dir(spec),
                                  reused.get(spec), log)
    summary = {"config": dataclasses.asdict(config), "maps": maps}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    log(f"wrote {out}")
    return summary


def evaluate_map(config: EvalConfig, spec: str, env, policies: dict, digests: dict, detector, noise,
                 out: pathlib.Path, reused: tuple[dict, dict] | None = None, log=print) -> dict:
    """`python -m eval` on one map: its files in `out`, and what its summary.json holds. With
    `reused` (`reused_loop`'s results and timing of an earlier run), those controllers are taken
    from it instead of running again."""
    out.mkdir(parents=True, exist_ok=True)
    summary = {"config": {**dataclasses.asdict(config), "scenario": spec, "motion": env.config.motion,
                          "crowd": env.config.crowd, "observation": env.observation},
               "digests": digests, "controllers": {}, "noise_model": {}}
    loop_results = {}
    if "yolo" in config.detection_modes:
        loop_results, timing = (dict(reused[0]), reused[1]) if reused else ({}, {})
        todo = {k: v for k, v in policies.items() if k not in loop_results}
        if todo:
            ran, timing = with_detector(config, env, todo, detector, out, log)
            loop_results.update(ran)
        loop_results = {k: loop_results[k] for k in policies}
        for name, r in loop_results.items():
            plots.timeseries(out / f"timeseries_{name}.png", name, env.params, r["_episodes"])
        np.savez_compressed(out / "loop_episodes.npz", **{f"{name}.{field}": np.asarray(x) for name, r in
                                                          loop_results.items()
                                                          for field, x in zip(Episodes._fields, r["_episodes"])})
        summary["controllers"] = {k: _public(v) for k, v in loop_results.items()}
        summary["timing"] = timing
        (out / "table.md").write_text(
            f"# Table 2: {config.episodes} episodes per controller, detector in the loop ({spec})\n\n"
            + report.table2(summary["controllers"]))
        plots.trajectories(out / "trajectories.png", env.scenario, env.params,
                           {k: v["_episodes"] for k, v in loop_results.items()})
    model_results = {}
    if "noise-model" in config.detection_modes:
        model_results = with_noise_model(config, env, policies, noise)
        summary["noise_model"] = {k: _public(v) for k, v in model_results.items()}
        if not loop_results:
            (out / "table.md").write_text(
                f"# Table 2: {config.episodes} episodes per controller, noise model ({spec})\n\n"
                + report.table2(summary["noise_model"]))
    summary["intervals"] = {title: report.bootstrap({k: v["_episodes"] for k, v in results.items()}, env.params,
                                                    config.seed, config.resamples)
                            for title, results in (("controllers", loop_results), ("noise_model", model_results))
                            if results}
    if loop_results and summary["noise_model"]:
        ci = summary["intervals"]
        text, data = report.fidelity(summary["controllers"], summary["noise_model"], ci["controllers"],
                                     ci["noise_model"])
        summary["fidelity"] = data
        model_name = config.noise_model or "the shipped noise model"
        (out / "fidelity.md").write_text(
            f"# Noise model against the detector in the loop: {spec}, {env.config.motion} walks\n\n"
            f"{config.episodes} episodes per controller from the same starts (seed {config.seed}); noise model "
            f"{model_name}. Each figure with its episode-level bootstrap 95 % interval ({config.resamples} "
            f"resamples); difference = (model - loop) / |loop|, goal: within 10 %.\n\n" + text)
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
        if any("min_person_m" in m for m in results.values()):  # a crowd: the social metrics too
            lines.append("  controller  following  wrong person  person collisions  closest m  intrusions  "
                         "irregularity rad/m  rms jerk m/s^3")
            for name, m in results.items():
                lines.append(f"  {report.NAMES.get(name, name):10s} {m['following_rate']:9.1%}  "
                             f"{m['wrong_person_share']:12.1%}  {m['person_collisions']:17d}  {m['min_person_m']:9.2f}  "
                             f"{m['intrusion_share']:10.1%}  {m['path_irregularity_rad_per_m']:18.3f}  "
                             f"{m['rms_jerk_mps3']:14.2f}")
        if key in summary.get("intervals", {}):
            lines += report.interval_lines(summary["intervals"][key])
    if "fidelity" in summary:
        r = summary["fidelity"]["_ranking"]
        lines.append(f"fidelity: {r['within']} of {r['figures']} figures within 10 %; ranking by return "
                     f"{report.order(r['loop'])} in the loop, {report.order(r['model'])} under the model")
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
    except (CheckpointError, ScenarioError, NoiseModelError, LoopRunError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted: {config.out} holds only what was written before (summary.json is written last); "
                 f"run it again with --overwrite")
