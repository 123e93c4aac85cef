"""Detection models: what the policy observes of the true target (SPEC: Detection in training).

A detection model is a pytree (so it can live in the env's `Params` and be vmapped) with
`num_uniforms` (how many U(0, 1) variates it needs per step) and `sample(u, target) ->
Detection`. The env draws those uniforms with its own per-step draw, so a model adds no random
key splits to the step. `jaxnav.camera.Target` carries the conditions a distilled, table-driven
model looks up: range, bearing, true x_box and image speed. The default is an ideal detector
plus Gaussian pixel noise; the distilled YOLOv5s table plugs in the same way.
"""

import math
from typing import ClassVar, NamedTuple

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
    num_uniforms: ClassVar[int] = 2

    def sample(self, u: jnp.ndarray, target: Target) -> Detection:
        """Args: u (2,) iid U(0, 1); target: the true target. Returns: the detection."""
        found = target.visible & (u[0] < self.p_detect)
        z = math.sqrt(2.0) * jax.lax.erf_inv(2.0 * u[1] - 1.0)  # a standard normal
        return Detection(found, target.x_box + self.sigma_px * z)
