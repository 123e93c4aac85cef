"""eval: config errors before work, the external detection in the env, Table 2 and fidelity on
hand-made episodes, the whole pipeline with the shipped weights, the outputs, adaptive inference."""

import dataclasses
import json

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eval import camera as cam
from eval import loop, report
from eval.config import EvalConfig
from jaxnav.detection import ExternalDetector, Given
from jaxnav.env import make_env
from jaxnav.rollout import Episodes

pytestmark = pytest.mark.xdist_group("eval")


@pytest.mark.parametrize("changes, match", [
    ({"controllers": "pd,mpc"}, "controllers: expected a comma-separated list of pd, baseline, il, rl, got 'pd,mpc'"),
    ({"rl": "/no/such/actor"}, "rl: expected an actor checkpoint directory .* got '/no/such/actor'"),
    ({"weights": "/no/such.pt"}, "weights: expected an existing weights file, got '/no/such.pt'"),
    ({"detection": "oracle"}, "detection: expected a comma-separated list of yolo, noise-model"),
    ({"window": "sliding"}, "window: expected one of time, count, adaptive"),
    ({"episodes": 0}, "episodes: expected a positive integer"),
    ({"scenario": "heldout"}, "scenario: expected a comma-separated list of maps .* no pool, got 'heldout'"),
    ({"scenario": "paper,paper"}, r"scenario: expected each item once \(.paper. is repeated\)"),
    ({"motion": "brisk"}, "motion: expected one of auto, constant, varied"),
    ({"runtime": "tensorrt"}, "runtime: expected one of onnxruntime, torch"),
    ({"loop_from": "/no/such/run"}, "loop_from: expected an earlier run's directory"),
])
def test_bad_config_names_the_field_before_any_work(changes, match):
    with pytest.raises(ValueError, match=match):
        EvalConfig(**changes)


def test_a_missing_checkpoint_is_fine_when_its_controller_is_not_asked_for(tmp_path):
    config = EvalConfig(controllers="pd", rl="/no/such/actor", detection="noise-model", weights="/no/such.pt",
                        out=str(tmp_path / "eval"))
    assert config.rl == "/no/such/actor" and config.weights == "/no/such.pt"
    with pytest.raises(ValueError, match="rl: expected an actor checkpoint directory"):
        dataclasses.replace(config, controllers="pd,rl")
    with pytest.raises(ValueError, match="weights: expected an existing weights file"):
        dataclasses.replace(config, detection="yolo")


def test_external_detection_is_what_the_step_uses():
    env = make_env("paper", detector=ExternalDetector())
    state = jax.jit(env.reset)(jax.random.key(0))
    assert not bool(state.pipeline_state.detected)  # nothing given at the start: the truth is held
    held = np.asarray(state.obs[2:4])
    given = state.replace(pipeline_state=state.pipeline_state.replace(tracker=Given(jnp.array(True), jnp.array(100.0))))
    after = env.step(given, jnp.zeros(2))
    assert bool(after.pipeline_state.detected) and float(after.obs[2]) == 100.0
    missed = state.replace(pipeline_state=state.pipeline_state.replace(tracker=Given(jnp.array(False), jnp.array(5.0))))
    after = env.step(missed, jnp.zeros(2))
    assert not bool(after.pipeline_state.detected)
    np.testing.assert_allclose(np.asarray(after.obs[2:4]), held)  # hold-last-value


def _episodes(obs, alive, detected, reward=None, cause=(1,)):
    t, n = alive.shape
    reward = np.zeros((t, n)) if reward is None else reward
    return Episodes(obs, np.zeros((t, n, 2)), reward, detected, alive, np.zeros((t, n, 3)), np.zeros((t, n)),
                    np.where(detected, 0, -1), np.full((t, n), np.inf), obs[0], np.zeros((n, 3)), np.zeros(n),
                    np.asarray(cause), alive.sum(0))


def test_table2_statistics_on_a_hand_made_episode():
    obs = np.zeros((5, 1, 6))
    obs[:, 0, 0] = [0.1, 0.2, 0.3, 0.4, 9.0]  # the last step is past the episode's end
    obs[:, 0, 2] = [170.0, 180.0, 160.0, 174.0, 0.0]
    obs[:, 0, 3] = 2.0
    alive = np.array([[True], [True], [True], [True], [False]])
    m = report.metrics(_episodes(obs, alive, alive.copy()), make_env("paper").params)
    v = m["table2"]["v_r"]
    assert v["mean"] == pytest.approx(0.25) and v["median"] == pytest.approx(0.25)
    assert v["std"] == pytest.approx(np.std([0.1, 0.2, 0.3, 0.4])) and v["max"] == pytest.approx(0.4)
    assert m["table2"]["x_box"]["min"] == 160.0 and m["mean_abs_e_x_px"] == pytest.approx((3 + 7 + 13 + 1) / 4)
    assert m["detection_rate"] == 1.0
    assert m["rms_jerk_mps3"] == pytest.approx(0.0, abs=1e-6)  # v grows linearly: no jerk
    text = report.table2({"pd": m})
    assert "| PD | mean | 0.2500 | 0.6923 |" in text and "| PD | max | 0.4000 | 1.0000 |" in text


