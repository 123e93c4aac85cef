import json

import numpy as np
import pytest

import jaxnav
from jaxnav.maps import load_scenario
from jaxnav.scenario import SCENARIO_DIR, ScenarioError, paper_scenario, save_scenario
from jaxnav.world import build_world


def test_json_round_trip(tmp_path):
    scenario = paper_scenario()
    save_scenario(scenario, tmp_path / "s.json")
    assert load_scenario(tmp_path / "s.json") == scenario


def test_the_builtin_paper_map_is_its_shipped_json_file():
    data = json.loads((SCENARIO_DIR / "paper.json").read_text())
    scenario = load_scenario("paper")
    assert scenario == paper_scenario() and scenario.size == (21.0, 12.0) == tuple(data["size"])
    assert len(scenario.boxes) == 6 and len(scenario.circles) == 2 and scenario.path[0] == (10.5, 6.0)


def test_paper_path_is_a_smooth_figure_eight_of_about_70_m():
    world = build_world(paper_scenario(), sensor_radius=6.0)
    assert 65.0 < world.path_length < 75.0
    xy = np.asarray(world.path_xy)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    np.testing.assert_allclose(step, world.path_ds, rtol=0.05)
    heading = np.unwrap(np.asarray(world.path_heading))
    curvature = np.abs(np.diff(heading)) / world.path_ds
    assert curvature.max() < 1.0 / 1.5 + 0.1  # corners rounded with 1.5 m arcs
    np.testing.assert_allclose(xy[0], [10.5, 6.0], atol=1e-6)
    np.testing.assert_allclose(xy[-1], [15.5, 10.5], atol=1e-3)


def _write(tmp_path, data):
    path = tmp_path / "bad.json"
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _good():
    return paper_scenario().to_json()


@pytest.mark.parametrize(
    "change, field",
    [
        (lambda d: d["walls"].__setitem__(1, [0, 0, 1]), "walls[1]"),
        (lambda d: d["boxes"].__setitem__(0, [5, 5, 4, 6]), "boxes[0]"),
        (lambda d: d["circles"].__setitem__(1, [1, 1, -0.2]), "circles[1]"),
        (lambda d: d.__setitem__("path", [[1, 1]]), "path"),
        (lambda d: d.pop("size"), "size"),
        (lambda d: d.__setitem__("speed", "fast"), "speed"),
        (lambda d: d.__setitem__("colour", "red"), "colour"),
        (lambda d: d["start"].__setitem__("distance", [3, 1]), "start.distance"),
    ],
)
def test_a_broken_file_names_the_file_and_the_field(tmp_path, change, field):
    data = _good()
    change(data)
    path = _write(tmp_path, data)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and f"'{field}'" in str(err.value)


def test_not_json_and_missing_files_are_named(tmp_path):
    path = _write(tmp_path, "{ walls: oops")
    with pytest.raises(ScenarioError, match="bad.json: not valid JSON"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="nowhere.json: no such scenario file"):
        jaxnav.make_env(str(tmp_path / "nowhere.json"))


def test_make_env_rejects_unknown_and_malformed_parameters():
    with pytest.raises(TypeError, match="lidar_nosie"):
        jaxnav.make_env(lidar_nosie=0.0)
    with pytest.raises(ValueError, match="lidar_noise"):
        jaxnav.make_env(lidar_noise="none")
    with pytest.raises(ValueError, match="lidar_mode"):
        jaxnav.make_env(lidar_mode="sparse")
