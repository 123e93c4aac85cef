"""Bad input everywhere (issue 23): no hang, no silent overwrite, no plausible-looking nonsense,
errors before work that name the input. docs/errors.md lists what each input gets."""

import copy
import dataclasses
import json
import os
import pathlib
import re
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import detection, flags
from jaxnav.eventcam import recordings
from jaxnav.scenario import ScenarioError, paper_scenario, scenario_from_dict


# -- hangs ------------------------------------------------------------------------------------

def test_a_damaged_aedat4_file_ends_in_an_error_naming_it_within_its_time(tmp_path):
    rng = np.random.default_rng(1)
    n = 2000
    events = np.stack([np.sort(rng.integers(0, 2_000_000, n)) + 1_700_000_000_000_000, rng.integers(0, 346, n),
                       rng.integers(0, 260, n), rng.integers(0, 2, n)], 1).astype(np.int64)
    path = tmp_path / "rec.aedat4"
    recordings.write_aedat4(path, events)
    data = bytearray(path.read_bytes())
    data[len(data) // 4:len(data) // 4 + 50] = b"\xff" * 50  # dv-processing's reader spins forever on this one
    path.write_bytes(bytes(data))
    t0 = time.monotonic()
    with pytest.raises(recordings.EventFileError, match="rec.aedat4: the AEDAT4 reader did not finish within 5 s"):
        recordings.read_aedat4(path, timeout_s=5)
    assert time.monotonic() - t0 < 60  # bounded (generous: a loaded machine starts the reader slowly)


@pytest.mark.parametrize("size", [[2000, 2000], [1e5, 1e5], [21, 1e308]])
def test_a_map_the_grid_cannot_hold_is_refused_naming_the_field_and_the_limit(size):
    with pytest.raises(ScenarioError, match=r"field 'size': expected at most 62,500 m\^2"):
        scenario_from_dict({**paper_scenario().to_json(), "size": size})


def test_the_largest_map_allowed_builds_its_cell_lists_vectorised():
    big = scenario_from_dict({**paper_scenario().to_json(), "size": [250, 250]})
    env = jaxnav.make_env(big)
    assert env.params.world.cell_segments.shape[:2] == (500, 500)


# -- silent overwrite -------------------------------------------------------------------------

def test_a_run_directory_is_not_overwritten_without_being_told(tmp_path):
    from detector.distill import DistillConfig
    from eval.config import EvalConfig
    from train.bc import BCConfig

    (tmp_path / "bc").mkdir()
    (tmp_path / "bc" / "network.json").write_text("{}")
    with pytest.raises(ValueError, match="out: expected a directory without a run .*holds network.json; pass --overwrite"):
        BCConfig(out=str(tmp_path / "bc"))
    assert BCConfig(out=str(tmp_path / "bc"), overwrite=True).overwrite
    (tmp_path / "ev").mkdir()
    (tmp_path / "ev" / "summary.json").write_text("{}")
    with pytest.raises(ValueError, match="holds summary.json; pass --overwrite"):
        EvalConfig(out=str(tmp_path / "ev"), controllers="pd", detection="noise-model")
    model = tmp_path / "model.json"
    model.write_text("{}")
    with pytest.raises(ValueError, match="out: expected a new file .*pass --overwrite"):
        DistillConfig(out=str(model), plot=str(tmp_path / "p.png"), records=str(tmp_path / "r.npz"))


# -- plausible-looking nonsense ---------------------------------------------------------------

@pytest.mark.parametrize("overrides, message", [
    ({"dt": -0.1}, "dt: expected a positive number, got -0.1"),
    ({"dt": 0.0}, "dt: expected a positive number, got 0.0"),
    ({"v_max": -1.0}, "v_max: expected a positive number, got -1.0"),
    ({"start_fraction": (0.5, 2.0)}, r"start_fraction: expected fractions within \[0, 1\]"),
    ({"start_lateral": (-5.0, 5.0)}, "start_lateral: field 'path.*needs 5.30 m"),
    ({"start_distance": (-1.0, 2.0)}, "start_distance: expected positive distances"),
    ({"ped_speed": 1e9}, r"ped_speed: expected a walking speed in \[0, 3\] m/s"),
    ({"davis": 293.0}, "davis: expected jaxnav.camera.Intrinsics"),
])
def test_meaningless_params_are_refused_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        jaxnav.make_env(**overrides)


def test_a_scenario_walking_at_a_billion_metres_a_second_is_refused():
    with pytest.raises(ScenarioError, match=r"field 'speed': expected a walking speed in \(0, 3\] m/s, got 1000000000.0"):
        scenario_from_dict({**paper_scenario().to_json(), "speed": 1e9})


def _noise_fields():
    return json.loads(pathlib.Path(detection.DEFAULT_NOISE_MODEL).read_text())


TABLE = np.shape(_noise_fields()["p_stay"])  # the shipped file's bins


def _set(path, value):
    def change(fields):
        *keys, last = path
        target = fields
        for k in keys:
            target = target[k]
        target[last] = value
    return change


@pytest.mark.parametrize("change, message", [
    (lambda f: f.update(p_stay=np.full(TABLE, 3.0).tolist()), r"p_stay: expected values in \[0, 1\], got 3"),
    (lambda f: f.update(p_recover=np.full(TABLE, -2.0).tolist()), r"p_recover: expected values in \[0, 1\]"),
    (lambda f: f.update(scale_px=np.full(TABLE, -1.0).tolist()), r"scale_px: expected values in \[0, inf\]"),
    (lambda f: f.update(latency_s=-0.1), "latency_s: expected a number >= 0, got -0.1"),
    (lambda f: f.update(fp_start=3.0), r"fp_start: expected a probability in \[0, 1\]"),
    (lambda f: f.update(fp_columns=[-50.0, 100.0, 400.0]), r"fp_columns: expected columns within the image"),
    (_set(("bias_px", 0, 0, 0, 0, 0), None), r"bias_px: expected finite numbers, got nan \(a null\?\)"),
    (lambda f: f.update(bias_px="abc"), "bias_px: expected numbers of shape .* got a ragged or non-numeric table"),
    (lambda f: f["bias_px"][0].pop(), "bias_px: expected numbers of shape .* got a ragged or non-numeric table"),
])
def test_a_noise_model_file_with_nonsense_is_named_with_the_file_and_field(tmp_path, change, message):
    fields = copy.deepcopy(_noise_fields())
    change(fields)
    path = tmp_path / "model.json"
    path.write_text(json.dumps(fields))
    with pytest.raises(detection.NoiseModelError, match=f"model.json: {message}"):
        detection.load_noise_model(path)


def test_nan_gains_a_negative_width_and_damaged_weights_are_named(tmp_path):
    import shutil

    import torch

    from detector import yolo
    from jaxnav.policies import PDGains
    from train.checkpoint import CheckpointError, load_actor

    gains = tmp_path / "gains.json"
    gains.write_text('{"kp_d": NaN}')
    with pytest.raises(ValueError, match="gains.json: kp_d: expected a finite number, got nan"):
        PDGains.load(gains)
    actor = tmp_path / "actor"
    shutil.copytree(pathlib.Path(__file__).parents[1] / "eval" / "actors" / "rl", actor)
    settings = json.loads((actor / "network.json").read_text())
    (actor / "network.json").write_text(json.dumps({**settings, "hidden": [30, -4]}))
    with pytest.raises(CheckpointError, match=r"network.json: corrupt network settings \(hidden: expected positive"):
        load_actor(actor)
    (actor / "network.json").write_text(json.dumps({**settings, "residual": {"gains": {"kp_q": 1.0}}}))
    with pytest.raises(CheckpointError, match=r"corrupt network settings \(residual: expected \{\"gains\""):
        load_actor(actor)
    weights = tmp_path / "w.pt"
    yolo.save_weights(yolo.Yolo(yolo.YoloConfig(width=0.25)), weights)
    data = torch.load(weights, weights_only=True)
    del data["config"]["width"]
    torch.save(data, tmp_path / "nowidth.pt")
    with pytest.raises(yolo.WeightsError, match="nowidth.pt: a weights file whose config or state_dict is damaged"):
        yolo.load_weights(tmp_path / "nowidth.pt")
    data = torch.load(weights, weights_only=True)
    data["state_dict"]["model.0.conv.weight"][0, 0, 0, 0] = float("nan")
    torch.save(data, tmp_path / "nan.pt")
    with pytest.raises(yolo.WeightsError, match="nan.pt: tensor model.0.conv.weight holds NaN"):
        yolo.load_weights(tmp_path / "nan.pt")


# -- the deployment path ----------------------------------------------------------------------

def test_a_bad_sensor_reading_never_becomes_a_motor_command(tmp_path):
    from train.export import actor_forward, export

    weights = export(pathlib.Path(__file__).parents[1] / "eval" / "actors" / "rl", numpy_path=tmp_path / "a.npz")
    good = np.array([0.7, 0.0, 180.0, 2.1, 3.0, 0.4], np.float32)
    assert np.all(np.abs(actor_forward(weights, good)) <= 1)
    for i, name in enumerate(("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")):
        for bad in (np.nan, np.inf):
            obs = good.copy()
            obs[i] = bad
            with pytest.raises(ValueError, match=f"obs: expected finite readings, got {bad} in {name}"):
                actor_forward(weights, obs)
    with pytest.raises(ValueError, match=r"obs: expected \(..., 6\) readings"):
        actor_forward(weights, good[:5])


# -- errors that came late or raw -------------------------------------------------------------

def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    import importlib

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    under = str(blocker / "x")
    cases = [
        ("train.evaluate", ["--policy", "pd", "--json", str(tmp_path)], "json: expected a file name ending in .json"),
        ("train.evaluate", ["--policy", "pd", "--json", under + ".json"], "json: expected a path under a directory"),
        ("train.pd", ["--out", str(tmp_path)], "out: expected a file name ending in .json"),
        ("train.ddpg", ["--out", str(blocker)], "out: expected a directory, not a file"),
        ("jaxnav.plot", ["--out", "x.xyz"], "out: expected a file name ending in .png"),
        ("jaxnav.plot", ["--out", str(tmp_path / "m.png"), "--mcap", under + ".mcap"], "mcap: expected a path under"),
        ("train.export", ["eval/actors/rl", "--onnx", under + ".onnx"], "onnx: expected a path under a directory"),
        ("eval.run", ["--out", str(blocker), "--controllers", "pd", "--detection", "noise-model"],
         "out: expected a directory, not a file"),
        ("detector.bench", ["--threads", "0"], "threads: expected a positive integer, got 0"),
        ("train.matrix", ["--policy", "PD=pd", "PD=pd"], "policy: expected distinct names (repeated: PD)"),
    ]
    for module, argv, message in cases:
        with pytest.raises(SystemExit):
            importlib.import_module(module).main(argv)
        err = capsys.readouterr().err
        assert message in err, (module, argv, err)
        assert "Traceback" not in err


def test_ctrl_c_says_what_was_kept_and_how_to_go_on(tmp_path, monkeypatch):
    from train import bc, ddpg

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ddpg, "train", interrupted)
    monkeypatch.setattr(bc, "train", interrupted)
    with pytest.raises(SystemExit) as exit_info:
        ddpg.main(["--out", str(tmp_path / "run")])
    assert "interrupted: " in str(exit_info.value.code) and "--resume" in str(exit_info.value.code)
    with pytest.raises(SystemExit) as exit_info:
        bc.main(["--out", str(tmp_path / "bc")])
    assert "interrupted: nothing was written" in str(exit_info.value.code)


