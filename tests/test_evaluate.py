import re
import types

import jax
import numpy as np
import pytest

from jaxnav.reward import Cause
from jaxnav.policies import make_pd_policy
from jaxnav import seeds
from train.evaluate import PAPER_TABLE2, evaluate, format_report, run_episodes, social, summarize


def test_summary_on_hand_made_episodes(env):
    obs = np.zeros((3, 2, 6))
    obs[..., 2] = [[183.0, 153.0], [173.0, 173.0], [0.0, 0.0]]  # x_box
    obs[..., 3] = [[2.5, 1.0], [2.0, 3.5], [0.0, 0.0]]  # d_ped
    obs[..., 4] = [[1.0, 0.7], [0.9, 2.0], [0.1, 0.1]]  # d_obs
    alive = np.array([[True, True], [True, True], [False, False]])
    detected = np.array([[True, False], [True, True], [False, False]])
    reward = np.array([[1.0, -2.0], [500.0, -500.0], [7.0, 7.0]])  # the last row is past the episodes' ends
    episodes = types.SimpleNamespace(obs=obs, alive=alive, detected=detected, reward=reward,
                                     cause=np.array([Cause.PATH_END, Cause.TOO_FAR]), length=np.array([2, 2]),
                                     pose=np.zeros((3, 2, 3)), box_on=np.where(detected, 0, -1),
                                     person_gap=np.full((3, 2), np.inf))
    m = summarize(episodes, env.params)
    assert m["success_rate"] == 0.5 and m["causes"]["path_end"] == 1 and m["causes"]["too_far"] == 1
    assert m["mean_abs_e_x_px"] == pytest.approx(7.5)
    assert m["mean_return"] == pytest.approx((501.0 - 502.0) / 2)
    assert m["rms_e_x_px"] == pytest.approx(np.sqrt((100 + 400) / 4))
    assert m["mean_abs_e_d_m"] == pytest.approx((0.5 + 1.0 + 0.0 + 1.5) / 4)
    assert m["in_band_1_3m"] == 0.75 and m["in_band_1.5_2.5m"] == 0.5
    assert m["lost_s_per_episode"] == pytest.approx(0.05)
    assert m["min_obstacle_m"] == pytest.approx(0.7) and m["mean_min_obstacle_m"] == pytest.approx(0.8)
    assert m["table2"]["d_ped"]["max"] == 3.5 and m["table2"]["x_box"]["median"] == 173.0
    assert m["table2"]["x_box"]["std"] == pytest.approx(np.std([183.0, 153.0, 173.0, 173.0]))


def test_social_metrics_on_hand_made_episodes(env):
    t = 5
    alive = np.array([[True, True]] * 4 + [[False, False]])
    obs = np.zeros((t, 2, 6))
    obs[..., 0] = [[0.0, 0.5], [0.1, 0.5], [0.4, 0.5], [0.9, 0.5], [0.0, 0.0]]  # v_r: episode 0 jerks, 1 does not
    obs[..., 3] = [[2.0, 2.0], [2.0, 3.5], [2.0, 2.0], [2.0, 2.0], [2.0, 2.0]]  # d_ped: one step out of the band
    box_on = np.array([[0, 0], [2, 0], [-1, 0], [0, 1], [0, 0]])
    gap = np.array([[1.0, 2.0], [0.4, 2.0], [0.2, 0.6], [0.1, 2.0], [0.0, 0.0]])  # the last row is past the ends
    pose = np.zeros((t, 2, 3))
    pose[:, 0, 0] = [0.0, 1.0, 2.0, 3.0, 3.0]  # episode 0: 3 m straight on
    pose[:, 1, 0] = [0.0, 1.0, 1.0, 1.0, 1.0]  # episode 1: 1 m, then turns on the spot by 0.5 rad twice
    pose[:, 1, 2] = [0.0, 0.0, 0.5, 0.0, 0.0]
    episodes = types.SimpleNamespace(obs=obs, alive=alive, pose=pose, box_on=box_on, person_gap=gap,
                                     cause=np.array([Cause.PERSON_COLLISION, Cause.PATH_END]))
    m = social(episodes, env.params)
    assert m["following_rate"] == pytest.approx(4 / 8)  # on the followed person and in [1, 3] m
    assert m["wrong_person_share"] == pytest.approx(2 / 8)
    assert m["intrusion_share"] == pytest.approx(3 / 8)  # under 0.5 m: 0.4, 0.2, 0.1
    assert m["min_person_m"] == pytest.approx(0.1) and m["mean_min_person_m"] == pytest.approx((0.1 + 0.6) / 2)
    assert m["person_collisions"] == 1
    assert m["path_irregularity_rad_per_m"] == pytest.approx(1.0 / 4.0)
    jerk = np.array([0.2, 0.2]) / env.params.robot.dt**2  # episode 0's second differences; episode 1's are 0
    assert m["rms_jerk_mps3"] == pytest.approx(np.sqrt(np.sum(jerk**2) / 4))
    no_crowd = social(types.SimpleNamespace(**{**vars(episodes), "person_gap": np.full((t, 2), np.inf)}), env.params)
    assert "min_person_m" not in no_crowd and "intrusion_share" not in no_crowd