def test_fidelity_relative_differences():
    keys = [k for k, _ in report.FIDELITY]
    loop_m = {"pd": dict.fromkeys(keys, 10.0)}
    model_m = {"pd": {**dict.fromkeys(keys, 10.0), "mean_abs_e_x_px": 11.5, "success_rate": 9.5}}
    text, data = report.fidelity(loop_m, model_m)
    assert data["pd"]["mean_abs_e_x_px"]["relative"] == pytest.approx(0.15)
    assert not data["pd"]["mean_abs_e_x_px"]["within"]
    assert data["pd"]["success_rate"]["relative"] == pytest.approx(-0.05) and data["pd"]["success_rate"]["within"]
    assert "+15.0%" in text and "-5.0%" in text
    assert report.relative(0.0, 0.0) == 0.0 and report.relative(1.0, 0.0) == float("inf")
    assert data["_ranking"]["within"] == len(keys) - 1 and data["_ranking"]["same"]
    two = {"pd": dict.fromkeys(keys, 10.0), "rl": {**dict.fromkeys(keys, 10.0), "mean_return": 20.0}}
    flipped = {"pd": {**two["pd"], "mean_return": 30.0}, "rl": two["rl"]}
    ci = {"controllers": {"rl": {"mean_return": [15.0, 25.0]}}}
    text, data = report.fidelity(two, flipped, loop_ci=ci)
    assert data["_ranking"]["loop"] == ["rl", "pd"] and data["_ranking"]["model"] == ["pd", "rl"]
    assert not data["_ranking"]["same"] and "| RL | return | 20 [15, 25] | 20 |" in text and "not the same" in text


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    from eval.run import evaluate

    out = tmp_path_factory.mktemp("eval")
    config = EvalConfig(controllers="pd,rl", episodes=1, max_steps=20, out=str(out), detection="yolo,noise-model",
                        mcap=True)
    return out, evaluate(config, log=lambda line: None)


def test_the_pipeline_finds_the_person_near_the_true_box(evaluated):
    _, summary = evaluated
    for name in ("pd", "rl"):
        d = summary["controllers"][name]["detector"]
        assert d["steps_in_view"] >= 15, d
        assert d["on_person_rate_in_view"] >= 0.7, d  # the box's centre inside the true box
        assert d["detector_calls"] == d["steps"]  # time windows: one call per step


