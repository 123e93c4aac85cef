"""train.ddpg: config and CLI errors, a learning test, resume, the 2-device run, the NaN guard."""

import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import with_devices
from train import ddpg
from train.checkpoint import load_actor
from train.config import DDPGConfig

# The paper's task: one person, the six numbers (the main job's default trains among others, on more).
PAPER = dict(crowd=0, final_crowds=(0,), track=False, sectors=0)
# A run small enough for a test: 3 calls of 10 steps of 16 envs, checkpoints after every call.
TINY = dict(PAPER, scenario="paper", final_scenario="", init_actor="random", num_envs=16, shards=2, steps_per_call=10,
            updates_per_step=2, batch_size=16,
            buffer_size=2000, learning_starts=64, total_env_steps=480, critic_warmup=5, eval_episodes=4,
            eval_every=320, checkpoint_every=160, final_episodes=0)


def _tiny(tmp_path, name, **changes):
    return DDPGConfig(out=str(tmp_path / name), **{**TINY, **changes})


def _flags(config: DDPGConfig) -> list[str]:
    """`config` as the command-line flags of python -m train.ddpg."""
    out = []
    for field in dataclasses.fields(config):
        value, name = getattr(config, field.name), "--" + field.name.replace("_", "-")
        if isinstance(value, bool):
            out.append(name if value else "--no-" + name[2:])
        else:
            out += [name, *map(str, value)] if isinstance(value, tuple) else [name, str(value)]
    return out


LAUNCH = [sys.executable, "-m", "train.launch", "--processes", "2", "--"]  # then python -m train.ddpg's flags


def _params(path):
    return jax.tree.leaves(load_actor(path)[1])


@pytest.mark.parametrize("field, value, match", [
    ("num_envs", 0, "num_envs: expected a positive integer"),
    ("batch_size", 15, r"batch_size: expected a multiple of shards \(2\)"),
    ("gamma", 1.0, r"gamma: expected a number in \[0, 1\)"),
    ("tau", 0.0, "tau: expected a number in"),
    ("ou_sigma", (0.2, -0.1), "ou_sigma: expected non-negative values"),
    ("ou_theta", (0.2,), "ou_theta: expected two finite numbers"),
    ("learning_starts", 10**7, "learning_starts: expected at most buffer_size"),
    ("actor_lr", float("nan"), "actor_lr: expected a positive number"),
    ("crowd_min", 9, r"crowd_min: expected at most crowd \(8\)"),
    ("final_crowds", (4, 4), r"final_crowds: expected each number once"),
    ("final_crowds", (), r"final_crowds: expected one or more numbers of others in \[0, 64\]"),
    ("sectors", 65, r"sectors: expected an integer in \[0, 64\]"),
    ("stack", 0, r"stack: expected an integer in \[1, 32\]"),
    ("anchor", -0.1, "anchor: expected a non-negative number"),
    ("critic_hidden", (64, 0), "critic_hidden: expected one or more positive layer widths"),
    ("critic_hidden", (), "critic_hidden: expected one or more positive layer widths"),
])
def test_bad_config_names_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        DDPGConfig(**{field: value})


@pytest.mark.parametrize("fields, match", [
    (dict(coordinator="127.0.0.1:1234", num_processes=4), r"shards: expected a multiple of num_processes \(4\)"),
    (dict(coordinator="127.0.0.1:1234", num_processes=2, process_id=2), r"process_id: expected a number below num_proc"),
    (dict(coordinator="127.0.0.1", num_processes=2), "coordinator: expected HOST:PORT, 'auto' or ''"),
    (dict(coordinator="host:99999", num_processes=2), "coordinator: expected HOST:PORT"),
    (dict(num_processes=2), "num_processes: expected 1 without --coordinator HOST:PORT, got 2"),
    (dict(coordinator="auto", process_id=1), r"process_id: expected 0 without --coordinator HOST:PORT \(it comes from"),
    (dict(coordinator="127.0.0.1:1234", num_processes=2, cluster_timeout_s=0), "cluster_timeout_s: expected a positive"),
])
def test_bad_placement_names_the_field(fields, match):
    with pytest.raises(ValueError, match=match):
        DDPGConfig(**fields)