def test_a_bad_checkpoint_on_the_command_line_is_one_line(tmp_path):
    import shutil
    import subprocess
    import sys

    actor = tmp_path / "actor"
    shutil.copytree(pathlib.Path(__file__).parents[1] / "eval" / "actors" / "rl", actor)
    for part in ("d", "ocdbt.process_0"):
        shutil.rmtree(actor / "params" / part)
    # Without the suite's compilation cache: on some CPUs XLA logs a line per program it loads from
    # it (a machine-feature mismatch of its own tuning flags), which is not this command's output.
    alone = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    run = subprocess.run([sys.executable, "-m", "train.evaluate", "--policy", str(actor), "--episodes", "2"],
                         capture_output=True, text=True, timeout=600, env=alone)
    assert run.returncode == 1
    assert run.stderr.strip().count("\n") == 0 and "cannot restore the parameters" in run.stderr, run.stderr


def test_stepping_an_ended_gymnasium_episode_without_reset_raises():
    from jaxnav.gym import FollowGymEnv

    env = FollowGymEnv(d_col_min=10.0)  # every step is a collision
    env.reset(seed=0)
    _, _, terminated, _, _ = env.step(np.zeros(2, np.float32))
    assert terminated
    with pytest.raises(RuntimeError, match=r"the episode has ended \(collision\); call reset\(\) first"):
        env.step(np.zeros(2, np.float32))