def test_the_outputs_exist_and_open(evaluated):
    out, summary = evaluated
    saved = json.loads((out / "summary.json").read_text())
    assert set(saved["controllers"]) == {"pd", "rl"} and set(saved["noise_model"]) == {"pd", "rl"}
    assert saved["timing"]["wall_s_per_100_s_episode"] > 0
    for name in ("trajectories.png", "timeseries_pd.png", "timeseries_rl.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.shape[0] > 100, name
    for name in ("pd", "rl"):
        video = cv2.VideoCapture(str(out / f"{name}.mp4"))
        frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, frame = video.read()
        assert ok and frame.shape == (520, 692, 3)
        assert frames == summary["controllers"][name]["detector"]["steps"]
    from mcap.reader import make_reader

    with open(out / "rl.mcap", "rb") as f:
        summary_mcap = make_reader(f).get_summary()
    counts = {summary_mcap.channels[i].topic: n for i, n in summary_mcap.statistics.channel_message_counts.items()}
    assert counts["/camera/sae"] == counts["/tracking"] == summary["controllers"]["rl"]["detector"]["steps"]
    assert "| PD | mean |" in (out / "table.md").read_text()
    assert "| RL | success |" in (out / "fidelity.md").read_text()


def test_a_later_run_reuses_the_loop_episodes_it_shares(evaluated, tmp_path):
    from eval.run import LoopRunError, evaluate

    out, summary = evaluated
    said = []
    config = EvalConfig(controllers="pd,rl", episodes=1, max_steps=20, out=str(tmp_path / "again"),
                        detection="yolo,noise-model", loop_from=str(out), video=False, resamples=10)
    again = evaluate(config, log=said.append)
    assert any(line.startswith(f"from {out}: pd, rl") for line in said)
    for name in ("pd", "rl"):  # read back, not run again (a run would draw other DVS noise)
        assert again["controllers"][name]["mean_return"] == summary["controllers"][name]["mean_return"]
        assert again["controllers"][name]["detector"] == summary["controllers"][name]["detector"]
    assert (tmp_path / "again" / "fidelity.md").is_file()
    with pytest.raises(LoopRunError, match="ran with seed 0, this run with 1"):
        evaluate(dataclasses.replace(config, seed=1, out=str(tmp_path / "other")), log=said.append)
    two = dataclasses.replace(config, scenario="procedural:1000000,paper", out=str(tmp_path / "two"))
    with pytest.raises(LoopRunError, match="procedural_1000000: not a python -m eval run"):
        evaluate(two, log=said.append)  # every map's source is read before any map runs
    assert not (tmp_path / "two").exists()


def test_an_actor_of_the_track_and_sectors_runs_in_the_loop_and_with_its_noise_model(evaluated, tmp_path):
    """The main job's observation in the loop: the env observes what the actor reads (the PD
    beside it reads the first six numbers); actors that read different observations, and an
    earlier run of another observation, are refused before any work."""
    from dataclasses import asdict

    from eval.run import LoopRunError, evaluate
    from jaxnav.policies import PDGains, pd_action
    from train.checkpoint import CheckpointError, residual_base, save_actor
    from train.networks import Actor

    observation = {"track": True, "sectors": 8, "stack": 1}
    names = make_env("paper", **observation).obs_names
    residual = {"gains": asdict(PDGains())}
    actor = Actor((30, 30), names, residual_base(residual, observation))
    rl = save_actor(tmp_path / "rl", actor.init(jax.random.key(0), jnp.zeros(len(names))), (30, 30),
                    observation=observation, residual=residual)
    config = EvalConfig(controllers="pd,rl", rl=str(rl), episodes=1, max_steps=20, out=str(tmp_path / "run"),
                        detection="yolo,noise-model", video=False, resamples=10)
    summary = evaluate(config, log=lambda line: None)
    assert summary["config"]["observation"] == observation
    # A new residual actor is the PD exactly: under the noise model (the same starts and noise)
    # the two earn the same; in the loop (each row its own DVS noise) it acts as the PD on what
    # it observed, all 19 numbers.
    assert summary["noise_model"]["rl"]["mean_return"] == pytest.approx(summary["noise_model"]["pd"]["mean_return"],
                                                                         rel=1e-5)
    with np.load(tmp_path / "run" / "loop_episodes.npz") as saved:
        obs, action, alive = saved["rl.obs"][:, 0], saved["rl.action"][:, 0], saved["rl.alive"][:, 0]
        seen = np.concatenate([saved["rl.start_obs"][:1], obs[:-1]])[alive]
    assert seen.shape[1] == len(names)
    pd = jax.vmap(lambda o: pd_action(PDGains(), make_env("paper").params, o))(jnp.asarray(seen))
    np.testing.assert_allclose(action[alive], np.asarray(pd), atol=1e-5)
    out, _ = evaluated  # a run of the paper's six numbers
    with pytest.raises(LoopRunError, match=r"ran with the observation \{'track': False.*this run with \{'track': True"):
        evaluate(dataclasses.replace(config, loop_from=str(out), out=str(tmp_path / "again")), log=lambda line: None)
    with pytest.raises(CheckpointError, match=r"il: .* reads \{'track': False.* but rl: .* reads \{'track': True"):
        evaluate(dataclasses.replace(config, controllers="pd,rl,il", out=str(tmp_path / "mixed")),
                 log=lambda line: None)
    assert not (tmp_path / "again").exists() and not (tmp_path / "mixed").exists()


def test_the_baseline_runs_as_the_main_job_runs_it_and_shares_the_actors_env(tmp_path):
    """--controllers baseline: jaxnav.baseline on the track and 8 sectors, the PD beside it on
    the first six numbers; its episodes under the noise model are train.evaluate's; beside an
    actor of the paper's six numbers it is refused, naming both."""
    from eval.run import evaluate
    from jaxnav import baseline, seeds
    from jaxnav.env import default_detector
    from train.checkpoint import CheckpointError
    from train.evaluate import run_episodes

    config = EvalConfig(controllers="pd,baseline", episodes=4, max_steps=60, out=str(tmp_path / "run"),
                        detection="noise-model", video=False, resamples=10)
    summary = evaluate(config, log=lambda line: None)
    observation = {"track": True, "sectors": 8, "stack": 1}
    assert summary["config"]["observation"] == observation
    env = make_env("paper", detector=default_detector(), motion=summary["config"]["motion"], **observation)
    ep = run_episodes(env, baseline.make_baseline(env), seeds.stream(0, "evaluation"), 4, 60)
    assert summary["noise_model"]["baseline"]["mean_return"] == pytest.approx(
        report.metrics(ep, env.params)["mean_return"], rel=1e-6)
    assert summary["noise_model"]["baseline"]["mean_return"] != summary["noise_model"]["pd"]["mean_return"]
    assert len(set(summary["digests"].values())) == 2
    with pytest.raises(CheckpointError, match=r"il: .* reads \{'track': False.* but baseline: jaxnav.baseline reads "
                                              r"\{'track': True"):
        evaluate(dataclasses.replace(config, controllers="baseline,il", out=str(tmp_path / "mixed")),
                 log=lambda line: None)
    assert not (tmp_path / "mixed").exists()


def test_several_maps_run_in_turn_each_in_its_own_directory(tmp_path):
    from eval.run import evaluate

    config = EvalConfig(controllers="pd", episodes=2, max_steps=20, out=str(tmp_path), detection="noise-model",
                        scenario="paper,procedural:1000000", resamples=10)
    summary = evaluate(config, log=lambda line: None)
    assert list(summary["maps"]) == ["paper", "procedural:1000000"]
    assert summary["maps"]["procedural:1000000"]["config"]["motion"] == "varied"  # auto: varied on generated maps
    assert summary["maps"]["paper"]["config"]["motion"] == "constant"
    for sub in ("paper", "procedural_1000000"):
        saved = json.loads((tmp_path / sub / "summary.json").read_text())
        assert saved["noise_model"]["pd"]["episodes"] == 2
    assert json.loads((tmp_path / "summary.json").read_text())["maps"].keys() == summary["maps"].keys()


def test_adaptive_inference_calls_the_detector_less_on_a_still_scene():
    env = make_env("paper", detector=ExternalDetector(), ped_speed=0.0)
    camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), window="time")
    calls = []

    def detect(frames):
        calls.append(len(frames))
        return [type("B", (), {"score": np.ones(1), "xyxy": np.array([[160.0, 50.0, 186.0, 200.0]])})()
                for _ in frames]

    still = lambda obs, key: jnp.zeros((obs.shape[0], 2))  # noqa: E731  (v and w stay 0)
    runs = {}
    for window in ("time", "adaptive"):
        state = loop.starts(env, jax.random.key(0), 2, 1)
        calls.clear()
        runs[window] = loop.run(env, still, state, camera, detect, window=window, adaptive_hold=5, max_steps=12,
                                key=jax.random.key(1), progress=False)
        assert runs[window].detector_calls == sum(calls) - 1  # the warm-up call is not counted
    assert runs["time"].detector_calls == 24
    assert runs["adaptive"].detector_calls < 12, runs["adaptive"].detector_calls
    assert runs["adaptive"].record.called[0].all()  # the first step always runs it


