import json
import os

import pytest

from jaxnav import bench, plot
from train import bench as train_bench
from train import launch


def test_bench_prints_and_writes_json_and_leaves_the_environment_alone(tmp_path, capsys):
    path = tmp_path / "bench.json"
    environment = dict(os.environ)
    # The plain case runs in the plot's test below (slow); this one with keys of another PRNG.
    bench.main(["--batch", "2", "--cases", "policy-obs@rbg", "--env-steps", "100", "--repeats", "2", "--json",
                str(path)])
    assert dict(os.environ) == environment  # no XLA_FLAGS for later subprocesses
    out = capsys.readouterr().out
    results = json.loads(path.read_text())["results"]
    (r,) = results
    assert (r["case"], r["num_envs"], r["num_steps"]) == ("policy-obs@rbg", 2, 50)
    assert r["steps_per_s"] == pytest.approx(2 * 50 / r["best_s"], rel=1e-3)  # env-steps over the best run's time
    assert f"best policy-obs@rbg: {r['steps_per_s']:,} env-steps/s at 2 envs" in out


def test_bench_cases_take_a_prng_and_refuse_unknown_ones():
    assert bench.split_case("crowd-8@unsafe_rbg") == ("crowd-8", "unsafe_rbg")
    assert bench.split_case("policy-obs") == ("policy-obs", "threefry2x32")
    assert bench.case_options("crowd-3@rbg") == {"lidar_mode": "nearest", "crowd": 3}
    for case in ("policy-obs@philox", "crowd-8@philox"):
        with pytest.raises(ValueError, match=rf"cases: expected one of .* optionally @rbg or @unsafe_rbg, got '{case}'"):
            bench.BenchConfig(cases=(case,))


@pytest.mark.slow  # 31 s in a suite run on 2026-12-24 (two cases compiled); the test above measures a case the same way
def test_bench_plot_sweeps_envs_and_crowd_sizes_into_one_png(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "SWEEP_ENVS", (2,))
    monkeypatch.setattr(bench, "SWEEP_CROWDS", (3,))
    monkeypatch.setattr(bench, "SWEEP_CROWD_ENVS", 2)
    png, path = tmp_path / "scaling.png", tmp_path / "bench.json"
    bench.main(["--plot", str(png), "--env-steps", "100", "--repeats", "1", "--json", str(path)])
    results = json.loads(path.read_text())["results"]
    assert [(r["case"], r["num_envs"]) for r in results] == [("policy-obs", 2), ("crowd-3", 2)]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {png}" in capsys.readouterr().out


def test_train_bench_all_reduces_what_the_learner_does(capsys):
    import jax
    from jax.sharding import Mesh

    from jaxnav import make_env
    from train.config import DDPGConfig
    from train.learner import make_learner

    agent = make_learner(DDPGConfig(), make_env(), Mesh(jax.devices()[:1], ("env",))).abstract.agent
    count = lambda tree: sum(x.size for x in jax.tree.leaves(tree))  # noqa: E731
    sizes = (2 + count(agent.critic), 1 + count(agent.actor))  # + the losses and the mean Q
    assert train_bench.vector_sizes() == sizes
    train_bench.main(["--no-learner", "--updates", "10", "--repeats", "1"])
    out = capsys.readouterr().out
    assert f"all-reduced per update: {sizes[0]:,} + {sizes[1]:,} floats ({4 * sum(sizes):,} bytes)" in out
    assert "us per update with the two all-reduces" in out


