"""jaxnav.gym: Gymnasium's env checker on the single env, our own checks of the vector env's
spaces, seeding and next-step auto-reset, and 1,000 steps of a Gymnasium-style loop."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from jaxnav.gym import FollowGymEnv, FollowVectorEnv

pytestmark = pytest.mark.xdist_group("gym")


def test_the_single_env_passes_gymnasiums_checker():
    env = FollowGymEnv()
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="action: expected finite values of shape"):
        env.step(np.array([np.nan, 0.0]))


@pytest.fixture(scope="module")
def vec():
    return FollowVectorEnv(16)


def test_the_vector_env_is_seeded_and_in_its_spaces(vec):
    a, _ = vec.reset(seed=3)
    b, _ = vec.reset(seed=3)
    c, _ = vec.reset(seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert vec.observation_space.contains(a) and a.shape == (16, 6)
    assert vec.action_space.shape == (16, 2) and vec.single_action_space.high.tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match=r"action: expected finite values of shape \(16, 2\)"):
        vec.step(np.zeros((3, 2)))


def test_a_thousand_steps_of_a_gymnasium_loop_with_next_step_resets(vec):
    rng = np.random.default_rng(0)
    obs, _ = vec.reset(seed=0)
    ended = np.zeros(16, bool)
    episodes, resets_checked = 0, 0
    for _ in range(1000):
        actions = rng.uniform(-1, 1, (16, 2)).astype(np.float32)
        obs, reward, terminated, truncated, info = vec.step(actions)
        assert vec.observation_space.contains(obs) and reward.shape == (16,) and np.all(np.isfinite(reward))
        # The step after an ending shows the new episode's start: the robot at rest, nothing paid.
        if ended.any():
            np.testing.assert_array_equal(obs[ended, :2], 0.0)
            assert np.all(reward[ended] == 0.0) and not (terminated[ended] | truncated[ended]).any()
            resets_checked += int(ended.sum())
        ended = terminated | truncated
        assert np.all(info["cause"][ended] != 0) and np.all(info["cause"][~ended] == 0)
        episodes += int(ended.sum())
    assert episodes > 50 and resets_checked > 50