def test_record_episode_without_reward_and_with_bad_arguments(tmp_path):
    from jaxnav.record import RecordError, record_episode

    env = jaxnav.make_env()
    steps = 3
    args = (env.scenario, env.params.world)
    arrays = (np.zeros((steps, 3)), np.ones((steps, 2)), np.ones((steps, 6)), np.ones(steps, bool))
    assert record_episode(tmp_path / "ok.mcap", *args, 0.1, *arrays).stat().st_size > 0  # reward: its default
    with pytest.raises(RecordError, match="dt: expected a positive number of seconds per step, got -1"):
        record_episode(tmp_path / "dt.mcap", *args, -1, *arrays)
    with pytest.raises(RecordError, match="cannot write here"):
        record_episode(tmp_path, *args, 0.1, *arrays)


def test_small_misnamings_are_named_right():
    with pytest.raises(ScenarioError, match="heldout:3: no such scenario file .*pools of maps: procedural, heldout"):
        jaxnav.make_env("heldout:3")
    env = jaxnav.make_env()
    with pytest.raises(ValueError, match="num_episodes: expected a positive integer, got 0"):
        jaxnav.episodes(env, lambda obs, key: jnp.zeros(2), jax.random.key(0), 0, 10)


def test_output_checks_name_the_field_and_accept_what_can_be_written(tmp_path):
    flags.output_dir("out", str(tmp_path / "new" / "deeper"))
    flags.output_dir("out", str(tmp_path), ("metrics.json",), overwrite=False)  # a directory without a run
    (tmp_path / "metrics.json").write_text("{}")
    flags.output_dir("out", str(tmp_path), ("metrics.json",), overwrite=True)
    with pytest.raises(ValueError, match="holds metrics.json; pass --overwrite"):
        flags.output_dir("out", str(tmp_path), ("metrics.json",), overwrite=False)
    flags.output_file("json", str(tmp_path / "new.json"), (".json",))
    (tmp_path / "old.json").write_text("{}")
    with pytest.raises(ValueError, match="json: expected a new file"):
        flags.output_file("json", str(tmp_path / "old.json"), (".json",), overwrite=False)