# The full simulation took 225 s in a suite run on 2026-12-18; the shortcut shows the same rule (full: -m slow).
@pytest.mark.parametrize("history", ["shortcut", pytest.param("full", marks=pytest.mark.slow)])
def test_rendering_only_the_running_episodes_changes_nothing(history):
    """One episode charges into the person (too close within a few steps), the other stands
    still: rendering only the one still running gives the same episodes, boxes and detector calls
    as rendering the whole batch to the end."""
    env = make_env("paper", detector=ExternalDetector())
    camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), history=history)

    def detect(frames):  # a box where the events are, so that the detection follows the SAE
        boxes = []
        for f in frames:
            cols = np.flatnonzero(f.max(axis=(0, 1)) > 0)
            x = float(np.median(cols)) if len(cols) else 173.0
            boxes.append(type("B", (), {"score": np.ones(1), "xyxy": np.array([[x - 10, 50.0, x + 10, 200.0]])})())
        return boxes

    charge = lambda obs, key: jnp.array([[1.0, 0.0], [-1.0, 0.0]])  # noqa: E731  (row 1 brakes to a stop)
    runs = {}
    for compact in (True, False):
        state = loop.starts(env, jax.random.key(0), 2, 1)
        runs[compact] = loop.run(env, charge, state, camera, detect, max_steps=40, key=jax.random.key(1),
                                 progress=False, compact=compact)
    lengths = runs[True].episodes.length
    assert lengths[0] < lengths[1], lengths  # the first ended while the other ran on
    for a, b in zip(jax.tree.leaves(runs[True].episodes), jax.tree.leaves(runs[False].episodes)):
        np.testing.assert_array_equal(a, b)
    alive = runs[True].episodes.alive
    for a, b in zip(jax.tree.leaves(runs[True].record), jax.tree.leaves(runs[False].record)):
        np.testing.assert_array_equal(np.asarray(a)[alive], np.asarray(b)[alive])
    assert runs[True].detector_calls == runs[False].detector_calls == int(alive.sum())