def test_the_pd_on_the_paper_map_follows_the_path_to_its_end(env):
    """Independent checks: a successful episode lasts as long as the pedestrian needs to walk the
    rest of its path from its start, at 0.7 m/s; the report prints the metrics and the paper's
    row as they are."""
    pd = make_pd_policy(env.params)
    episodes = run_episodes(env, pd, seeds.stream(0, "evaluation"), 32)
    m = evaluate(env, pd, num_episodes=32, seed=0)
    # The evaluation of seed 0 is the evaluation stream's episodes: its return is theirs, summed by hand.
    by_hand = float(np.where(episodes.alive, episodes.reward, 0.0).sum(0).mean())
    assert m["mean_return"] == pytest.approx(by_hand, rel=1e-6)
    assert m["mean_return"] != pytest.approx(evaluate(env, pd, num_episodes=32, seed=1)["mean_return"], rel=1e-6)
    assert m["success_rate"] > 0.9 and m["episodes"] == sum(m["causes"].values()) == 32
    ok = episodes.cause == Cause.PATH_END
    remaining = env.params.world.path_length - episodes.start_ped_s[ok]
    np.testing.assert_allclose(episodes.length[ok] * 0.1, remaining / 0.7, atol=0.1 + 1e-3)
    report = format_report(m, "PD", "PD")
    paper_mean = [float(x) for x in re.search(r"paper  mean\s+(.*)", report).group(1).split()]
    assert paper_mean == [PAPER_TABLE2["PD"][c][0] for c in ("v_r", "w_r", "x_box", "d_ped")]
    ours = float(re.search(r"mean_abs_e_x_px\s+(\S+)", report).group(1))
    assert ours == pytest.approx(m["mean_abs_e_x_px"], abs=1e-4)


def test_each_purpose_draws_its_own_episodes(env):
    """The evaluation's starts are never the tuning, selection, expert or training starts, for any
    seed a command uses by default (0) or a user might pick (1)."""
    from jax.sharding import Mesh

    from train.config import DDPGConfig
    from train.learner import AXIS, make_learner

    def poses(array):
        return {tuple(p) for p in np.round(np.asarray(array), 5)}

    learner = make_learner(DDPGConfig(buffer_size=1024, learning_starts=0), env, Mesh(jax.devices()[:1], (AXIS,)))
    policy = make_pd_policy(env.params)
    actor = learner.actor.init(jax.random.key(0), np.zeros(6))
    sets = {}
    for seed in (0, 1):
        for purpose in seeds.PURPOSES:
            key = seeds.stream(seed, purpose)
            if purpose == "training":  # the learner's 512 envs at their first step
                first = learner.init(key, actor).shards.envs.state.pipeline_state
                sets[purpose, seed] = poses(first.pose.reshape(-1, 3))
            else:  # run_episodes' starts: one step of 1000 episodes
                sets[purpose, seed] = poses(run_episodes(env, policy, key, 1000, max_steps=1).start_pose)
    for (purpose, seed), starts in sets.items():
        assert len(starts) == (512 if purpose == "training" else 1000)
        if purpose != "evaluation":
            for s in (0, 1):
                assert not starts & sets["evaluation", s], (purpose, seed, s)
    assert sets["evaluation", 0] != sets["evaluation", 1]
    with pytest.raises(ValueError, match="purpose: expected one of"):
        seeds.stream(0, "testing")