def test_cli_parses_every_field_and_rejects_bad_values(capsys):
    config = ddpg.parse_config(["--num-envs", "64", "--ou-sigma", "0.1", "0.2", "--twin-critics",
                                "--target-noise", "0.2", "--policy-delay", "2"])
    assert config == DDPGConfig(num_envs=64, ou_sigma=(0.1, 0.2), twin_critics=True, target_noise=0.2, policy_delay=2)
    with pytest.raises(SystemExit):
        ddpg.parse_config(["--batch-size", "63"])
    assert "batch_size: expected a multiple of shards" in capsys.readouterr().err


def test_every_config_field_is_a_flag(capsys):
    with pytest.raises(SystemExit):
        ddpg.parse_config(["--help"])
    text = capsys.readouterr().out
    for field in dataclasses.fields(DDPGConfig):
        assert "--" + field.name.replace("_", "-") in text, field.name


def _learner(env, config):
    from jax.sharding import Mesh

    from train.learner import AXIS, make_learner

    return make_learner(config, env, Mesh(jax.devices()[:1], (AXIS,)))


@pytest.mark.parametrize("td3, calls", [(False, 4), pytest.param(True, 12, marks=pytest.mark.slow)], ids=["ddpg", "td3"])
def test_learning_on_an_easy_setting(ideal_env, td3, calls):
    """From a random actor, a short run learns to follow with the ideal detector: the random
    actor never finishes an episode of the paper scenario; after 200k env-steps (4 calls) most
    episodes succeed and earn more than its episodes (in our runs of 2026-12-24 all 64 succeed
    from 2 calls on, and their mean return, below the random actor's at 2 and 3 calls, is above
    it from 4 on, -882 against 11232 in the suite's XLA flags). TD3 is the same run
    with its three switches on; its delayed actor learns later (all 64 episodes succeed from 10
    calls on in our runs, none at 8), so it gets 12."""
    from train.evaluate import evaluate

    switches = dict(twin_critics=True, target_noise=0.2, policy_delay=2) if td3 else {}
    config = DDPGConfig(scenario="paper", anchor=0.0, init_actor="random", num_envs=256, steps_per_call=200,
                        updates_per_step=4, batch_size=256,
                        buffer_size=200_000, learning_starts=5000, critic_warmup=500, actor_lr=1e-3, critic_lr=1e-3,
                        tau=0.005, ou_sigma=(0.05, 0.1), **switches)
    learner = _learner(ideal_env, config)
    params = learner.actor.init(jax.random.key(3), jnp.zeros(6))
    policy = lambda p, obs, key: learner.actor.apply(p, obs)  # noqa: E731
    before = evaluate(ideal_env, policy, 64, purpose="selection", params=params)
    state = learner.prefill(learner.init(jax.random.key(0), params))
    for _ in range(calls):
        state, metrics = learner.run(state)
        assert bool(metrics.finite)
    after = evaluate(ideal_env, policy, 64, purpose="selection", params=state.agent.actor)
    assert before["success_rate"] == 0.0
    assert after["success_rate"] >= 0.5, after["success_rate"]
    assert after["mean_return"] > before["mean_return"]


