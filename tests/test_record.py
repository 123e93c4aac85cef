"""jaxnav.record: an episode written as MCAP reads back with the mcap reader (channels, schemas,
counts, timestamps); bad episodes and paths are named and leave nothing behind."""

import numpy as np
import pytest

from jaxnav.env import make_env
from jaxnav.record import RecordError, record_episode

pytestmark = pytest.mark.xdist_group("record")


def _episode(steps=25, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.cumsum(rng.normal(0, 0.05, (steps, 3)), 0) + [3.0, 3.0, 0.0]
    obs = rng.uniform(0, 1, (steps, 6))
    sae = rng.integers(0, 255, (steps, 2, 260, 346)).astype(np.float32)
    boxes = np.tile([150.0, 60.0, 190.0, 220.0], (steps, 1))
    boxes[3] = np.nan  # a missed step
    return dict(pose=pose, ped_xy=pose[:, :2] + 2.0, obs=obs, detected=~np.isnan(boxes[:, 0]), reward=obs[:, 0],
                scan=rng.uniform(0.5, 5.6, (steps, 683)), lidar_fov=4.19, sae=sae, det_box=boxes,
                true_box=np.tile([151.0, 61.0, 191.0, 221.0], (steps, 1)))


def test_an_episode_reads_back_with_its_channels_schemas_counts_and_times(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    env = make_env("paper")
    episode = _episode()
    path = record_episode(tmp_path / "episode.mcap", env.scenario, env.params.world, env.params.robot.dt, **episode)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schemas == {"/map": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform",
                           "/tracking": "google.protobuf.Struct", "/lidar": "foxglove.LaserScan",
                           "/camera/sae": "foxglove.CompressedImage", "/camera/boxes": "foxglove.ImageAnnotations"}
        counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
        assert counts == {"/map": 1, "/tf": 50, "/tracking": 25, "/lidar": 25, "/camera/sae": 25, "/camera/boxes": 25}
        messages = list(reader.iter_decoded_messages(topics=["/tracking", "/camera/boxes", "/tf"]))
    by_topic = {}
    for _, channel, message, decoded in messages:
        by_topic.setdefault(channel.topic, []).append((message.log_time, decoded))
    tracking = by_topic["/tracking"]
    assert [t for t, _ in tracking] == [int(round((i + 1) * 0.1 * 1e9)) for i in range(25)]
    assert tracking[5][1]["x_box"] == pytest.approx(episode["obs"][5, 2])
    assert tracking[3][1]["detected"] is False and tracking[4][1]["detected"] is True
    boxes = [d for _, d in by_topic["/camera/boxes"]]
    assert len(boxes[3].points) == 1 and len(boxes[4].points) == 2  # only the true box where none was found
    robot = [d for _, d in by_topic["/tf"] if d.child_frame_id == "robot"]
    assert robot[7].translation.x == pytest.approx(episode["pose"][7, 0])


def test_nans_and_unwritable_paths_are_named_and_leave_no_file(tmp_path):
    env = make_env("paper")
    episode = _episode(steps=6)
    episode["obs"][4, 3] = np.nan
    with pytest.raises(RecordError, match="obs: not finite at step 4"):
        record_episode(tmp_path / "bad.mcap", env.scenario, env.params.world, env.params.robot.dt, **episode)
    with pytest.raises(RecordError, match="nowhere/x.mcap: cannot write here"):
        record_episode(tmp_path / "nowhere" / "x.mcap", env.scenario, env.params.world, env.params.robot.dt, **_episode(6))
    assert list(tmp_path.iterdir()) == []


def test_the_plot_command_writes_its_episode_as_mcap(tmp_path):
    from mcap.reader import make_reader

    from jaxnav import plot

    plot.main(["--out", str(tmp_path / "map.png"), "--steps", "40", "--mcap", str(tmp_path / "demo.mcap")])
    with open(tmp_path / "demo.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts["/tracking"] == 40 and counts["/tf"] == 80 and "/lidar" not in counts
