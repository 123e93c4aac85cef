"""Detection models: what the policy observes of the true target (SPEC: Detection in training).

A detection model is a pytree (so it can live in the env's `Params` and be vmapped) with a method
`sample(key, target) -> Detection`. `jaxnav.camera.Target` carries the conditions a distilled,
table-driven model looks up: range, bearing, true x_box and image speed. The default here is an
ideal detector plus Gaussian pixel noise; the distilled YOLOv5s table plugs in the same way.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.camera import Target


class Detection(NamedTuple):
    detected: jnp.ndarray  # () bool
    x_box: jnp.ndarray  # () px, the detector's box centre column (meaningless if not detected)


@struct.dataclass
class GaussianDetector:
    """Ideal detector plus noise: a visible pedestrian is found with probability `p_detect`, its
    box centre off by N(0, sigma_px^2) pixels; no false positives."""

    p_detect: float = 1.0
    sigma_px: float = 2.0  # px

    def sample(self, key: jax.Array, target: Target) -> Detection:
        key_miss, key_px = jax.random.split(key)
        found = target.visible & (jax.random.uniform(key_miss) < self.p_detect)
        x_box = target.x_box + self.sigma_px * jax.random.normal(key_px)
        return Detection(found, x_box)