def test_td3_updates_the_actor_and_the_targets_every_policy_delay_updates_after_the_warmup(env):
    config = DDPGConfig(**{**TINY, "steps_per_call": 1, "updates_per_step": 1, "critic_warmup": 2}, twin_critics=True,
                        target_noise=0.2, policy_delay=2)
    learner = _learner(env, config)
    state = learner.prefill(learner.init(jax.random.key(0), learner.actor.init(jax.random.key(1), jnp.zeros(6))))
    assert jax.tree.leaves(state.agent.critic)[0].shape[0] == 2  # twin critics, stacked

    def changed(a, b):
        return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    seen = []
    for _ in range(6):
        before = jax.device_get(state.agent)
        state, _ = learner.run(state)
        after = jax.device_get(state.agent)
        assert changed(before.critic, after.critic)  # the critics learn on every update
        seen.append((changed(before.actor, after.actor), changed(before.target_actor, after.target_actor),
                     changed(before.target_critic, after.target_critic)))
    # Updates 0..5: targets on the even ones; the actor on the even ones from update 2 (warm-up).
    # At update 0 the target actor moves towards an actor equal to it: no expectation there.
    seen[0] = (seen[0][0], None, seen[0][2])
    assert seen == [(False, None, True), (False, False, False), (True, True, True), (False, False, False),
                    (True, True, True), (False, False, False)]