# -- the surfaces since (issue 36) -------------------------------------------------------------

def test_two_crowd_starts_on_one_spot_are_refused():
    data = paper_scenario().to_json()
    data.update(crowd=2, crowd_starts=[[10, 4, 1], [10, 4, 1]])
    with pytest.raises(ScenarioError, match=r"crowd_starts\[1\]': \(10, 4\) is 0.00 m from crowd_starts\[0\]"):
        scenario_from_dict(data)
    with pytest.raises(ScenarioError, match=r"crowd_starts\[1\]': \(10, 4.3\) is 0.30 m from crowd_starts\[0\]"):
        jaxnav.make_env(dataclasses.replace(paper_scenario(), crowd=2, crowd_starts=((10, 4, 1), (10, 4.3, 1))))


@pytest.mark.parametrize("changes, match", [
    (dict(crowd_radius=50.0), r"crowd_radius: expected at most 1 m \(a person's body\), got 50.0"),
    (dict(crowd_lane=5.0), "crowd_lane: expected at most 2 m beside the route, got 5.0"),
])
def test_crowd_parameters_that_send_the_others_off_the_map_are_refused(changes, match):
    with pytest.raises(ValueError, match=match):
        jaxnav.make_env("paper", crowd=2, **changes)


def test_a_body_wider_than_a_maps_route_is_refused_naming_the_map():
    data = paper_scenario().to_json()
    narrow = scenario_from_dict({**data, "name": "narrow", "circles": data["circles"] + [[18.6, 6.0, 0.5]],
                                 "start": {**data["start"], "path_fraction": [0.0, 0.05]}})
    jaxnav.make_env(narrow, crowd=2, crowd_radius=0.3)
    with pytest.raises(ScenarioError, match=r"crowd_radius: expected a body that fits the route of 'narrow' "
                                            r"\(at most its narrowest gap to a wall, 0.40 m\), got 0.45 m"):
        jaxnav.make_env(narrow, crowd=2, crowd_radius=0.45)


