"""Random streams by purpose: the evaluation's episodes are never training, tuning or selection
episodes.

Every purpose draws from its own key, `fold_in(key(seed), crc32(purpose))`, so the same seed
gives unrelated episodes for different purposes and the same episodes for the same purpose.
"""

from __future__ import annotations

import zlib

import jax

PURPOSES = {
    "evaluation": "the final report's episodes (train.evaluate, the DDPG final comparison, eval)",
    "selection": "the DDPG's periodic evaluations that choose the kept actor",
    "tuning": "the PD tuner's episodes (python -m train.pd)",
    "expert": "the PD episodes that behaviour cloning learns from, and its split and batches",
    "training": "the DDPG's networks, envs, exploration noise and replay sampling",
    "recording": "the closed-loop detector runs that the noise model is fitted on (eval.record)",
}


def stream(seed: int, purpose: str) -> jax.Array:
    """The typed PRNG key of `purpose`'s stream (one of `PURPOSES`) for `seed`."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose: expected one of {', '.join(PURPOSES)}, got {purpose!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed: expected an integer, got {seed!r}")
    return jax.random.fold_in(jax.random.key(seed), zlib.crc32(purpose.encode()))
