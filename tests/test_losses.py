import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.losses import actor_loss, clipped_double_q, critic_loss, schedule, smoothed, soft_update, td_target
from train.networks import Actor, Critic


def test_td_target_bootstraps_except_from_terminal_states():
    y = td_target(jnp.array([1.0, -500.0, 2.0]), jnp.array([False, True, False]), jnp.array([10.0, 10.0, -4.0]), 0.99)
    np.testing.assert_allclose(y, [1.0 + 9.9, -500.0, 2.0 - 3.96], rtol=1e-6)


def test_critic_loss_on_hand_computed_values_and_no_gradient_into_the_target():
    q, y = jnp.array([1.0, 2.0, 4.0]), jnp.array([0.0, 2.0, 1.0])
    assert float(critic_loss(q, y)) == pytest.approx((1 + 0 + 9) / 3)
    grad_y = jax.grad(lambda y: critic_loss(q, y))(y)
    np.testing.assert_array_equal(grad_y, 0.0)
    np.testing.assert_allclose(jax.grad(lambda q: critic_loss(q, y))(q), 2 * (q - y) / 3)


def test_actor_loss_gradient_climbs_the_critic():
    actor = Actor((30, 30))
    obs = jnp.asarray(np.random.default_rng(0).uniform([0, -0.5, 0, 1, 0.02, -2], [1, 0.5, 346, 3, 5.6, 2], (256, 6)))
    params = actor.init(jax.random.key(0), obs)

    def q_of(params):  # a hand-made critic that prefers the action (0.3, -0.2)
        a = actor.apply(params, obs)
        return -jnp.sum((a - jnp.array([0.3, -0.2])) ** 2, -1)

    loss = lambda p: actor_loss(q_of(p))
    grads = jax.grad(loss)(params)
    stepped = jax.tree.map(lambda p, g: p - 0.05 * g, params, grads)
    assert float(loss(stepped)) < float(loss(params))
    assert float(actor_loss(jnp.array([1.0, 3.0]))) == -2.0


def test_anchor_adds_the_scaled_pull_toward_the_anchor_actions():
    q = jnp.array([-2.0, 4.0])  # mean -Q = -1, mean |Q| = 3
    action, anchor_action = jnp.array([[0.5, 0.0], [0.0, 0.0]]), jnp.array([[0.0, 0.0], [0.0, 1.0]])
    assert float(actor_loss(q, action, anchor_action, 0.0)) == -1.0
    # mean squared distance (0.25 + 1) / 2 = 0.625, times 0.4 x 3
    assert float(actor_loss(q, action, anchor_action, 0.4)) == pytest.approx(-1.0 + 0.4 * 3 * 0.625)
    pull = jax.grad(lambda a: actor_loss(jax.lax.stop_gradient(q), a, anchor_action, 0.4))(action)
    np.testing.assert_allclose(pull, 0.4 * 3 * 2 * (action - anchor_action) / 2)  # toward the anchor


def test_soft_update():
    target, online = {"w": jnp.array([0.0, 10.0])}, {"w": jnp.array([1.0, 0.0])}
    np.testing.assert_allclose(soft_update(target, online, 0.001)["w"], [0.001, 9.99])
    np.testing.assert_array_equal(soft_update(target, online, 1.0)["w"], online["w"])


def test_critic_shape_matches_table_1():
    critic = Critic((30, 30))
    params = critic.init(jax.random.key(0), jnp.zeros((4, 6)), jnp.zeros((4, 2)))
    assert critic.apply(params, jnp.zeros((4, 6)), jnp.zeros((4, 2))).shape == (4,)
    kernels = [leaf.shape for leaf in jax.tree.leaves(params) if leaf.ndim == 2]
    assert kernels == [(8, 30), (30, 30), (30, 1)]


def test_td3_target_takes_the_smaller_critic_and_smoothing_is_clipped():
    next_qs = jnp.array([[10.0, -3.0, 7.0], [8.0, 2.0, 7.5]])  # two target critics, three rows
    np.testing.assert_array_equal(clipped_double_q(next_qs), [8.0, -3.0, 7.0])
    y = td_target(jnp.array([1.0, 1.0, 1.0]), jnp.array([False, False, True]), clipped_double_q(next_qs), 0.9)
    np.testing.assert_allclose(y, [1.0 + 7.2, 1.0 - 2.7, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(clipped_double_q(next_qs[:1]), next_qs[0])  # one critic: DDPG
    action, eps = jnp.array([[0.0, 0.9], [0.5, -0.95]]), jnp.array([[10.0, 0.1], [-0.5, -10.0]])
    np.testing.assert_allclose(smoothed(action, eps, noise=0.2, clip=0.5), [[0.5, 0.92], [0.4, -1.0]], rtol=1e-6)


def test_schedule_delays_the_actor_and_the_targets():
    learn, targets = (np.asarray(x) for x in schedule(jnp.arange(8), policy_delay=2, critic_warmup=3))
    assert targets.tolist() == [True, False, True, False, True, False, True, False]
    assert learn.tolist() == [False, False, False, False, True, False, True, False]
    learn, targets = (np.asarray(x) for x in schedule(jnp.arange(4), policy_delay=1, critic_warmup=0))
    assert learn.all() and targets.all()  # DDPG