@pytest.mark.parametrize("history", ["shortcut", "full"])
def test_both_histories_make_an_sae_with_events_on_the_person(history):
    env = make_env("paper", detector=ExternalDetector())
    camera = cam.make_camera(env.params, env.params.world, cam.scene_of(env.scenario), history=history)
    state = loop.starts(env, jax.random.key(0), 1, 1)
    sim = state.pipeline_state
    step = cam.Step(sim.pose, sim.vel, sim.vel + jnp.array([[0.7, 0.2]]), sim.ped_s, jnp.full(1, env.params.person.ped_speed))
    pixels = camera.power_on(step, jax.random.split(jax.random.key(1), 1)) if history == "full" else None
    intensity, boxes = camera.frames(step)
    assert intensity.shape[1] == (40 if history == "full" else 13)
    _, dense = camera.events(pixels, intensity, jax.random.split(jax.random.key(2), 1))
    shot = camera.shot(dense, boxes)
    box = np.asarray(shot.box[0]).astype(int)
    image = np.asarray(shot.sae[0])
    assert image.shape == (2, 260, 346) and 0 <= image.min() and image.max() <= 255
    inside = (image[:, box[1]:box[3], box[0]:box[2]] > 0).sum()
    assert inside > 100 and int(shot.active[0]) > inside / 2


@pytest.mark.slow
def test_history_compares_every_variant_with_the_full_simulation():
    """`python -m eval.history` on 4 steps: the full simulation agrees with itself entirely; a
    second full simulation (other pixel thresholds) and the shortcuts share only part of its
    active pixels; the person is in view throughout the PD episode's first steps."""
    from eval import history

    said = []
    result = history.compare(steps=4, seed=0, log=said.append)
    assert list(result) == ["full", "full, another seed"] + [f"shortcut, {w} warm-up" for w in history.WARMUPS]
    assert result["full"]["active_iou"] == 1.0 and result["full"]["agrees_with_full"] == 1.0
    for name, r in result.items():
        if name != "full":
            assert 0.0 < r["active_iou"] < 1.0, name
        assert 0.0 <= r["detection_rate_in_view"] <= 1.0 and 0.0 <= r["agrees_with_full"] <= 1.0
    assert said[0] == "4 steps of one PD episode (4 with the person in view), seed 0"


def test_bootstrap_intervals_on_hand_made_episodes_with_known_answers():
    """40 one-step episodes, half of them returning 1 and half 0: the mean 0.5 has the normal
    approximation's 95 % interval 0.5 +- 1.96 sqrt(0.25 / 40) = [0.345, 0.655]. An RL that returns
    100 more than the PD on every start differs by exactly [100, 100]: the pairing is kept."""
    params = make_env("paper").params
    n = 40
    obs = np.zeros((1, n, 6))
    obs[..., 2], obs[..., 3] = params.task.x_target, params.task.d_target
    alive, detected = np.ones((1, n), bool), np.ones((1, n), bool)
    reward = (np.arange(n) % 2).astype(float)[None]
    pd = _episodes(obs, alive, detected, reward, cause=np.ones(n, int))
    rl = _episodes(obs, alive, detected, reward + 100.0, cause=np.ones(n, int))
    got = report.bootstrap({"pd": pd, "rl": rl}, params, seed=0)
    lo, hi = got["controllers"]["pd"]["mean_return"]
    assert abs(lo - 0.345) < 0.03 and abs(hi - 0.655) < 0.03
    assert got["controllers"]["rl"]["success_rate"] == [1.0, 1.0]
    assert got["differences"]["rl-pd"]["mean_return"] == pytest.approx([100.0, 100.0, 100.0])
    assert "rl-il" not in got["differences"]
    again = report.bootstrap({"pd": pd, "rl": rl}, params, seed=0)
    assert again == got  # seeded
    lines = report.interval_lines(got)
    assert lines[-1].startswith("  RL - PD") and "100 [100, 100]" in lines[-1]