@pytest.mark.parametrize("shape", [(1,), (3,), (), (2, 2)])
def test_an_action_of_any_shape_but_2_is_refused_when_traced(shape):
    env = jaxnav.make_env("paper")
    with pytest.raises(ValueError, match=rf"policy: expected an action of shape \(2,\) .* got shape {re.escape(str(shape))}"):
        jaxnav.rollout(env, lambda obs, key: jnp.zeros(shape), jax.random.key(0), num_envs=2, num_steps=3)
    with pytest.raises(ValueError, match=rf"action: expected shape \(2,\) .* got shape {re.escape(str(shape))}"):
        jax.jit(env.step)(jax.jit(env.reset)(jax.random.key(0)), jnp.zeros(shape))


def test_exported_weights_that_are_not_an_actor_are_refused_naming_the_array():
    from train.onboard import actor_forward

    rng = np.random.default_rng(0)
    good = {"obs_offset": np.zeros(6, np.float32), "obs_scale": np.ones(6, np.float32),
            "w0": rng.normal(size=(6, 4)).astype(np.float32), "b0": np.zeros(4, np.float32),
            "w1": rng.normal(size=(4, 2)).astype(np.float32), "b1": np.zeros(2, np.float32)}
    assert actor_forward(good, np.ones(6)).shape == (2,)
    nan = {**good, "w1": good["w1"].copy()}
    nan["w1"][2, 1] = np.nan
    for weights, match in [(nan, "weights: w1: expected finite numbers, got nan"),
                           ({k: v for k, v in good.items() if k != "obs_scale"}, "weights: expected the arrays .* missing obs_scale"),
                           ({**good, "w1": np.zeros((5, 2), np.float32)}, r"weights: w1: expected shape \(4, 2\), got \(5, 2\)"),
                           ({**good, "w1": np.zeros((4, 3), np.float32)}, r"weights: w1: expected shape \(4, 2\), got \(4, 3\)"),
                           ({**good, "obs_scale": np.zeros(6, np.float32)}, "obs_scale: expected no zero scale")]:
        with pytest.raises(ValueError, match=match):
            actor_forward(weights, np.ones(6))


