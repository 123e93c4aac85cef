import json
import os

import pytest

from jaxnav import bench, plot


def test_bench_prints_and_writes_json_and_leaves_the_environment_alone(tmp_path, capsys):
    path = tmp_path / "bench.json"
    environment = dict(os.environ)
    bench.main(["--batch", "2", "--cases", "policy-obs", "--env-steps", "100", "--repeats", "2", "--json", str(path)])
    assert dict(os.environ) == environment  # no XLA_FLAGS for later subprocesses
    out = capsys.readouterr().out
    results = json.loads(path.read_text())["results"]
    (r,) = results
    assert (r["case"], r["num_envs"], r["num_steps"]) == ("policy-obs", 2, 50)
    assert r["steps_per_s"] == pytest.approx(2 * 50 / r["best_s"], rel=1e-3)  # env-steps over the best run's time
    assert f"best policy-obs: {r['steps_per_s']:,} env-steps/s at 2 envs" in out


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "map.png"
    plot.main(["--out", str(out), "--steps", "50"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("main, argv", [
    (bench.main, ["--batch", "0"]), (bench.main, ["--devices", "0"]), (plot.main, ["--out", "x.png", "--steps", "0"]),
])
def test_bad_arguments_are_rejected_before_work(main, argv, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert "expected" in capsys.readouterr().err


@pytest.mark.parametrize("module", ["train.bc", "train.evaluate", "train.pd", "detector.events", "train.ddpg",
                                    "jaxnav.plot", "eval.run"])
def test_a_bad_scenario_ends_with_its_own_message(module, tmp_path, capsys):
    import importlib

    main = importlib.import_module(module).main
    argv = ["--scenario", str(tmp_path / "nowhere.json"), "--out", str(tmp_path / "out")]
    if module == "train.evaluate":
        argv = ["--policy", "pd", "--scenario", str(tmp_path / "nowhere.json")]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    message = str(exit_info.value.code) + capsys.readouterr().err
    assert "nowhere.json: no such scenario file (built-in scenarios: paper)" in message
    assert "Traceback" not in message


@pytest.mark.parametrize("module, config", [("train.bc", "BCConfig"), ("train.ddpg", "DDPGConfig")])
def test_help_gives_each_flag_its_meaning_and_default(module, config, capsys):
    import dataclasses
    import importlib

    from train import flags

    mod = importlib.import_module(module)
    cls = getattr(mod, config) if hasattr(mod, config) else importlib.import_module("train.config").DDPGConfig
    with pytest.raises(SystemExit):
        mod.parse_config(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    docs = flags.field_docs(cls)
    for field in dataclasses.fields(cls):
        assert field.name in docs, f"{config}.{field.name} has no docstring"
        assert docs[field.name][:40] in text, field.name
        assert f"(default: {field.default if not isinstance(field.default, tuple) else list(field.default)})" in text