@pytest.mark.slow
def test_anchor_keeps_the_actor_near_its_initial_actions(env):
    """Same run, same critic, with and without the pull toward the initial actor: the anchored
    actor's actions on the replayed observations stay closer to the initial actor's."""
    def distance(anchor):
        config = DDPGConfig(**{**TINY, "critic_warmup": 0, "actor_lr": 1e-2}, anchor=anchor)
        learner = _learner(env, config)
        params = learner.actor.init(jax.random.key(1), jnp.zeros(6))
        state = learner.prefill(learner.init(jax.random.key(0), params))
        for _ in range(3):
            state, _ = learner.run(state)
        obs = state.shards.replay.data.obs.reshape(-1, 6)[:500]
        np.testing.assert_array_equal(jax.tree.leaves(state.agent.anchor)[0], jax.tree.leaves(params)[0])
        return float(jnp.mean(jnp.sum((learner.actor.apply(state.agent.actor, obs)
                                       - learner.actor.apply(params, obs)) ** 2, -1)))

    free, anchored = distance(0.0), distance(100.0)
    assert free > 1e-4
    assert anchored < 0.3 * free, (anchored, free)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The directory of a TINY run that nothing interrupted."""
    config = _tiny(tmp_path_factory.mktemp("runs"), "whole")
    ddpg.train(config, log=lambda line: None)
    return pathlib.Path(config.out)


@pytest.mark.xdist_group("whole")
def test_tensorboard_holds_the_metrics_rows(whole):
    from conftest import read_scalars

    rows = [json.loads(x) for x in (whole / "metrics.jsonl").read_text().splitlines()]
    scalars = read_scalars(whole / "tensorboard")
    assert scalars["critic_loss"] == [(r["env_steps"], pytest.approx(r["critic_loss"])) for r in rows]
    assert [s for s, _ in scalars["eval/0/success_rate"]] == [r["env_steps"] for r in rows if "eval" in r]


@pytest.mark.xdist_group("whole")  # one worker builds the shared run
def test_resumed_run_ends_where_an_uninterrupted_one_does(tmp_path, whole):
    cut = _tiny(tmp_path, "cut")

    progress = []

    def interrupt(line):  # killed while it logs the third call: calls 1 and 2 are checkpointed
        progress.append(line[:1] == "[")
        if sum(progress) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ddpg.train(cut, log=interrupt)
    assert len((tmp_path / "cut" / "metrics.jsonl").read_text().splitlines()) == 2
    with pytest.raises(ddpg.RunError, match="holds a run already"):
        ddpg.train(cut, log=lambda line: None)
    with pytest.raises(ddpg.RunError, match="updates_per_step is 3 here but 2"):
        ddpg.train(dataclasses.replace(cut, resume=True, updates_per_step=3), log=lambda line: None)
    saved = tmp_path / "cut" / "config.json"
    older = json.loads(saved.read_text())
    del older["crowd"]  # as a run from before --crowd existed wrote it: it ran without others
    saved.write_text(json.dumps(older))
    with pytest.raises(ddpg.RunError, match="crowd is 2 here but 0"):
        ddpg.train(dataclasses.replace(cut, resume=True, crowd=2), log=lambda line: None)
    written = saved.read_text()
    saved.write_text(json.dumps({k: v for k, v in older.items() if k != "critic_hidden"}))  # before --critic-hidden
    with pytest.raises(ddpg.RunError, match=r"critic_hidden is \[128, 128\] here but \[30, 30\]"):
        ddpg.train(dataclasses.replace(cut, resume=True), log=lambda line: None)
    saved.write_text(written)
    moved = tmp_path / "moved"  # a run directory moved elsewhere resumes there
    (tmp_path / "cut").rename(moved)
    cut = dataclasses.replace(cut, out=str(moved))
    lines = []
    ddpg.train(dataclasses.replace(cut, resume=True), log=lines.append)
    assert lines[0].startswith("resumed") and "call 2 of 3" in lines[0]

    for a, b in zip(_params(whole / "final_actor"), _params(moved / "final_actor")):
        np.testing.assert_array_equal(a, b)
    rows = lambda path: [json.loads(x) for x in (path / "metrics.jsonl").read_text().splitlines()]  # noqa: E731
    keys = ("env_steps", "critic_loss", "actor_loss", "q", "episodes", "train_mean_return", "eval")
    assert [[r.get(k) for k in keys] for r in rows(whole)] == [[r.get(k) for k in keys] for r in rows(moved)]
    # A damaged checkpoint is named in one line, without TensorStore's spec and tracebacks.
    last = max((moved / "checkpoints").iterdir(), key=lambda d: int(d.name) if d.name.isdigit() else -1)
    biggest = max((f for f in last.rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])
    with pytest.raises(ddpg.CheckpointError, match=rf"{last}: cannot restore the run") as failure:
        ddpg.train(dataclasses.replace(cut, resume=True), log=lambda line: None)
    assert "\n" not in str(failure.value) and len(str(failure.value)) < 500


@pytest.mark.slow  # 227 s in a suite run on 2026-12-18; the 2-process run below all-reduces over 2 devices too
@pytest.mark.xdist_group("whole")
def test_two_devices_give_the_one_device_result(tmp_path, whole):
    assert len(jax.devices()) == 1
    two = _tiny(tmp_path, "two")
    code = (f"import jax; from train import ddpg; from train.config import DDPGConfig; "
            f"assert len(jax.devices()) == 2; "
            f"ddpg.train(DDPGConfig(**{dataclasses.asdict(two)!r}), log=lambda line: None)")
    subprocess.run([sys.executable, "-c", code], check=True, env=with_devices(2), timeout=600)
    for a, b in zip(_params(whole / "final_actor"), _params(tmp_path / "two" / "final_actor")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


@pytest.mark.slow  # 77 s in a suite run on 2026-12-24; test_parallel steps the same episodes on two devices
@pytest.mark.xdist_group("whole")
def test_two_processes_give_the_one_process_result(tmp_path, whole):
    """The issue's test: train.launch's 2 processes of 1 device each (gloo collectives) against
    the 1-process run; only process 0 writes the run's files, and the others wait for its final
    comparison."""
    two = _tiny(tmp_path, "processes", final_episodes=4)
    out = subprocess.run(LAUNCH + _flags(two), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "16 envs in 2 shards on 2 device(s) of 2 processes" in out.stdout
    assert "[process 1]" not in out.stdout  # the other process logs nothing
    assert "final comparison on paper, 4 evaluation episodes" in out.stdout
    for a, b in zip(_params(whole / "final_actor"), _params(tmp_path / "processes" / "final_actor")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    rows = [json.loads(x) for x in (tmp_path / "processes" / "metrics.jsonl").read_text().splitlines()]
    assert [(r["env_steps"], r["episodes"]) for r in rows] == [
        (r["env_steps"], r["episodes"]) for r in map(json.loads, (whole / "metrics.jsonl").read_text().splitlines())]


@pytest.mark.slow  # 352 s in a suite run on 2026-12-18 (two launches); one process's resumption is in the suite
@pytest.mark.xdist_group("whole")
def test_a_run_over_two_processes_resumes_after_one_is_killed(tmp_path, whole):
    config = _tiny(tmp_path, "cut")
    run = subprocess.Popen(LAUNCH + _flags(config), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids, deadline = None, time.monotonic() + 300
    while pids is None and time.monotonic() < deadline:
        line = run.stderr.readline()
        if line.startswith("train.launch:"):
            pids = [int(p) for p in line.split("(pids ")[1].rstrip(")\n").split(", ")]
    while not (tmp_path / "cut" / "checkpoints" / "1").is_dir() and run.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(pids[1], signal.SIGKILL)  # process 0 is then in call 2 or evaluating after it
    _, err = run.communicate(timeout=120)
    assert run.returncode != 0, "the run ended before the kill"
    assert "train.launch: process 1 of 2 failed (killed by SIGKILL)" in err, err[-2000:]
    done = max(int(p.name) for p in (tmp_path / "cut" / "checkpoints").iterdir() if p.name.isdigit())
    assert 1 <= done < 3

    out = subprocess.run(LAUNCH + _flags(dataclasses.replace(config, resume=True)), capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith(f"resumed {tmp_path / 'cut'} at call {done} of 3")
    for a, b in zip(_params(whole / "final_actor"), _params(tmp_path / "cut" / "final_actor")):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    """...and --no-tensorboard writes no events (the writer would have made its folder at the start)."""
    config = _tiny(tmp_path, "nan", critic_lr=1e30, actor_lr=1e30, critic_warmup=0, tensorboard=False)
    with pytest.raises(FloatingPointError, match=r"NaN or infinite in call 1 .*last good checkpoint is .*checkpoints/0"):
        ddpg.train(config, log=lambda line: None)
    assert sorted(p.name for p in (tmp_path / "nan" / "checkpoints").iterdir() if p.name.isdigit()) == ["0"]
    assert (tmp_path / "nan" / "metrics.jsonl").is_file() and not (tmp_path / "nan" / "tensorboard").exists()


def test_missing_init_actor_is_reported_by_path(tmp_path):
    with pytest.raises(ddpg.CheckpointError, match="init_actor: .*nowhere.*not a checkpoint"):
        ddpg.train(_tiny(tmp_path, "x", init_actor=str(tmp_path / "nowhere")), log=lambda line: None)


@pytest.mark.slow
def test_the_default_config_keeps_the_bc_actors_success(tmp_path, env):
    """The paper's Table 1 settings (every default but the length): from the BC actor, 8 calls
    (2M env-steps) keep every loss finite, and the last actor's selection evaluation succeeds at
    least as often as the BC actor it started from."""
    from train.evaluate import evaluate

    config = DDPGConfig(out=str(tmp_path / "default"), scenario="paper", final_scenario="", anchor=0.0, init_actor="bc",
                        total_env_steps=2_048_000, eval_every=2_048_000, final_episodes=0, **PAPER)
    ddpg.train(config, log=lambda line: None)
    rows = [json.loads(x) for x in (tmp_path / "default" / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 8 and all(np.isfinite([r["critic_loss"], r["actor_loss"], r["q"]]).all() for r in rows)
    bc = evaluate(env, load_actor(tmp_path / "default" / "bc")[0], config.eval_episodes, purpose="selection")
    assert rows[-1]["eval"]["0"]["success_rate"] >= bc["success_rate"], (rows[-1]["eval"], bc)


def test_the_kept_actor_is_chosen_by_return_when_success_rates_tie_or_hold_the_pds():
    from train.ddpg import _better

    kept = {"success_rate": 0.995, "mean_return": 1590.0}
    assert _better({"success_rate": 0.99, "mean_return": 16795.0}, kept)  # one episode less: a tie
    assert not _better({"success_rate": 0.97, "mean_return": 16795.0}, kept)  # 5 episodes less: worse
    assert _better({"success_rate": 1.0, "mean_return": 0.0}, {"success_rate": 0.98, "mean_return": 9e4})
    # Beside the PD's figures: holding its success (within the tie) comes first, then return.
    pd = {"success_rate": 0.84, "mean_return": 10000.0}
    early = {"success_rate": 0.85, "mean_return": -961.0}  # a degenerate actor that succeeds a point more
    late = {"success_rate": 0.835, "mean_return": 10803.0}
    assert _better(late, early, pd) and not _better(early, late, pd)
    assert not _better(late, early)  # without the reference: success first
    assert _better({"success_rate": 0.84, "mean_return": 0.0}, {"success_rate": 0.80, "mean_return": 9e4}, pd)
    assert _better({"success_rate": 0.80, "mean_return": 0.0}, {"success_rate": 0.70, "mean_return": 9e4}, pd)


def test_the_kept_actor_holds_the_pds_success_at_every_crowd_size_then_has_the_higher_return():
    from train.ddpg import kept_better

    def at(*pairs):
        return {k: {"success_rate": s, "mean_return": r} for k, (s, r) in zip(("0", "4"), pairs)}

    pd = at((0.88, 8000.0), (0.36, 3700.0))
    holds, richer = at((0.88, 9000.0), (0.36, 4000.0)), at((0.89, 12000.0), (0.34, 5000.0))  # 2 points short at 4
    assert kept_better(holds, richer, pd) and not kept_better(richer, holds, pd)
    assert kept_better(at((0.88, 9000.0), (0.355, 4100.0)), holds, pd)  # within the tie: return decides
    assert kept_better(at((0.90, 0.0), (0.30, 0.0)), at((0.80, 9e4), (0.30, 9e4)), pd)  # neither holds: success first


def test_the_prefill_and_the_calls_run_one_compiled_program_and_a_longer_prefill_begins_as_a_shorter_one(env):
    """The prefill is the call's program with no updates, so it compiles nothing of its own; its
    random numbers are drawn for the longer of the two, and a longer draw begins with a shorter
    one's numbers, so the first steps of a prefill of 3 calls' length collect what a prefill of
    one call's length does. Counts it has no random numbers for are refused, by name."""
    def prefilled(steps: int):
        learner = _learner(env, DDPGConfig(**{**TINY, "learning_starts": 16 * steps}))
        state = learner.prefill(learner.init(jax.random.key(0), learner.actor.init(jax.random.key(1), jnp.zeros(6))))
        return learner, state

    learner, state = prefilled(10)
    ten = jax.tree.map(np.array, state.shards.replay)  # copies: the calls donate the state's buffers
    for _ in range(2):
        state, _ = learner.run(state)
    assert learner.program._cache_size() == 1 and int(state.env_steps) == 16 * 30
    for count in (11, -1, 1.0):  # TINY's call is 10 steps of 2 updates: no random numbers for an 11th
        with pytest.raises(ValueError, match=r"num_steps: expected an integer from 0 to 10, got"):
            learner.steps(state, count, 2)
    with pytest.raises(ValueError, match=r"num_updates: expected an integer from 0 to 2, got 3"):
        learner.steps(state, 10, 3)
    _, longer = prefilled(30)
    thirty = jax.tree.map(np.array, longer.shards.replay)
    assert int(longer.env_steps) == 16 * 30 and int(thirty.size[0]) == 8 * 30  # per shard: 8 envs x 30 steps
    for x, y in zip(jax.tree.leaves(ten.data), jax.tree.leaves(thirty.data)):
        np.testing.assert_array_equal(x[:, :80], y[:, :80])


