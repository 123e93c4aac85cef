import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav import robot


def test_constant_command_traces_an_arc_of_radius_v_over_w():
    v, w, dt = 0.6, 0.4, 0.1
    pose = jnp.array([3.0, 2.0, 0.3])
    radius = v / w
    centre = np.array([3.0 - radius * np.sin(0.3), 2.0 + radius * np.cos(0.3)])
    vel = jnp.array([v, w])
    for k in range(1, 60):
        pose = robot.integrate(pose, vel, dt)
        assert abs(np.linalg.norm(np.asarray(pose[:2]) - centre) - radius) < 1e-5
        expected = (0.3 + w * dt * k + np.pi) % (2 * np.pi) - np.pi
        assert abs(float(pose[2]) - expected) < 1e-5


def test_zero_turn_rate_drives_straight():
    pose = robot.integrate(jnp.array([1.0, 1.0, np.pi / 4]), jnp.array([1.0, 0.0]), 0.5)
    np.testing.assert_allclose(pose, [1.0 + 0.5 / np.sqrt(2), 1.0 + 0.5 / np.sqrt(2), np.pi / 4], atol=1e-6)


def test_limits_hold_for_any_action_nan_included():
    params = jaxnav.make_env().params
    key_v, key_a = jax.random.split(jax.random.key(0))
    vel = jax.random.uniform(key_v, (5000, 2), minval=jnp.array([0.0, -0.5]), maxval=jnp.array([1.0, 0.5]))
    actions = 10 * jax.random.normal(key_a, (5000, 2))
    actions = actions.at[::7, 0].set(jnp.nan).at[::11, 1].set(jnp.inf).at[::13, 1].set(-jnp.inf)
    new = jax.vmap(lambda v, a: robot.apply_action(v, a, params.robot))(vel, actions)
    assert bool(jnp.isfinite(new).all())
    assert float(new[:, 0].min()) >= 0.0 and float(new[:, 0].max()) <= 1.0
    assert float(jnp.abs(new[:, 1]).max()) <= 0.5
    assert float(jnp.abs(new[:, 0] - vel[:, 0]).max()) <= 0.2 + 1e-6
    assert float(jnp.abs(new[:, 1] - vel[:, 1]).max()) <= 0.5 + 1e-6
    np.testing.assert_allclose(new[::7, 0], vel[::7, 0], atol=1e-7)  # NaN counts as no change


def test_action_scaling_matches_the_paper_increments():
    params = jaxnav.make_env().params
    new = robot.apply_action(jnp.array([0.5, 0.0]), jnp.array([1.0, -1.0]), params.robot)
    np.testing.assert_allclose(new, [0.7, -0.5], atol=1e-6)
