import jax
import numpy as np

import jaxnav
from jaxnav.scenario import Scenario, StartRegion
from train.pd import PDGains, make_pd_policy, pd_action

STRAIGHT = Scenario(
    name="straight", size=(80.0, 10.0),
    walls=((0, 0, 80, 0), (80, 0, 80, 10), (80, 10, 0, 10), (0, 10, 0, 0)), boxes=(), circles=(),
    path=((2.0, 5.0), (78.0, 5.0)), speed=0.7,
    start=StartRegion(distance=(2.5, 2.5), lateral=(0.4, 0.4), heading=(0.15, 0.15), path_fraction=(0.0, 0.0)),
)


def test_pd_settles_behind_a_pedestrian_walking_straight():
    env = jaxnav.make_env(STRAIGHT, lidar_noise=0.0, depth_noise_2m=0.0,
                          detector=jaxnav.GaussianDetector(sigma_px=0.0))
    traj = jaxnav.rollout(env, make_pd_policy(), jax.random.key(0), num_envs=1, num_steps=1000)
    assert not bool(traj.done[:900].any())
    obs = np.asarray(traj.obs[600:900, 0])  # 60 to 90 s after the start
    assert np.abs(obs[:, 3] - 2.0).max() < 0.2
    assert np.abs(obs[:, 2] - 173.0).max() < 10.0


def test_pd_turns_away_from_a_close_obstacle_ahead():
    gains = PDGains()
    centred = np.array([0.6, 0.0, 173.0, 2.0, 3.0, 0.0])
    left_obstacle = centred.copy()
    left_obstacle[4:] = [0.6, 0.5]  # 0.6 m away, 0.5 rad to the left
    assert abs(float(pd_action(gains, centred)[1])) < 1e-6
    assert float(pd_action(gains, left_obstacle)[1]) < 0  # turn right
    assert float(pd_action(gains, left_obstacle)[0]) < float(pd_action(gains, centred)[0])  # slow down


def test_pd_actions_stay_normalised():
    obs = np.random.default_rng(0).uniform([0, -0.5, 0, 0.5, 0.02, -2], [1, 0.5, 346, 4, 5.6, 2], (1000, 6))
    actions = np.asarray(jax.vmap(lambda o: pd_action(PDGains(), o))(obs))
    assert np.abs(actions).max() <= 1.0
