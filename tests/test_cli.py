import json

import pytest

from jaxnav import bench, plot


def test_bench_prints_and_writes_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    bench.main(["--batch", "2", "--env-steps", "100", "--repeats", "1", "--json", str(path)])
    out = capsys.readouterr().out
    assert "best policy-obs:" in out and "best full-scan:" in out
    results = json.loads(path.read_text())["results"]
    assert {r["case"] for r in results} == {"policy-obs", "full-scan"}
    assert all(r["steps_per_s"] > 0 and r["num_envs"] == 2 for r in results)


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
