"""Surface of Active Events (paper Sec. 3.2, Eq. 1) from event arrays, in JAX.

Events are four equal-length arrays (t [us], x [px], y [px], p in {0 OFF, 1 ON}) sorted by time,
padded to a fixed length with `valid` marking the real ones, so one compiled function serves any
number of events. For each pixel and polarity the last event of the window gives
255 (t_e - t_init) / dt; pixels with no event are 0.

Windows (paper Sec. 4.3):
- fixed-time E_dt(t): the events with t - dt < t_e <= t; t_init = t - dt.
- fixed-count E_N(t): the N latest events with t_e <= t; t_init is the first of them, dt the time
  they span (a window of one instant gives 255 to its pixels).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

WIDTH, HEIGHT = 346, 260  # DAVIS346
WINDOW_US = 10_000  # 10 ms (paper Sec. 4.4)


class Events(NamedTuple):
    """Events sorted by time; every field (N,). Padding rows have valid False."""

    t: jnp.ndarray  # int64 or int32 us (relative to any origin)
    x: jnp.ndarray  # int32 column, 0 .. width - 1
    y: jnp.ndarray  # int32 row, 0 .. height - 1
    p: jnp.ndarray  # int32 polarity: 1 ON (brighter), 0 OFF
    valid: jnp.ndarray  # bool


def sae(events: Events, t_init, dt, in_window: jnp.ndarray, width: int = WIDTH, height: int = HEIGHT) -> jnp.ndarray:
    """(2, height, width) float32 SAE in [0, 255]: channel 0 OFF, 1 ON (paper Eq. 1).

    Args:
      events: the events; in_window (N,) bool: those that belong to the window.
      t_init, dt: () the window's start and length in us.
    """
    value = 255.0 * (events.t - t_init).astype(jnp.float32) / jnp.maximum(dt, 1).astype(jnp.float32)
    value = jnp.where(dt > 0, value, 255.0)
    keep = in_window & events.valid
    # Dropped events scatter out of range; events are sorted, so the max is the last one's value.
    flat = jnp.where(keep, (events.p * height + events.y) * width + events.x, 2 * height * width)
    image = jnp.zeros(2 * height * width, jnp.float32).at[flat].max(jnp.where(keep, value, 0.0), mode="drop")
    return image.reshape(2, height, width)


def fixed_time(events: Events, t, dt=WINDOW_US, width: int = WIDTH, height: int = HEIGHT) -> jnp.ndarray:
    """SAE of E_dt(t): events with t - dt < t_e <= t."""
    t_init = t - dt
    return sae(events, t_init, jnp.asarray(dt), (events.t > t_init) & (events.t <= t), width, height)


def fixed_count(events: Events, t, count: int, width: int = WIDTH, height: int = HEIGHT) -> jnp.ndarray:
    """SAE of E_N(t): the `count` latest valid events with t_e <= t."""
    eligible = events.valid & (events.t <= t)
    rank_from_end = jnp.cumsum(eligible[::-1])[::-1]  # 1 for the latest eligible event
    in_window = eligible & (rank_from_end <= count)
    big = jnp.iinfo(events.t.dtype).max
    t_first = jnp.min(jnp.where(in_window, events.t, big))
    t_last = jnp.max(jnp.where(in_window, events.t, jnp.iinfo(events.t.dtype).min))
    t_first = jnp.where(jnp.any(in_window), t_first, t_last)
    return sae(events, t_first, jnp.maximum(t_last - t_first, 0), in_window, width, height)


def composite(image: jnp.ndarray) -> jnp.ndarray:
    """(height, width) the SAE as PEDRo shows it: 0.5 ON + 0.5 OFF, in [0, 255]."""
    return 0.5 * image[1] + 0.5 * image[0]


def detector_input(image: jnp.ndarray) -> jnp.ndarray:
    """(3, height, width) float32 in [0, 1]: the composite in three channels, as PEDRo's frames
    are stored (a grey image read as RGB), so a detector trained on PEDRo sees the same input."""
    gray = composite(image) / 255.0
    return jnp.broadcast_to(gray, (3,) + gray.shape)


def pad(t, x, y, p, length: int | None = None) -> Events:
    """Events from arrays (numpy or jax), padded to `length` (default: their own length).

    Times become int32 microseconds: pass them relative to an origin (a recording's first
    event, say), within about 35 minutes of it.
    """
    t = np.asarray(t)
    n = len(t)
    length = n if length is None else length
    if length < n:
        raise ValueError(f"pad: {n} events do not fit a length of {length}")
    if n and (t.min() < 0 or t.max() >= np.iinfo(np.int32).max):
        raise ValueError(f"pad: times must lie in [0, 2**31) us from their origin, got {t.min()} .. {t.max()}")
    extra = length - n
    # Padding sorts after every real event.
    t = np.concatenate([t.astype(np.int32), np.full(extra, np.iinfo(np.int32).max, np.int32)])

    def grow(a):
        return np.concatenate([np.asarray(a).astype(np.int32), np.zeros(extra, np.int32)])

    return Events(jnp.asarray(t), jnp.asarray(grow(x)), jnp.asarray(grow(y)), jnp.asarray(grow(p)),
                  jnp.arange(length) < n)


fixed_time_jit = jax.jit(fixed_time, static_argnames=("width", "height"))
fixed_count_jit = jax.jit(fixed_count, static_argnames=("count", "width", "height"))
