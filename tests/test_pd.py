import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.camera import DAVIS346
from jaxnav.policies import EasedGains, PDGains, eased_action, make_pd_policy, pd_action
from jaxnav.scenario import Scenario, StartRegion

STRAIGHT = Scenario(
    name="straight", size=(80.0, 10.0),
    walls=((0, 0, 80, 0), (80, 0, 80, 10), (80, 10, 0, 10), (0, 10, 0, 0)), boxes=(), circles=(),
    path=((2.0, 5.0), (78.0, 5.0)), speed=0.7,
    start=StartRegion(distance=(2.5, 2.5), lateral=(0.4, 0.4), heading=(0.15, 0.15), path_fraction=(0.0, 0.0)),
)


def test_pd_settles_behind_a_pedestrian_walking_straight():
    env = jaxnav.make_env(STRAIGHT, lidar_noise=0.0, depth_noise_2m=0.0,
                          detector=jaxnav.GaussianDetector(sigma_px=0.0))
    traj = jaxnav.rollout(env, make_pd_policy(env.params), jax.random.key(0), num_envs=1, num_steps=1000)
    assert not bool(traj.done[:900].any())
    obs = np.asarray(traj.obs[600:900, 0])  # 60 to 90 s after the start
    assert np.abs(obs[:, 3] - 2.0).max() < 0.2
    assert np.abs(obs[:, 2] - 173.0).max() < 10.0


def test_pd_turns_away_from_a_close_obstacle_ahead(env):
    gains = PDGains()
    centred = np.array([0.6, 0.0, 173.0, 2.0, 3.0, 0.0])
    left_obstacle = centred.copy()
    left_obstacle[4:] = [0.6, 0.5]  # 0.6 m away, 0.5 rad to the left
    assert abs(float(pd_action(gains, env.params, centred)[1])) < 1e-6
    assert float(pd_action(gains, env.params, left_obstacle)[1]) < 0  # turn right
    assert float(pd_action(gains, env.params, left_obstacle)[0]) < float(pd_action(gains, env.params, centred)[0])


def test_pd_reads_the_targets_focal_length_and_limits_from_the_env():
    """One owner per number: an env built with other targets, focal length or increment limits
    gets an expert that agrees with it (hand-computed actions)."""
    gains = PDGains(kp_d=1.0, kd_d=0.0, v_ff=0.5, kp_x=0.01, kd_x=1e-3)
    obs = jnp.array([0.5, 0.1, 200.0, 2.5, 5.0, 0.0])
    params = jaxnav.make_env(x_target=200.0, d_target=2.5, davis=DAVIS346.replace(fx=400.0), dv_max=0.1, dw_max=0.25).params
    # v_target = 0.5 + 1.0 (2.5 - 2.5) = 0.5; w_target = -0.01 (200 - 200) - 1e-3 * 400 * 0.1 = -0.04
    np.testing.assert_allclose(pd_action(gains, params, obs), [0.0 / 0.1, (-0.04 - 0.1) / 0.25], rtol=1e-5)
    default = jaxnav.make_env().params  # x_target 173, d_target 2, fx 293, limits 0.2, 0.5
    expected = [(0.5 + 0.5 - 0.5) / 0.2, (-0.01 * 27 - 1e-3 * 293 * 0.1 - 0.1) / 0.5]
    np.testing.assert_allclose(pd_action(gains, default, obs), np.clip(expected, -1, 1), rtol=1e-5)


def test_pd_actions_stay_normalised(env):
    obs = np.random.default_rng(0).uniform([0, -0.5, 0, 0.5, 0.02, -2], [1, 0.5, 346, 4, 5.6, 2], (1000, 6))
    actions = np.asarray(jax.vmap(lambda o: pd_action(PDGains(), env.params, o))(obs))
    assert np.abs(actions).max() <= 1.0


def test_tuned_gains_are_saved_and_used_by_the_evaluation_and_bc(tmp_path, monkeypatch, capsys):
    from train import bc, evaluate, pd

    monkeypatch.setattr(pd, "TUNE_GRID", {"kp_x": (0.002, 0.024)})
    path = tmp_path / "gains.json"
    pd.main(["--episodes", "8", "--out", str(path)])
    assert f"wrote {path}" in capsys.readouterr().out
    tuned = PDGains.load(path)
    assert tuned.kp_x in (0.002, 0.024) and tuned.replace(kp_x=PDGains().kp_x) == PDGains()

    bad = PDGains(kp_x=0.0, kp_d=0.0, v_ff=0.0)  # never moves: loses the pedestrian
    bad.save(tmp_path / "bad.json")
    evaluate.main(["--policy", "pd", "--gains", str(tmp_path / "bad.json"), "--episodes", "8"])
    assert "success 0.0%" in capsys.readouterr().out
    env = jaxnav.make_env()
    obs, actions, _, _ = bc.expert_data(env, make_pd_policy(env.params, bad), jax.random.key(0), 4)
    assert len(obs) == 0  # no successful episode to learn from
    with pytest.raises(SystemExit, match="bad.json"):
        bc.main(["--pd-gains", str(tmp_path / "bad.json"), "--expert-episodes", "4", "--out", str(tmp_path / "b")])


def test_a_broken_gains_file_is_reported_by_path(tmp_path):
    (tmp_path / "g.json").write_text('{"kp_x": "fast"}')
    with pytest.raises(ValueError, match="g.json: kp_x: expected a finite number, got .fast."):
        PDGains.load(tmp_path / "g.json")
    (tmp_path / "h.json").write_text('{"kq_x": 1.0}')
    with pytest.raises(ValueError, match="h.json: unknown gain 'kq_x'"):
        PDGains.load(tmp_path / "h.json")


def test_the_eased_pd_is_the_pd_on_a_straight_and_eases_off_in_a_turn(env):
    """Driving straight with a small centring error it acts as the PD; turning at 0.4 rad/s with
    the person 0.3 m behind the target it drives at the turning law's speed (0.7 + 1.5 * 0.3 m/s,
    not the PD's 0.6 + 4 * 0.3), and a box far off centre turns it no faster than its bound."""
    p, gains = env.params, EasedGains()
    straight = jnp.array([0.6, 0.0, 175.0, 2.3, 3.0, 0.0])
    np.testing.assert_allclose(eased_action(gains, p, straight), pd_action(gains.pd, p, straight), rtol=1e-6)
    turning = jnp.array([1.0, 0.4, 173.0, 2.3, 3.0, 0.0])
    v_target = 0.7 + 1.5 * 0.3
    np.testing.assert_allclose(eased_action(gains, p, turning)[0], (v_target - 1.0) / p.robot.dv_max, rtol=1e-5)
    off = jnp.array([0.6, -1.0, 300.0, 2.0, 3.0, 0.0])  # the PD asks -0.024 * 127 = -3 rad/s
    bound = gains.w_cap + gains.k_turn * abs(float(np.arctan2(p.camera.davis.cx - 300.0, p.camera.davis.fx)))
    assert float(pd_action(gains.pd, p, off)[1]) == -1.0
    np.testing.assert_allclose(eased_action(gains, p, off)[1], (-bound + 1.0) / p.robot.dw_max, rtol=1e-5)