@pytest.mark.parametrize("overrides, terminal", [({"time_limit": 0.5}, False), ({"d_ped_max": 1.2}, True)],
                         ids=["time-limit", "failure"])
def test_the_replay_bootstraps_on_time_limits_only_and_the_noise_restarts_with_each_episode(overrides, terminal):
    """Known answers: with a 0.5 s time limit every episode is truncated at its 5th step and the
    replay marks none of its rows terminal (the critic bootstraps there); with the band's far edge
    at 1.2 m (starts are 1.5-2.5 m away) every episode fails at its first step and every row is
    terminal. After the 10th step every env has just ended an episode: its OU noise is 0 again."""
    import jaxnav

    env = jaxnav.make_env("paper", detector=jaxnav.GaussianDetector(), **overrides)
    config = DDPGConfig(**{**TINY, "learning_starts": 160})  # 10 steps of 16 envs
    learner = _learner(env, config)
    state = learner.prefill(learner.init(jax.random.key(0), learner.actor.init(jax.random.key(1), jnp.zeros(6))))
    shards = jax.device_get(state.shards)
    rows = int(shards.replay.size[0])
    assert rows == 80  # per shard: 8 envs x 10 steps
    assert np.all(shards.replay.data.terminal[:, :rows] == terminal)
    assert np.all(shards.envs.state.pipeline_state.steps == 0)  # every env restarted at the 10th step
    assert np.all(shards.noise == 0.0) and np.all(shards.ret == 0.0)



