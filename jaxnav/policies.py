"""Demo policies for notebooks, benchmarks and plots (the tuned PD expert lives in `train`)."""

import jax
import jax.numpy as jnp


def follower(obs: jnp.ndarray, key: jax.Array | None = None) -> jnp.ndarray:
    """A crude proportional follower on (x_box, d_ped); obs (6,) -> normalised action (2,).

    Speeds up when the pedestrian is beyond 2 m, turns towards the box centre; ignores obstacles.
    """
    dv = 2.0 * (obs[3] - 2.0) - 0.5 * (obs[0] - 0.7)
    dw = -0.02 * (obs[2] - 173.0) - obs[1]
    return jnp.clip(jnp.stack([dv, dw]), -1.0, 1.0)


def random_policy(obs: jnp.ndarray, key: jax.Array) -> jnp.ndarray:
    """Uniform random actions in [-1, 1]^2."""
    return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)
