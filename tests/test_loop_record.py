"""`python -m eval.record`: the YOLOv5s recorded along closed-loop episodes, in the layout the
noise model's fit reads."""

import numpy as np
import pytest

from detector import distill
from eval import record
from eval.config import WEIGHTS


@pytest.mark.skipif(not WEIGHTS.is_file(), reason="no shipped weights")
def test_twenty_closed_loop_steps_record_true_and_detected_boxes(tmp_path, capsys):
    out = tmp_path / "loop.npz"
    record.main(["--controllers", "pd,rl-explore", "--scenario", "paper", "--episodes", "1", "--max-steps", "20",
                 "--out", str(out), "--threads", "1"])
    records, held, info, command = distill.read_records(out)
    assert records.visible.shape == (2, 20) and held.tolist() == [True, False]  # one episode in five, by episode
    assert info["controllers"] == ["pd", "rl-explore"] and command.startswith("python -m eval.record")
    # The person starts 1.5-2.5 m ahead, near the image centre: in view, and found on most steps.
    assert records.visible.all()
    assert records.range_m.min() > 1.0 and records.range_m.max() < 3.5
    assert records.detected.mean() > 0.6
    hit = records.detected & records.visible
    assert (records.iou_top[hit] > 0.3).mean() > 0.9  # the best box is on the renderer's box of the person
    assert np.abs(records.x_top[hit] - records.x_true[hit]).max() < 40
    assert np.isnan(records.x_top[~records.detected]).all()
    with np.load(out) as saved:
        assert saved["turn_rate"].shape == (2, 20) and saved["controller"].tolist() == [0, 1]
        assert saved["pose"].shape == (2, 20, 3)
    with pytest.raises(SystemExit):
        record.main(["--scenario", "paper", "--out", str(out)])
    assert "out: expected a new file (it exists; pass --overwrite" in capsys.readouterr().err


def test_bad_record_settings_are_refused_before_work(tmp_path, capsys):
    for flags, match in ((["--controllers", "pd,mpc"], "controllers: expected a comma-separated list"),
                         (["--scenario", "heldout"], "scenario: expected a comma-separated list of maps"),
                         (["--chunk", "30", "--max-steps", "20"], "max_steps: expected an integer >= 30"),
                         (["--explore-sigma", "0.2"], "explore_sigma: expected two non-negative numbers")):
        with pytest.raises(SystemExit):
            record.main([*flags, "--out", str(tmp_path / "x.npz")])
        assert match in capsys.readouterr().err, flags
    assert not (tmp_path / "x.npz").exists()


def test_a_records_file_that_is_not_one_is_named(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(distill.detection.NoiseModelError, match="bad.npz: not a readable records file"):
        distill.read_records(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(distill.detection.NoiseModelError, match="other.npz: not a records file"):
        distill.read_records(tmp_path / "other.npz")
