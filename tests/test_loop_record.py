"""`python -m eval.record`: the YOLOv5s recorded along closed-loop episodes, in the layout the
noise model's fit reads."""

import numpy as np
import pytest

from eval import record
from eval.config import WEIGHTS
from jaxnav.noise import fit as noise_fit


@pytest.mark.skipif(not WEIGHTS.is_file(), reason="no shipped weights")
def test_twenty_closed_loop_steps_record_true_and_detected_boxes(tmp_path, capsys):
    out = tmp_path / "loop.npz"
    record.main(["--controllers", "pd,rl-explore", "--scenario", "paper", "--episodes", "1", "--max-steps", "20",
                 "--out", str(out), "--threads", "1"])
    records, held, info, command = noise_fit.read_records(out)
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
    with pytest.raises(noise_fit.detection.NoiseModelError, match="bad.npz: not a readable records file"):
        noise_fit.read_records(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(noise_fit.detection.NoiseModelError, match="other.npz: not a records file"):
        noise_fit.read_records(tmp_path / "other.npz")


@pytest.mark.slow  # 34 s in a suite run on 2026-12-24; the crowd fit on stand-ins (test_distill) stays in the suite
@pytest.mark.skipif(not WEIGHTS.is_file(), reason="no shipped weights")
def test_crowd_records_fit_the_crowd_table_and_replay_the_loops_association(tmp_path, capsys):
    from jaxnav.noise import crowd_fit
    from jaxnav import detection
    from jaxnav.env import make_env

    out = tmp_path / "crowd.npz"
    record.main(["--controllers", "pd,rl-explore", "--scenario", "paper", "--episodes", "1", "--max-steps", "20",
                 "--crowd", "2", "--out", str(out), "--threads", "1"])
    records, held, commands = crowd_fit.load([str(out)])
    assert records.visible.shape == (2, 20, 3) and records.boxes.shape == (2, 20, 4, 4)
    assert commands[0].endswith("--crowd 2 --out " + str(out) + " --threads 1")
    assert records.visible[..., 0].all() and np.isfinite(records.boxes[..., 0]).any()
    on = records.boxes_on[np.isfinite(records.boxes[..., 0])]
    assert ((on >= -1) & (on <= 2)).all() and (on == 0).mean() > 0.5  # most boxes on the followed person
    assert np.isnan(records.boxes[records.boxes_on < -1]).all()
    # The env's association over the boxes as given reproduces whom the loop's robot box was on.
    np.testing.assert_array_equal(crowd_fit.replay_detector(make_env("paper").params, records), records.box_on)
    model_out = tmp_path / "model.json"
    crowd_fit.main(["--records", str(out), "--out", str(model_out), "--replicates", "2"])
    said = capsys.readouterr().out
    assert "association replayed on the detector's boxes gives the loop's: 100.0% of steps" in said
    model = detection.load_noise_model(model_out)
    alone = crowd_fit.alone_bin()
    assert float(model.crowd_detect[alone]) == 1.0 and float(model.crowd_merge[alone]) == 0.0
    assert (model_out.parent / "model_crowd.md").read_text().startswith("# model.json: the crowd table")
    shipped = detection.load_noise_model()
    np.testing.assert_array_equal(model.p_stay, shipped.p_stay)  # the one-person tables as they were
    env = make_env("paper", crowd=2, detector=model)
    import jax

    state = jax.jit(env.step)(jax.jit(env.reset)(jax.random.key(0)), np.zeros(2, np.float32))
    assert np.isfinite(np.asarray(state.obs)).all()
    with pytest.raises(SystemExit):
        crowd_fit.main(["--records", str(out), "--out", str(model_out)])
    assert "out: expected a new file (it exists; pass --overwrite" in capsys.readouterr().err


def test_records_without_a_crowd_are_refused_by_the_crowd_fit(tmp_path):
    from jaxnav.noise import crowd_fit

    np.savez(tmp_path / "plain.npz", held_out=np.zeros(1, bool), command="x", visible=np.zeros((1, 2), bool))
    with pytest.raises(crowd_fit.detection.NoiseModelError, match="plain.npz: no crowd records .* --crowd N"):
        crowd_fit.load([str(tmp_path / "plain.npz")])
