import numpy as np
import pytest

from jaxnav.reward import Cause
from train.evaluate import evaluate, format_report, summarize
from train.pd import make_pd_policy


def test_summary_on_hand_made_episodes(env):
    obs = np.zeros((3, 2, 6))
    obs[..., 2] = [[183.0, 153.0], [173.0, 173.0], [0.0, 0.0]]  # x_box
    obs[..., 3] = [[2.5, 1.0], [2.0, 3.5], [0.0, 0.0]]  # d_ped
    obs[..., 4] = [[1.0, 0.7], [0.9, 2.0], [0.1, 0.1]]  # d_obs
    alive = np.array([[True, True], [True, True], [False, False]])
    detected = np.array([[True, False], [True, True], [False, False]])
    reward = np.array([[1.0, -2.0], [500.0, -500.0], [7.0, 7.0]])  # the last row is past the episodes' ends
    m = summarize({"obs": obs, "alive": alive, "detected": detected, "reward": reward,
                   "cause": np.array([Cause.PATH_END, Cause.TOO_FAR]), "length": np.array([2, 2])}, env.params)
    assert m["success_rate"] == 0.5 and m["causes"]["path_end"] == 1 and m["causes"]["too_far"] == 1
    assert m["mean_abs_e_x_px"] == pytest.approx(7.5)
    assert m["mean_return"] == pytest.approx((501.0 - 502.0) / 2)
    assert m["rms_e_x_px"] == pytest.approx(np.sqrt((100 + 400) / 4))
    assert m["mean_abs_e_d_m"] == pytest.approx((0.5 + 1.0 + 0.0 + 1.5) / 4)
    assert m["in_band_1_3m"] == 0.75 and m["in_band_1.5_2.5m"] == 0.5
    assert m["lost_s_per_episode"] == pytest.approx(0.05)
    assert m["min_obstacle_m"] == pytest.approx(0.7) and m["mean_min_obstacle_m"] == pytest.approx(0.8)
    assert m["table2"]["d_ped"]["max"] == 3.5 and m["table2"]["x_box"]["median"] == 173.0


def test_evaluate_the_pd_on_the_paper_map(env):
    m = evaluate(env, make_pd_policy(), num_episodes=32, seed=0)
    assert m["episodes"] == 32 and sum(m["causes"].values()) == 32
    assert m["success_rate"] > 0.9
    stats = m["table2"]["x_box"]
    assert stats["min"] <= stats["median"] <= stats["max"]
    assert m == evaluate(env, make_pd_policy(), num_episodes=32, seed=0)  # seeded
    assert "paper  mean" in format_report(m, "PD", "PD")