def test_the_default_run_trains_among_others_and_compares_at_each_crowd_size(tmp_path):
    """The main job's form, tiny: a crowd mixture, the track and the sectors, a residual actor on
    the PD; the actor saved with its observation and its PD; the final comparison with the PD and
    the baseline per crowd size, and the verdict 'beats PD' only where both are beaten at each."""
    from jaxnav.policies import PDGains

    config = _tiny(tmp_path, "default", crowd=2, crowd_min=0, final_crowds=(0, 2), track=True, sectors=8,
                   final_episodes=4, init_actor="pd")
    lines = []
    report = ddpg.train(config, log=lines.append)
    settings = json.loads((tmp_path / "default" / "actor" / "network.json").read_text())
    assert settings["observation"] == {"track": True, "sectors": 8, "stack": 1} and len(settings["obs_names"]) == 19
    assert settings["residual"] == {"gains": dataclasses.asdict(PDGains())} and "actor from pd;" in lines[0]
    assert set(report["beats"]) == {"0", "2"} and set(report["final"]["2"]) == {"PD", "baseline", "DDPG"}
    assert report["beats_pd"] == all(v["PD"] and v["baseline"] for v in report["beats"].values())
    verdict = f"beats PD: {'yes' if report['beats_pd'] else 'no'} (the PD and the baseline at each of 0, 2 others)"
    assert verdict in [line.strip() for line in lines]
    assert any(line.strip() == "among 2 others:" for line in lines)


@pytest.mark.parametrize("observation, branches", [({"track": True, "sectors": 8}, 3), ({}, 2)])
def test_one_run_picks_each_controllers_action(observation, branches):
    from jaxnav import baseline
    from jaxnav.env import make_env
    from jaxnav.policies import make_pd_policy
    from train.networks import Actor

    env = make_env("procedural:3", crowd=2, **observation)
    obs = jax.jit(env.reset)(jax.random.key(0)).obs + 0.1
    actor = Actor((30, 30), env.obs_names)
    params = actor.init(jax.random.key(1), obs)
    pd = make_pd_policy(env.params)
    policy = jax.jit(ddpg.one_run(env, pd, lambda p, o, k: actor.apply(p, o)))
    key = jax.random.key(2)
    expected = {ddpg.PD_RUN: pd(obs, key), ddpg.ACTOR_RUN: actor.apply(params, obs)}
    if branches == 3:
        expected[ddpg.BASELINE_RUN] = baseline.make_baseline(env)(obs, key)
    for which, action in expected.items():
        np.testing.assert_allclose(policy((np.int32(which), params), obs, key), action, atol=1e-6)
    assert not np.allclose(expected[ddpg.PD_RUN], expected[ddpg.ACTOR_RUN])
