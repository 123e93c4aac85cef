"""Ornstein-Uhlenbeck exploration noise, one process per action dimension (paper Table 1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ou_step(x: jnp.ndarray, key: jax.Array, mu, theta, sigma, dt: float = 1.0) -> jnp.ndarray:
    """One step of dx = theta (mu - x) dt + sigma sqrt(dt) dW, elementwise.

    Args:
      x: (..., A) current noise; mu, theta, sigma: (A,) or scalars, per action dimension.
      key: PRNG key; dt: step length in the process's time unit (one control step by default).
    Returns:
      the next noise, same shape as x. With theta = 0 (the paper's dv) it is a random walk, so
      callers reset it at each episode start.
    """
    return ou_update(x, jax.random.normal(key, x.shape, x.dtype), mu, theta, sigma, dt)


def ou_update(x: jnp.ndarray, z: jnp.ndarray, mu, theta, sigma, dt: float = 1.0) -> jnp.ndarray:
    """`ou_step` with its standard normals `z` (shape of x) drawn by the caller."""
    mu, theta, sigma = (jnp.asarray(p, x.dtype) for p in (mu, theta, sigma))
    return x + theta * (mu - x) * dt + sigma * jnp.sqrt(dt) * z


def ou_stationary_std(theta, sigma, dt: float = 1.0):
    """Standard deviation of the stationary process (theta > 0) of the discretised OU step."""
    a = 1.0 - jnp.asarray(theta) * dt
    return jnp.asarray(sigma) * jnp.sqrt(dt / (1.0 - a * a))
