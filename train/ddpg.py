"""DDPG (and TD3) from the PD or the behaviour-cloned actor (paper Sec. 4.7-4.8, Alg. 2).

`python -m train.ddpg --out runs/ddpg` starts from the PD (a residual actor: the PD's action
plus a learned correction that starts at zero; `--init-actor bc`: the paper's warm start from
behaviour cloning, trained first if OUT/bc does not hold it), trains on many envs at once with
`train.learner`, evaluates periodically (keeping the best actor in OUT/actor, the last in
OUT/final_actor), checkpoints the whole run, and ends with a comparison of the kept actor with
the PD, the baseline and (from BC) the initial actor on the final evaluation episodes. With
--coordinator it is one of several processes of one run (`train.distributed`; `python -m
train.launch` starts them on one machine).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
import time
import traceback

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from jaxnav.env import EnvConfig, make_env, obs_names, observation_of, with_config
from jaxnav.policies import PDGains, make_pd_policy
from jaxnav.scenario import ScenarioError
from jaxnav import baseline, flags, seeds
from train import distributed
from train.distributed import ClusterError
from train.checkpoint import CheckpointError, load_actor, quiet_on_failure, residual_base, save_actor
from train.config import PLACEMENT, DDPGConfig, as_saved_before, differing_field, env_options
from train.evaluate import evaluate
from train.learner import make_learner
from train.scalars import Scalars
from train.networks import Actor

HIDDEN = (30, 30)


class RunError(RuntimeError):
    """A run directory that cannot be started or resumed as asked; the message names it."""


def initial_actor(config: DDPGConfig, out: pathlib.Path, log=print):
    """The actor params the run starts from (paper: the BC actor), where they came from, and the
    residual settings of the actor (`train.checkpoint.residual_base`: None but for a residual one)."""
    if config.init_actor in ("random", "pd"):
        key = jax.random.fold_in(seeds.stream(config.seed, "training"), 1)
        observation = observation_of(config)
        names = obs_names(EnvConfig(**observation))
        residual = None
        if config.init_actor == "pd":
            residual = {"gains": dataclasses.asdict(PDGains.load_or_default(config.pd_gains))}
        actor = Actor(HIDDEN, names, residual_base(residual, observation))
        return actor.init(key, jnp.zeros(len(names))), config.init_actor, residual
    path = _initial_path(config, out)
    if config.init_actor == "bc" and not (path / "network.json").is_file():
        from train.bc import BCConfig
        from train.bc import train as train_bc

        log(f"init_actor: no BC actor in {path}; training one (python -m train.bc --out {path})")
        train_bc(BCConfig(out=str(path), scenario=config.scenario, pd_gains=config.pd_gains, seed=config.seed,
                          crowd=config.crowd, crowd_min=config.crowd_min, **observation_of(config)), log=log)
    try:
        _, params, settings = load_actor(path)
    except CheckpointError as e:
        raise CheckpointError(f"init_actor: {e}") from e
    if tuple(settings["hidden"]) != HIDDEN:
        raise CheckpointError(f"init_actor: {path} has hidden layers {settings['hidden']}, expected {list(HIDDEN)}")
    if settings["observation"] != observation_of(config):
        raise CheckpointError(f"init_actor: {path} reads the observation {settings['observation']}, this run's is "
                              f"{observation_of(config)} (--track, --sectors, --stack); choose another --out or "
                              f"--init-actor")
    return params, str(path), settings.get("residual")


def _initial_path(config: DDPGConfig, out: pathlib.Path) -> pathlib.Path:
    return out / "bc" if config.init_actor == "bc" else pathlib.Path(config.init_actor)


def _check_run_dir(config: DDPGConfig, out: pathlib.Path) -> None:
    """Refuses to overwrite a run, or to resume one with another config, before any work; in a
    run over several processes, also to start without the BC actor (such a run does not train it)."""
    bc = _initial_path(config, out)
    if config.distributed and config.init_actor == "bc" and not (bc / "network.json").is_file():
        raise RunError(f"init_actor: {bc} holds no BC actor, and a run over several processes does not "
                       f"train one: run python -m train.bc --out {bc} first")
    saved = out / "config.json"
    has_run = (out / "checkpoints").is_dir() and any((out / "checkpoints").iterdir())
    if config.resume:
        if not has_run:
            raise RunError(f"resume: {out} has no checkpoint to resume from")
        try:
            before = json.loads(saved.read_text())
        except (OSError, ValueError) as e:
            raise RunError(f"resume: cannot read {saved} ({e})") from e
        now = _config_json(config)
        before = flags.with_defaults(DDPGConfig, as_saved_before(before))
        name = differing_field(before, now, ("resume", "out") + PLACEMENT)  # a run directory may be moved
        if name is not None:
            raise RunError(f"resume: {name} is {now.get(name)!r} here but {before.get(name)!r} in {saved}")
    elif has_run:
        raise RunError(f"out: {out} holds a run already; pass --resume to continue it, or choose another --out")


def _config_json(config: DDPGConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _brief(metrics: dict) -> dict:
    return {"success_rate": metrics["success_rate"], "mean_return": metrics["mean_return"],
            "mean_abs_e_x_px": metrics["mean_abs_e_x_px"], "mean_abs_e_d_m": metrics["mean_abs_e_d_m"]}


def beats(a: dict, b: dict) -> bool:
    """a beats b on the task the learner is given: at least b's success rate and a higher mean
    return (paper Eq. 5-6). The errors are reported beside it: the paper's reward pays +500 for
    |e_x| < 1 px with any |e_d| < 0.1 m, so it asks for centring, not for a distance tighter than
    0.1 m."""
    return a["success_rate"] >= b["success_rate"] and a["mean_return"] > b["mean_return"]


SUCCESS_TIE = 0.01  # success rates this close count as equal when choosing the kept actor


def _better(a: dict, b: dict, reference: dict | None = None) -> bool:
    """Which evaluation keeps its actor. With `reference` (the PD's selection figures): one that
    holds the reference's success rate (within SUCCESS_TIE) beats one that does not, and between
    two that do, the higher return wins (the task `beats` states: success at least the PD's, then
    return). Otherwise, and between two that do not: success first, then return; success rates
    within SUCCESS_TIE (2 of the 200 selection episodes) are a tie, decided by return. With the
    distilled detector, a point of success is often one unlucky episode, while the return
    tells centring and distance apart."""
    if reference is not None:
        holds_a, holds_b = (x["success_rate"] >= reference["success_rate"] - SUCCESS_TIE for x in (a, b))
        if holds_a != holds_b:
            return holds_a
        if holds_a:
            return a["mean_return"] > b["mean_return"]
    if abs(a["success_rate"] - b["success_rate"]) > SUCCESS_TIE:
        return a["success_rate"] > b["success_rate"]
    return a["mean_return"] > b["mean_return"]


def kept_better(a: dict, b: dict, reference: dict) -> bool:
    """Which selection evaluation keeps its actor, each a dict crowd size -> figures (the final
    comparison's sizes): one that holds the PD's success rate (`reference`, within SUCCESS_TIE) at
    every size beats one that does not; between two that do, the higher return summed over the
    sizes wins (the verdict of the final comparison: success at least the PD's at each size,
    then return); between two that do not, `_better` on the means over the sizes."""
    holds_a, holds_b = (all(x[k]["success_rate"] >= reference[k]["success_rate"] - SUCCESS_TIE for k in reference)
                        for x in (a, b))
    if holds_a != holds_b:
        return holds_a
    if holds_a:
        return sum(a[k]["mean_return"] for k in a) > sum(b[k]["mean_return"] for k in b)
    mean = lambda x: {m: sum(x[k][m] for k in x) / len(x) for m in ("success_rate", "mean_return")}  # noqa: E731
    return _better(mean(a), mean(b))


def _sizes(ev: dict) -> str:
    """Selection figures per crowd size, for the log."""
    return ", ".join(f"{'alone' if k == '0' else k + ' others'} {r['success_rate']:.1%} {r['mean_return']:.0f}"
                     for k, r in ev.items())


def _bar(fraction: float, width: int = 24) -> str:
    done = int(round(width * min(max(fraction, 0.0), 1.0)))
    return "[" + "#" * done + "." * (width - done) + "]"


def train(config: DDPGConfig, log=print) -> dict:
    """The whole of `python -m train.ddpg`; returns the final comparison (also in OUT/report.json).

    The host loop below only logs, evaluates and checkpoints between jitted calls; collection,
    replay and updates run inside `train.learner`.
    """
    out = pathlib.Path(config.out).resolve()
    distributed.join(config.coordinator, config.num_processes, config.process_id,  # before JAX computes anything
                     config.cluster_timeout_s)
    primary = jax.process_index() == 0  # evaluates, logs and writes all but the checkpoints
    log = log if primary else (lambda line: None)
    problem = ""
    try:
        _check_run_dir(config, out)
    except RunError as e:
        if jax.process_count() == 1:
            raise
        problem = str(e)
    distributed.agree(config, problem)  # every process the same flags, none with a problem
    mesh = distributed.mesh(config.shards)
    env = make_env(config.scenario, **env_options(config))
    per_crowd = {k: with_config(env, crowd=k, crowd_min=None) for k in config.final_crowds}  # the training maps'
    final_envs = _final_envs(config, per_crowd)
    pd = make_pd_policy(env.params, PDGains.load_or_default(config.pd_gains))
    out.mkdir(parents=True, exist_ok=True)
    actor_params, actor_source, residual = initial_actor(config, out, log)
    if primary:
        (out / "config.json").write_text(json.dumps(_config_json(config), indent=1) + "\n")

    learner = make_learner(config, env, mesh, HIDDEN, residual_base(residual, env.observation))

    def apply_actor(params, obs, key):
        """The actor as a params-taking policy: periodic evaluations share one compiled run."""
        return learner.actor.apply(params, obs)

    controllers = one_run(env, pd, apply_actor)
    template = jax.device_get(actor_params)  # the actor's params where a branch ignores them

    manager = ocp.CheckpointManager(out / "checkpoints", options=ocp.CheckpointManagerOptions(
        max_to_keep=2, enable_async_checkpointing=False))
    metrics_file = out / "metrics.jsonl"

    def select(policy, params=None) -> dict:
        """The selection evaluation at each crowd size of the final comparison."""
        return {str(k): _brief(evaluate(e, policy, config.eval_episodes, config.seed, purpose="selection",
                                        params=params)) for k, e in per_crowd.items()}

    pd_reference = select(controllers, (np.int32(PD_RUN), template)) if primary else None

    if config.resume:
        step = manager.latest_step()
        try:
            with quiet_on_failure():  # tensorstore's stray tracebacks after a failed read
                restored = manager.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(learner.abstract), host=ocp.args.JsonRestore()))
        except Exception as e:  # orbax raises several kinds for missing or damaged files
            reason = str(e).splitlines()[0][:200] if str(e) else ""  # not the TensorStore spec that follows
            raise CheckpointError(f"{out / 'checkpoints' / str(step)}: cannot restore the run "
                                  f"({type(e).__name__}: {reason})") from None
        state, host = restored.state, dict(restored.host)
        if host["best"] is not None and "eval" not in host["best"]:  # saved before selection per crowd size
            host["best"] = {"call": host["best"]["call"], "env_steps": host["best"]["env_steps"],
                            "eval": {str(config.crowd): _brief(host["best"])}}
        if primary:
            lines = metrics_file.read_text().splitlines()[: host["metrics_lines"]] if metrics_file.exists() else []
            metrics_file.write_text("".join(line + "\n" for line in lines))
        log(f"resumed {out} at call {host['call']} of {config.num_calls} ({int(state.env_steps):,} env-steps)")
    else:
        state = learner.prefill(learner.init(seeds.stream(config.seed, "training"), actor_params))
        host = {"call": 0, "metrics_lines": 0, "elapsed_s": 0.0, "best": None, "beat_pd": None}
        if primary:
            metrics_file.write_text("")
        _save(manager, state, host)
        processes = f" of {jax.process_count()} processes" if jax.process_count() > 1 else ""
        log(f"train.ddpg: {config.num_envs} envs in {config.shards} shards on {mesh.devices.size} device(s)"
            f"{processes} ({jax.devices()[0].platform}), actor from {actor_source}; "
            f"prefilled {int(state.env_steps):,} transitions")
    if primary:
        log(f"PD on the {config.eval_episodes} selection episodes (seed {config.seed}): {_sizes(pd_reference)}")

    scalars = Scalars(out / "tensorboard", config.tensorboard and primary, purge_step=int(state.env_steps) if config.resume else None)
    eval_calls, checkpoint_calls = config.every(config.eval_every), config.every(config.checkpoint_every)
    t_session = time.perf_counter()
    elapsed0 = host["elapsed_s"]
    for call in range(host["call"] + 1, config.num_calls + 1):
        t0 = time.perf_counter()
        state, m = learner.run(state)
        m = jax.device_get(m)
        seconds = time.perf_counter() - t0
        if not m.finite:
            last = manager.latest_step()
            raise FloatingPointError(
                f"train.ddpg: a loss or parameter became NaN or infinite in call {call} "
                f"(critic loss {float(m.critic_loss)}, actor loss {float(m.actor_loss)}); stopped. The last "
                f"good checkpoint is {out / 'checkpoints' / str(last)} (call {last}); lower the learning "
                f"rates or the reward scale and start a new run")
        elapsed = elapsed0 + time.perf_counter() - t_session
        env_steps = int(state.env_steps)
        row = {"call": call, "env_steps": env_steps, "updates": call * config.steps_per_call * config.updates_per_step,
               "critic_loss": float(m.critic_loss), "actor_loss": float(m.actor_loss), "q": float(m.q),
               "episodes": int(m.episodes),
               "train_success_rate": float(m.successes / m.episodes) if m.episodes else None,
               "train_mean_return": float(m.return_sum / m.episodes) if m.episodes else None,
               "env_steps_per_s": config.env_steps_per_call / seconds,
               "updates_per_s": config.steps_per_call * config.updates_per_step / seconds,
               "elapsed_s": round(elapsed, 2)}
        line = (f"{_bar(call / config.num_calls)} {env_steps / 1e6:6.2f}M env-steps  "
                f"{row['env_steps_per_s'] / 1e3:5.0f}k steps/s  {row['updates_per_s']:5.0f} upd/s  "
                f"critic {row['critic_loss']:.4f}  Q {row['q']:7.2f}  "
                f"episodes {row['episodes']:4d} success {row['train_success_rate'] or 0:.0%}  {elapsed:5.0f} s")
        if primary and (call % eval_calls == 0 or call == config.num_calls):
            ev = select(controllers, (np.int32(ACTOR_RUN), jax.device_get(state.agent.actor)))
            row["eval"] = ev
            line += f"  | eval {_sizes(ev)}"
            if host["best"] is None or kept_better(ev, host["best"]["eval"], pd_reference):
                save_actor(out / "actor", jax.device_get(state.agent.actor), HIDDEN,
                           {"trained_by": "train.ddpg", "call": call, "env_steps": env_steps, "eval": ev,
                            "crowd": config.crowd},
                           env.observation, residual)
                host["best"] = {"call": call, "env_steps": env_steps, "eval": ev}
                line += "  (kept)"
            if host["beat_pd"] is None and all(beats(ev[k], pd_reference[k]) for k in ev):
                host["beat_pd"] = {"call": call, "env_steps": env_steps, "elapsed_s": round(elapsed, 1)}
                line += "  beats PD"
        log(line)
        if primary:
            with metrics_file.open("a") as f:
                f.write(json.dumps(row) + "\n")
        scalars.add(row, env_steps, skip=("env_steps",))
        host.update(call=call, metrics_lines=host["metrics_lines"] + 1, elapsed_s=elapsed)
        if call % checkpoint_calls == 0 or call == config.num_calls:
            _save(manager, state, host)
    manager.close()
    scalars.close()
    report = {}
    if primary:
        save_actor(out / "final_actor", jax.device_get(state.agent.actor), HIDDEN,
                   {"trained_by": "train.ddpg", "call": config.num_calls, "env_steps": int(state.env_steps),
                    "crowd": config.crowd},
                   env.observation, residual)
        report = _final_report(config, final_envs, controllers, out, host, actor_source, log)
    distributed.barrier("train.ddpg: the final comparison")  # the others leave when process 0 has written it
    return report


def _save(manager, state, host) -> None:
    manager.save(host["call"], args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                        host=ocp.args.JsonSave(host)), force=True)
    manager.wait_until_finished()


PD_RUN, ACTOR_RUN, BASELINE_RUN = 0, 1, 2  # the branches of one_run's policy


def one_run(env, pd, apply_actor):
    """One params-taking policy for the PD, the actor (`apply_actor(params, obs, key)`) and,
    where `env` observes what it needs, the baseline: its params are (the branch: PD_RUN,
    ACTOR_RUN or BASELINE_RUN, the actor's params). Controllers evaluated on one env then share
    one compiled run: XLA compiles the env's step once per env instead of once per controller
    (about 15 s each among others on this CPU)."""
    branches = [lambda actor, obs, key: pd(obs, key), apply_actor]
    if _reads_baselines_observation(env):
        base = baseline.make_baseline(env)
        branches.append(lambda actor, obs, key: base(obs, key))

    def policy(params, obs, key):
        which, actor = params
        return jax.lax.switch(which, branches, actor, obs, key)

    return policy


def _reads_baselines_observation(env) -> bool:
    """Whether `env` observes what jaxnav.baseline is run with (baseline.OBSERVATION)."""
    return all(env.observation[name] == v for name, v in baseline.OBSERVATION.items())


def _final_envs(config: DDPGConfig, per_crowd: dict) -> dict:
    """Crowd size -> (the actor's env, the baseline's) of the final comparison: the actor's
    observation, and jaxnav.baseline's where it differs; the maps of `config.final_scenario`
    built once, or with '' the training maps' envs `per_crowd` (the selection's, so that the
    PD's and the actor's compiled runs are shared with it); {} where the comparison is skipped."""
    if config.final_episodes == 0:
        return {}
    if config.final_scenario:
        base = make_env(config.final_scenario, **observation_of(config))
        per_crowd = {k: with_config(base, crowd=k, crowd_min=None) for k in config.final_crowds}
    return {k: (mine, mine if _reads_baselines_observation(mine) else with_config(mine, stack=1, **baseline.OBSERVATION))
            for k, mine in per_crowd.items()}


def _crowd_name(k: int) -> str:
    return "alone" if k == 0 else f"among {k} others"


def _final_report(config: DDPGConfig, envs: dict, controllers, out: pathlib.Path, host: dict, actor_source: str,
                  log) -> dict:
    """The kept actor beside the PD, the baseline and the initial (BC) actor on the final
    evaluation episodes (on `config.final_scenario`, by default the held-out maps), once per
    crowd size of `config.final_crowds`. It beats the PD where it beats both the PD and the
    baseline (`beats`) at every one of them. They share one compiled run per crowd size
    (`controllers`, `one_run`'s policy), the baseline too where it reads the actor's env."""
    report = {"config": _config_json(config), "kept": host["best"], "beat_pd": host["beat_pd"],
              "training_s": round(host["elapsed_s"], 1)}
    if config.final_episodes == 0:
        (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
        return report
    # On the host, as the selection passes them: committed device arrays would compile its runs again.
    kept = jax.device_get(load_actor(out / "actor")[1])
    initial = None if actor_source in ("random", "pd") else jax.device_get(load_actor(actor_source)[1])
    rl_name = "DDPG" if not config.twin_critics else "TD3"
    where = config.final_scenario or config.scenario
    log(f"final comparison on {where}, {config.final_episodes} evaluation episodes (seed 0) per crowd size:")
    log(f"  {'controller':<14}{'success':>9}{'return':>10}{'mean |e_x| px':>15}{'mean |e_d| m':>14}"
        f"{'rms e_x px':>12}{'rms e_d m':>11}")
    finals, verdicts = {}, {}
    for k, (env, baseline_env) in envs.items():
        runs = {"PD": (env, controllers, (np.int32(PD_RUN), kept))}
        if baseline_env is env:
            runs["baseline"] = (env, controllers, (np.int32(BASELINE_RUN), kept))
        else:
            runs["baseline"] = (baseline_env, baseline.make_baseline(baseline_env), None)
        if initial is not None:
            runs["BC" if config.init_actor == "bc" else "initial actor"] = (env, controllers, (np.int32(ACTOR_RUN), initial))
        runs[rl_name] = (env, controllers, (np.int32(ACTOR_RUN), kept))
        results = {name: evaluate(e, p, config.final_episodes, seed=0, params=a) for name, (e, p, a) in runs.items()}
        log(f"  {_crowd_name(k)}:")
        for name, r in results.items():
            log(f"  {name:<14}{r['success_rate']:>9.1%}{r['mean_return']:>10.0f}{r['mean_abs_e_x_px']:>15.3f}"
                f"{r['mean_abs_e_d_m']:>14.4f}{r['rms_e_x_px']:>12.3f}{r['rms_e_d_m']:>11.4f}")
        rl = results[rl_name]
        verdicts[k] = {name: beats(rl, r) for name, r in results.items() if name != rl_name}
        log("    " + ", ".join(f"beats {name}: {'yes' if v else 'no'}" for name, v in verdicts[k].items()))
        finals[k] = results
    overall = all(v["PD"] and v["baseline"] for v in verdicts.values())
    sizes = ", ".join(map(str, config.final_crowds))
    log(f"  beats PD: {'yes' if overall else 'no'} (the PD and the baseline at each of {sizes} others)")
    if host["beat_pd"]:
        b = host["beat_pd"]
        log(f"  first beat the PD (periodic evaluation) at {b['env_steps']:,} env-steps, {b['elapsed_s']:.0f} s")
    report.update(beats_pd=overall, beats={str(k): v for k, v in verdicts.items()},
                  final={str(k): r for k, r in finals.items()})
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    return report


def parse_config(argv=None) -> DDPGConfig:
    """`DDPGConfig` from command-line flags; a bad value exits with the field's name."""
    return flags.parse(DDPGConfig, argv, "python -m train.ddpg", __doc__.splitlines()[0])


def main(argv=None) -> None:
    config = parse_config(argv)
    try:
        train(config)
    except (RunError, CheckpointError, ScenarioError, ClusterError, FloatingPointError, ValueError) as e:
        _stop(config, f"error: {e}")
    except KeyboardInterrupt:
        _stop(config, f"interrupted: {config.out}/checkpoints keeps the run's last checkpoint (one every "
                      f"{config.checkpoint_every:,} env-steps); continue it with the same flags and --resume")
    except Exception:
        if not config.distributed:
            raise
        traceback.print_exc()
        _stop(config, "error: see the traceback above")


def _stop(config: DDPGConfig, message: str) -> None:
    """Ends the command with `message`. A process of a run over several processes names itself
    and ends at once (os._exit): a normal exit would wait at JAX's shutdown barrier for the
    others, which may wait in a collective for this one; the coordination service stops them
    within --cluster-timeout-s (python -m train.launch at once)."""
    if not (config.distributed and jax.process_count() > 1):
        sys.exit(message)
    print(f"process {jax.process_index()} of {jax.process_count()}: {message}", file=sys.stderr, flush=True)
    os._exit(1)


if __name__ == "__main__":
    main(sys.argv[1:])
