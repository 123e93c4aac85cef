import jax.numpy as jnp
import pytest

import jaxnav
from jaxnav.reward import Cause, evaluate


@pytest.fixture(scope="module")
def params():
    return jaxnav.make_env().params


def _eval(params, x_box=173.0, d_ped=2.0, detected=True, d_obs=2.0, clearance=2.0, lost_steps=0, steps=10,
          at_end=False):
    r, cause = evaluate(params, jnp.float32(x_box), jnp.float32(d_ped), jnp.bool_(detected), jnp.float32(d_obs),
                        jnp.float32(clearance), jnp.int32(lost_steps), jnp.int32(steps), jnp.bool_(at_end))
    return float(r), Cause(int(cause))


def test_centred_at_2_m_pays_500(params):
    assert _eval(params, x_box=173.5, d_ped=2.05) == (500.0, Cause.RUNNING)


def test_held_values_never_pay_500(params):
    """Centred on values held from an earlier detection: the tracking term of those values (0
    here), not +500 (docs/world.md: the +500 needs a detection this step)."""
    assert _eval(params, x_box=173.0, d_ped=2.0, detected=False, lost_steps=3) == (0.0, Cause.RUNNING)
    r, _ = _eval(params, x_box=173.5, d_ped=2.05, detected=False, lost_steps=1)
    assert abs(r - (-10.0 * 0.05**2 - 1e-3 / (1 + 4.0 * 0.05**2) * 0.25)) < 1e-5


def test_tracking_term_is_the_paper_formula(params):
    r, cause = _eval(params, x_box=203.0, d_ped=2.3)
    e_x, e_d = 30.0, 0.3
    expected = -10.0 * e_d**2 - 1e-3 / (1 + 4.0 * e_d**2) * e_x**2
    assert cause == Cause.RUNNING and abs(r - expected) < 1e-5
    assert -3.0 < r < -0.5  # of order 1 near the target


@pytest.mark.parametrize(
    "kwargs, reward, cause",
    [
        (dict(d_obs=0.5), -500.0, Cause.COLLISION),
        (dict(d_obs=0.49, x_box=173.0, d_ped=2.0), -500.0, Cause.COLLISION),  # penalty beats +500
        (dict(clearance=0.29), -500.0, Cause.COLLISION),  # touching something on the blind side
        (dict(d_ped=3.01), -500.0, Cause.TOO_FAR),
        (dict(d_ped=0.99), -500.0, Cause.TOO_CLOSE),
        (dict(lost_steps=41), -500.0, Cause.LOST),  # more than 4 s without a detection
    ],
)
def test_every_terminal_cause(params, kwargs, reward, cause):
    assert _eval(params, **kwargs) == (reward, cause)


def test_lost_for_exactly_4_s_goes_on(params):
    assert _eval(params, lost_steps=40)[1] == Cause.RUNNING


def test_path_end_and_time_limit_keep_the_tracking_reward(params):
    assert _eval(params, at_end=True) == (500.0, Cause.PATH_END)
    r, cause = _eval(params, x_box=183.0, steps=1200)
    assert cause == Cause.TIME_LIMIT and abs(r - (-0.1)) < 1e-6
    assert _eval(params, steps=1199)[1] == Cause.RUNNING


def test_a_depth_glitch_costs_less_than_failing_and_only_the_true_distance_ends_the_episode(params):
    def with_truth(d_ped, d_true):
        r, cause = evaluate(params, jnp.float32(173.0), jnp.float32(d_ped), jnp.bool_(True), jnp.float32(2.0),
                            jnp.float32(2.0), jnp.int32(0), jnp.int32(10), jnp.bool_(False), jnp.float32(d_true))
        return float(r), Cause(int(cause))

    # the box missed the body and read a wall 8 m away while the person is 2 m ahead: the tracking
    # term sees d_ped clipped to the 3 m edge of the band, and the episode goes on
    r, cause = with_truth(8.0, 2.0)
    assert cause == Cause.RUNNING and abs(r - (-10.0 * 1.0**2)) < 1e-5
    assert with_truth(2.0, 3.2) == (-500.0, Cause.TOO_FAR)  # the person really is too far
    assert with_truth(2.0, 0.9) == (-500.0, Cause.TOO_CLOSE)
    assert _eval(params, d_ped=8.0) == (-500.0, Cause.TOO_FAR)  # without the truth: the paper, literally