def _scenario_file(tmp_path, name="room.json", **fields) -> str:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**paper_scenario().to_json(), "name": path.stem, **fields}))
    return str(path)


def test_a_scenario_files_crowd_is_every_commands_unless_crowd_is_given(tmp_path):
    from eval.config import EvalConfig
    from train.bc import BCConfig
    from train.config import DDPGConfig

    path = _scenario_file(tmp_path, crowd=2)
    assert DDPGConfig(scenario=path, out=str(tmp_path / "a")).crowd == 2
    assert DDPGConfig(scenario=path, out=str(tmp_path / "b"), crowd=3).crowd == 3
    assert DDPGConfig(out=str(tmp_path / "c")).crowd == 8  # the pool: the main job's mixture of up to 8
    assert BCConfig(scenario=path, out=str(tmp_path / "d")).crowd == 2 and BCConfig(out=str(tmp_path / "e")).crowd == 0
    config = EvalConfig(scenario=f"paper,{path}", detection="noise-model", out=str(tmp_path / "f"))
    assert (config.crowd_on("paper"), config.crowd_on(path)) == (0, 2)
    assert EvalConfig(scenario=path, crowd=0, detection="noise-model", out=str(tmp_path / "g")).crowd_on(path) == 0
    assert jaxnav.make_env(path).config.crowd == 2


@pytest.mark.parametrize("scenario, match", [
    ("paper,paper", r"scenario: expected each item once \('paper' is repeated\)"),
    ("{a},{b}", r"scenario: .*a/room.json and .*b/room.json would share the directory OUT/room"),
])
def test_eval_refuses_maps_that_would_share_a_directory(tmp_path, scenario, match):
    from eval.config import EvalConfig

    a, b = _scenario_file(tmp_path / "a"), _scenario_file(tmp_path / "b")
    with pytest.raises(ValueError, match=match):
        EvalConfig(scenario=scenario.format(a=a, b=b), detection="noise-model", out=str(tmp_path / "out"))
    with pytest.raises(ValueError, match=r"controllers: expected each item once \('pd' is repeated\)"):
        EvalConfig(controllers="pd,pd", detection="noise-model", out=str(tmp_path / "out"))


def test_eval_refuses_a_noise_model_it_would_not_read_or_cannot(tmp_path):
    from eval.config import EvalConfig

    garbled = tmp_path / "model.json"
    garbled.write_text("{not json")
    with pytest.raises(ValueError, match="noise_model: expected no file: it is read only with --detection noise-model"):
        EvalConfig(noise_model=str(garbled), detection="yolo", out=str(tmp_path / "a"))
    with pytest.raises(detection.NoiseModelError, match="model.json"):
        EvalConfig(noise_model=str(garbled), detection="noise-model", out=str(tmp_path / "b"))


def _records_file(path, sequences: int, held=None, **changes):
    """A distill records file of `sequences` sequences of 6 steps, the person always in view."""
    from jaxnav.noise import fit as noise_fit

    shape = (sequences, 6)
    rng = np.random.default_rng(0)
    detected = rng.uniform(size=shape) < 0.9
    arrays = dict(visible=np.ones(shape, bool), x_true=np.full(shape, 170.0), offset=np.zeros(shape),
                  range_m=np.full(shape, 2.0), image_speed=np.zeros(shape), walk_speed=np.full(shape, 0.7),
                  behind=np.full(shape, np.inf), detected=detected,
                  x_top=np.where(detected, 170.0 + rng.normal(0.0, 3.0, shape), np.nan), iou_top=np.full(shape, 0.8))
    arrays.update(changes)
    assert set(arrays) == set(noise_fit.Records._fields)
    held = np.arange(sequences) % 5 == 0 if held is None else held
    np.savez(path, held_out=held, timing="{}", command="test", **arrays)
    return str(path)