def test_plot_writes_a_png(tmp_path):
    out = tmp_path / "map.png"
    plot.main(["--out", str(out), "--steps", "50"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("main, argv", [
    (bench.main, ["--batch", "0"]), (bench.main, ["--devices", "0"]),
    (bench.main, ["--cases", "crowd-65"]), (bench.main, ["--plot", "scaling.jpg"]),
    (plot.main, ["--out", "x.png", "--steps", "0"]),
    (launch.main, ["--processes", "0", "--", "--out", "x"]), (launch.main, ["--module", "train/ddpg"]),
    (train_bench.main, ["--updates", "0"]),
])
def test_bad_arguments_are_rejected_before_work(main, argv, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert "expected" in capsys.readouterr().err


@pytest.mark.parametrize("module", ["train.bc", "train.evaluate", "train.pd", "jaxnav.eventcam.__main__", "train.ddpg",
                                    "jaxnav.plot", "eval.run"])
def test_a_bad_scenario_ends_with_its_own_message(module, tmp_path, capsys):
    import importlib

    main = importlib.import_module(module).main
    argv = ["--scenario", str(tmp_path / "nowhere.json"), "--out", str(tmp_path / "out")]
    if module in ("jaxnav.plot", "train.pd"):
        argv[-1] += ".png" if module == "jaxnav.plot" else ".json"
    if module == "train.evaluate":
        argv = ["--policy", "pd", "--scenario", str(tmp_path / "nowhere.json")]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    message = str(exit_info.value.code) + capsys.readouterr().err
    assert "nowhere.json: no such scenario file (built-in scenarios: paper; generated: procedural:SEED" in message
    assert "Traceback" not in message


COMMANDS = {  # every `python -m` command and the config dataclass its flags come from
    "jaxnav.bench": "jaxnav.bench.BenchConfig", "jaxnav.plot": "jaxnav.plot.PlotConfig",
    "jaxnav.oracle": "jaxnav.oracle.OracleRun",
    "jaxnav.gym": "jaxnav.gym.GymBenchConfig", "jaxnav.eventcam.__main__": "jaxnav.eventcam.__main__.EventsConfig",
    "train.bc": "train.bc.BCConfig", "train.ddpg": "train.config.DDPGConfig", "train.pd": "train.pd.TuneConfig",
    "train.evaluate": "train.evaluate.EvaluateConfig", "train.matrix": "train.matrix.MatrixConfig",
    "train.export": "train.export.ExportConfig", "detector.dataset": "detector.dataset.DatasetConfig",
    "detector.train": "detector.train.TrainConfig", "detector.card": "detector.card.CardConfig",
    "detector.infer": "detector.infer.InferConfig", "detector.bench": "detector.bench.BenchConfig",
    "detector.distill": "detector.distill.DistillConfig", "jaxnav.noise.crowd_fit": "jaxnav.noise.crowd_fit.CrowdFitConfig",
    "eval.run": "eval.config.EvalConfig",
    "eval.history": "eval.history.HistoryConfig", "eval.record": "eval.record.RecordConfig",
    "train.launch": "train.launch.LaunchConfig", "train.bench": "train.bench.BenchConfig",
}


def test_every_command_is_listed():
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    found = {str(p.relative_to(root).with_suffix("")).replace("/", ".") for package in ("jaxnav", "train", "detector", "eval")
             for p in (root / package).rglob("*.py") if 'if __name__ == "__main__":' in p.read_text()
             and (p.name == "__main__.py" or not p.name.startswith("_"))}  # _private scripts are not commands
    assert found <= set(COMMANDS), found - set(COMMANDS)


@pytest.mark.parametrize("module", COMMANDS)
def test_help_gives_each_flag_its_meaning_and_default(module, capsys):
    import dataclasses
    import importlib

    from jaxnav import flags

    path, _, name = COMMANDS[module].rpartition(".")
    cls = getattr(importlib.import_module(path), name)
    with pytest.raises(SystemExit) as exit_info:
        importlib.import_module(module).main(["--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    docs = flags.field_docs(cls)
    for field in dataclasses.fields(cls):
        assert field.name in docs, f"{name}.{field.name} has no docstring"
        assert docs[field.name][:40] in text, field.name
        if field.default is not dataclasses.MISSING:  # compared without white space: argparse wraps anywhere
            default = list(field.default) if isinstance(field.default, tuple) else field.default
            assert "".join(f"(default: {default})".split()) in "".join(text.split()), field.name


def test_field_docs_reads_the_literal_below_each_field():
    import dataclasses

    from jaxnav import flags

    @dataclasses.dataclass(frozen=True)
    class Example:
        rate: float = 0.5  # a comment is not a doc
        """Steps per second [Hz]."""
        name: str = "x"
        undocumented: int = 1
        """Two lines,
        folded."""

        def method(self):
            """Not a field's."""

    assert flags.field_docs(Example) == {"rate": "Steps per second [Hz].", "undocumented": "Two lines, folded."}


def test_parse_types_flags_by_annotation_and_names_a_bad_field(capsys):
    import dataclasses

    from jaxnav import flags

    @dataclasses.dataclass(frozen=True)
    class Example:
        path: str
        """Positional."""
        sizes: tuple[int, ...] = (1, 2)
        """Several."""
        limit: int | None = None
        """Optional."""
        fast: bool = False
        """A switch."""

        def __post_init__(self):
            flags.require("limit", self.limit, self.limit is None or self.limit > 0, "a positive integer")

    got = flags.parse(Example, ["p", "--sizes", "3", "4", "--limit", "5", "--fast"], "x", "", positional=("path",))
    assert got == Example("p", (3, 4), 5, True)
    assert flags.parse(Example, ["p"], "x", "", positional=("path",)) == Example("p")
    with pytest.raises(SystemExit):
        flags.parse(Example, ["p", "--limit", "0"], "x", "", positional=("path",))
    assert "limit: expected a positive integer, got 0" in capsys.readouterr().err
