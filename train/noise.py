"""Ornstein-Uhlenbeck exploration noise, one process per action dimension (paper Table 1)."""

from __future__ import annotations

import jax.numpy as jnp


def ou_update(x: jnp.ndarray, z: jnp.ndarray, mu, theta, sigma, dt: float = 1.0) -> jnp.ndarray:
    """One step of dx = theta (mu - x) dt + sigma sqrt(dt) dW, elementwise.

    Args:
      x: (..., A) current noise; z: standard normals of x's shape, drawn by the caller (the
        learner draws a whole call's at once); mu, theta, sigma: (A,) or scalars, per action
        dimension; dt: step length in the process's time unit (one control step by default).
    Returns:
      the next noise, same shape as x. With theta = 0 (the paper's dv) it is a random walk, so
      callers reset it at each episode start.
    """
    mu, theta, sigma = (jnp.asarray(p, x.dtype) for p in (mu, theta, sigma))
    return x + theta * (mu - x) * dt + sigma * jnp.sqrt(dt) * z