def test_a_refit_refuses_records_too_few_or_not_finite(tmp_path):
    from detector import distill

    def refit(records):
        config = distill.DistillConfig(refit=True, records=records, out=str(tmp_path / "m" / "model.json"),
                                       plot=str(tmp_path / "m" / "plot.png"), overwrite=True)
        return distill.distill(config, "test", log=lambda line: None)

    for sequences, held in [(2, np.zeros(2, bool)), (0, np.zeros(0, bool))]:
        with pytest.raises(detection.NoiseModelError, match=rf"records: too few to fit in .*: {sequences} sequences "
                                                            r"to fit, 0 held out"):
            refit(_records_file(tmp_path / f"r{sequences}.npz", sequences, held))
    nan = np.full((10, 6), 2.0)
    nan[3, 4] = np.nan
    with pytest.raises(detection.NoiseModelError, match=r"nan.npz: range_m: expected finite numbers, got nan at "
                                                        r"sequence 3, step 4 \(1 such\)"):
        refit(_records_file(tmp_path / "nan.npz", 10, range_m=nan))
    (tmp_path / "text.npz").write_text("held_out,visible\n1,0\n")
    with pytest.raises(detection.NoiseModelError, match="text.npz: not a readable records file .*not a NumPy .npz"):
        refit(str(tmp_path / "text.npz"))
    assert refit(_records_file(tmp_path / "ok.npz", 10))["card"]["fit_sequences"] == 8


def test_a_refit_replaces_no_plot_or_card_unasked(tmp_path):
    from detector import distill

    records = _records_file(tmp_path / "r.npz", 10)
    (tmp_path / "README.md").write_text("mine")
    with pytest.raises(ValueError, match="out: expected a directory without a README.md"):
        distill.DistillConfig(refit=True, records=records, out=str(tmp_path / "model.json"))
    (tmp_path / "old.png").write_bytes(b"png")
    with pytest.raises(ValueError, match="plot: expected a new file"):
        distill.DistillConfig(refit=True, records=records, out=str(tmp_path / "d" / "model.json"),
                              plot=str(tmp_path / "old.png"))
    config = distill.DistillConfig(refit=True, records=records, out=str(tmp_path / "d" / "model.json"))
    assert config.plot_path == str(tmp_path / "d" / "model.png")  # beside OUT, not in the working directory
    assert distill.DistillConfig(refit=True, records=records, overwrite=True).plot_path == str(distill.SHIPPED_PLOT)


def _crowd_records_file(path, sequences: int, **cut):
    from jaxnav.noise import crowd_fit

    s, t, p, m = sequences, 5, 2, 3
    arrays = {name: np.zeros((s, t, p)) for name in crowd_fit.CrowdRecords._fields}
    arrays.update(visible=np.ones((s, t, p), bool), apart=np.full((s, t, p), np.inf), boxes=np.full((s, t, m, 4), np.nan),
                  boxes_on=np.full((s, t, m), -1), start_x=np.full(s, 170.0), start_unassociated=np.zeros(s, np.int32),
                  box_on=np.zeros((s, t), np.int32))
    arrays.update(cut)
    np.savez(path, held_out=np.arange(s) % 5 == 0, command="test", **{f"crowd_{k}": v for k, v in arrays.items()})
    return str(path)


def test_the_crowd_fit_names_records_missing_short_or_cut(tmp_path):
    from jaxnav.noise import crowd_fit

    out = str(tmp_path / "model.json")
    with pytest.raises(ValueError, match="records: expected one or more records files, comma-separated, got ''"):
        crowd_fit.CrowdFitConfig(records="", out=out)
    with pytest.raises(detection.NoiseModelError, match=r"records: expected sequences both to fit and to hold out .* "
                                                        r"got 1 sequences, 1 held out"):
        crowd_fit.run(crowd_fit.CrowdFitConfig(records=_crowd_records_file(tmp_path / "one.npz", 1), out=out),
                      log=lambda line: None)
    cut = _crowd_records_file(tmp_path / "cut.npz", 5, boxes=np.full((5, 2, 3, 4), np.nan))
    with pytest.raises(detection.NoiseModelError, match=r"cut.npz: crowd_boxes: expected shape \(5, 5, 3, 4\) .*"
                                                        r"got \(5, 2, 3, 4\)"):
        crowd_fit.load([cut])
    cut = _crowd_records_file(tmp_path / "cut2.npz", 5, box_on=np.zeros((5, 4), np.int32))
    with pytest.raises(detection.NoiseModelError, match=r"cut2.npz: crowd_box_on: expected shape \(5, 5\)"):
        crowd_fit.load([cut])


def test_numpy_integers_count_and_repeated_counts_are_named(tmp_path, env):
    from jaxnav.gym import FollowVectorEnv
    from train.matrix import MatrixConfig

    crowded = jaxnav.make_env("paper", crowd=np.int64(2))
    assert type(crowded.config.crowd) is int and crowded.config.crowd == 2
    traj = jaxnav.rollout(env, lambda obs, key: jnp.zeros(2), jax.random.key(0), num_envs=np.int64(2), num_steps=np.int32(3))
    assert traj.obs.shape[:2] == (3, 2)
    for bad in (-2, 2.5):
        with pytest.raises(ValueError, match=f"num_envs: expected a positive integer, got {bad}"):
            FollowVectorEnv(bad)
    with pytest.raises(ValueError, match=r"crowd: expected each item once \(1 is repeated\)"):
        MatrixConfig(policy=("pd=pd",), crowd=(1, 1))


def test_a_long_route_cannot_carry_more_others_than_the_env_takes():
    data = paper_scenario().to_json()
    with pytest.raises(ScenarioError, match=r"field 'crowd': expected a number of other pedestrians \(an integer in "
                                            r"\[0, 64\]\), got 100"):
        scenario_from_dict({**data, "crowd": 100})


def test_coordinator_auto_outside_a_cluster_says_what_to_give():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", "from train import distributed; distributed.join('auto')"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "ClusterError: coordinator: 'auto' found no cluster that JAX detects" in out.stderr


def test_sigterm_to_the_launcher_stops_its_processes(tmp_path):
    import signal
    import subprocess
    import sys

    (tmp_path / "sleeper.py").write_text(
        "import os, time\n"
        "open(os.path.join(os.environ['PIDS'], str(os.getpid())), 'w').close()\n"
        "time.sleep(120)\n")
    pids = tmp_path / "pids"
    pids.mkdir()
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", "PIDS": str(pids)}
    launcher = subprocess.Popen([sys.executable, "-m", "train.launch", "--module", "sleeper", "--"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(list(pids.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    children = [int(p.name) for p in pids.iterdir()]
    assert len(children) == 2
    launcher.send_signal(signal.SIGTERM)
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 128 + signal.SIGTERM
    assert "train.launch: got SIGTERM; stopping the 2 processes" in err
    for pid in children:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_a_bad_flag_through_the_launcher_is_one_usage_message():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "train.launch", "--", "--bogus", "3"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and out.stderr.count("usage:") == 1
    assert "unrecognized arguments: --bogus 3" in out.stderr and "train.launch:" not in out.stderr


def test_a_text_file_where_records_or_loop_episodes_belong_is_not_called_pickled(tmp_path):
    from eval import run
    from jaxnav.noise import crowd_fit

    text = tmp_path / "records.npz"
    text.write_text("visible,boxes\n1,2\n")
    with pytest.raises(detection.NoiseModelError, match="records.npz: not a readable records file .*not a NumPy .npz"):
        crowd_fit.load([str(text)])
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "loop_episodes.npz").write_text("pd.obs\n0\n")
    with pytest.raises(run.LoopRunError, match="loop_episodes.npz: not a NumPy .npz archive"):
        run.reused_loop(None, tmp_path, "paper", None, {})
