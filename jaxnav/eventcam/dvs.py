"""A DVS pixel array in the way of ESIM / v2e: events from log-intensity sub-frames, in JAX.

Each pixel keeps a reference log intensity. Between two sub-frames its log intensity moves
linearly; every crossing of the reference +- C (C+ for ON, C- for OFF, per pixel: N(C, sigma)
fixed at power-on) is an event, time-stamped where the line crosses it, and moves the reference by
one threshold. An event within `refractory_us` of the pixel's previous one is dropped (the
reference still moves). At most `max_per_interval` events per pixel and sub-frame interval are
kept, the latest ones: with sub-frames 2.5 ms apart and a 1 ms refractory period no more than 3
can pass anyway; with longer intervals more can, and `Dense.dropped` counts those left out
(`slots_needed` says how many an interval length needs). Noise, as in v2e: shot noise (events of random polarity at `shot_rate_hz` per
pixel) and leak (the reference drifts down at `leak_rate_hz` thresholds per second, so idle pixels
fire ON now and then).

A window's events come out dense: `Dense` holds each pixel's latest event per polarity and, when
asked for, every event per sub-frame interval and slot. `sae_of` reads the SAE (paper Eq. 1) off
the latest ones, the fast path; `events_of` lists all events (t, x, y, p) sorted by time, for the
same SAE code that reads real recordings (`jaxnav.eventcam.sae`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.eventcam import sae

NO_EVENT = -1.0  # time offset of an empty slot


@struct.dataclass
class DVSParams:
    """Pixel thresholds and noise. Presets: `PRESETS` (after v2e's `clean` and `noisy`)."""

    c_on: float = 0.2  # log-intensity ON threshold
    c_off: float = 0.2  # OFF threshold
    sigma_c: float = 0.03  # per-pixel threshold spread (std)
    refractory_us: float = 1000.0
    shot_rate_hz: float = 0.0  # per pixel
    leak_rate_hz: float = 0.0  # per pixel, in thresholds per second
    log_eps: float = 0.01  # log(I + eps): keeps dark pixels from firing on rounding noise
    max_per_interval: int = struct.field(pytree_node=False, default=3)


PRESETS = {
    "clean": DVSParams(sigma_c=0.03, refractory_us=1000.0, shot_rate_hz=0.0, leak_rate_hz=0.0),
    "noisy": DVSParams(sigma_c=0.05, refractory_us=1000.0, shot_rate_hz=5.0, leak_rate_hz=0.1),
}


@struct.dataclass
class Pixels:
    """The sensor's state between windows."""

    ref: jnp.ndarray  # (H, W) reference log intensity
    c_on: jnp.ndarray  # (H, W) this pixel's ON threshold
    c_off: jnp.ndarray  # (H, W)
    last_event: jnp.ndarray  # (H, W) us, time of the last event (-inf: none yet)
    log_frame: jnp.ndarray  # (H, W) log intensity of the last sub-frame
    t: jnp.ndarray  # () us, time of the last sub-frame


class Dense(NamedTuple):
    """A window's events: each pixel's latest per polarity, and (if asked for) every event, per
    sub-frame interval and slot."""

    t0: jnp.ndarray  # () us, the window's start (the previous sub-frame's time)
    last_on: jnp.ndarray  # (H, W) us after t0 of the pixel's latest ON event, NO_EVENT if none
    last_off: jnp.ndarray  # (H, W) the same for OFF
    dt: jnp.ndarray | None  # (S, K + 1, H, W) us after t0, NO_EVENT for an empty slot
    on: jnp.ndarray | None  # (S, K + 1, H, W) bool
    dropped: jnp.ndarray  # () int32, events beyond the max_per_interval kept per pixel and interval


def slots_needed(params: DVSParams, interval_us: float) -> int:
    """The most events one pixel can pass in a sub-frame interval of `interval_us` (refractory
    period apart): more than `max_per_interval` and some are dropped."""
    if params.refractory_us <= 0:
        return 1 << 30
    return int(interval_us // params.refractory_us) + 1


def log_intensity(params: DVSParams, intensity: jnp.ndarray) -> jnp.ndarray:
    return jnp.log(intensity + params.log_eps)


def power_on(params: DVSParams, key: jax.Array, intensity: jnp.ndarray, t_us) -> Pixels:
    """A sensor that has just seen `intensity` (H, W) at time `t_us`: no event pending."""
    key_on, key_off = jax.random.split(key)
    shape = intensity.shape
    c_on = jnp.maximum(params.c_on + params.sigma_c * jax.random.normal(key_on, shape), 0.01)
    c_off = jnp.maximum(params.c_off + params.sigma_c * jax.random.normal(key_off, shape), 0.01)
    log = log_intensity(params, intensity)
    return Pixels(log, c_on, c_off, jnp.full(shape, -jnp.inf), log, jnp.asarray(t_us, jnp.float32))


def simulate(params: DVSParams, pixels: Pixels, intensities: jnp.ndarray, times_us: jnp.ndarray, key: jax.Array,
             every_event: bool = True):
    """Events while the sensor sees `intensities` (S, H, W) at `times_us` (S,), after pixels.t.

    Returns: (pixels after the last sub-frame, Dense events of the window). With every_event
    False only the latest events per pixel are kept (all the SAE needs; much less memory).
    """
    t0 = pixels.t
    k = params.max_per_interval
    slot = jnp.arange(k, dtype=jnp.float32)[:, None, None]  # 0 = the latest crossing

    def interval(carry, xs):
        pixels, latest_on, latest_off, dropped = carry
        intensity, t1, u = xs
        log1 = log_intensity(params, intensity)
        span = t1 - pixels.t
        ref = pixels.ref - params.leak_rate_hz * pixels.c_on * span * 1e-6  # leak: drifts towards ON
        rise = log1 - ref
        n_on = jnp.floor(jnp.maximum(rise, 0.0) / pixels.c_on)
        n_off = jnp.floor(jnp.maximum(-rise, 0.0) / pixels.c_off)
        on = n_on > 0
        n = jnp.where(on, n_on, n_off)
        step = jnp.where(on, pixels.c_on, -pixels.c_off)
        # Crossing i (1..n) is at level ref + i step, at fraction (ref + i step - log0) / delta of
        # the interval: equally spaced in time. Those that pass the refractory period are i0,
        # i0 + m, i0 + 2m, ... <= n; the slots hold the latest of them (slot 0 the latest).
        delta = log1 - pixels.log_frame
        delta = jnp.where(jnp.abs(delta) < 1e-9, 1e-9, delta)
        frac0 = (ref - pixels.log_frame) / delta  # fraction at "crossing 0"
        frac_step = step / delta  # > 0 where n > 0
        span_safe = jnp.maximum(span, 1e-6)
        gate = (pixels.last_event + params.refractory_us - pixels.t) / span_safe  # earliest allowed fraction
        i0 = jnp.maximum(1.0, jnp.ceil((gate - frac0) / jnp.maximum(frac_step, 1e-9) - 1e-6))
        m = jnp.maximum(1.0, jnp.ceil(params.refractory_us / (frac_step * span_safe) - 1e-6))
        survivors = jnp.where(i0 <= n, jnp.floor((n - i0) / m) + 1, 0.0)
        i = i0[None] + (survivors[None] - 1 - slot) * m[None]
        exists = slot < survivors[None]
        dropped = dropped + jnp.sum(jnp.maximum(survivors - k, 0.0)).astype(jnp.int32)
        t_cross = pixels.t + jnp.clip(frac0[None] + i * frac_step[None], 0.0, 1.0) * span
        times = jnp.where(exists, t_cross - t0, NO_EVENT)
        last = jnp.where(survivors > 0, t_cross[0], pixels.last_event)
        polarity = jnp.broadcast_to(on[None], times.shape) if every_event else None
        # Shot noise: one uniform per pixel gives occurrence, then (rescaled) polarity and time.
        p_shot = params.shot_rate_hz * span * 1e-6
        shot = u < p_shot
        v = u / jnp.maximum(p_shot, 1e-30)
        shot_on = v < 0.5
        shot_t = pixels.t + jnp.where(shot_on, 2 * v, 2 * v - 1) * span
        shot_ok = shot & (shot_t - last >= params.refractory_us)
        last = jnp.where(shot_ok, jnp.maximum(last, shot_t), last)
        shot_rel = jnp.where(shot_ok, shot_t - t0, NO_EVENT)
        latest_on = jnp.maximum(latest_on, jnp.where(on, times[0], NO_EVENT))  # slot 0: the latest crossing
        latest_off = jnp.maximum(latest_off, jnp.where(on, NO_EVENT, times[0]))
        if every_event:
            times = jnp.concatenate([times, shot_rel[None]])
            polarity = jnp.concatenate([polarity, shot_on[None]])
        latest_on = jnp.maximum(latest_on, jnp.where(shot_on, shot_rel, NO_EVENT))
        latest_off = jnp.maximum(latest_off, jnp.where(shot_on, NO_EVENT, shot_rel))
        new_ref = ref + n * step
        out = (times, polarity) if every_event else None
        return (Pixels(new_ref, pixels.c_on, pixels.c_off, last, log1, t1), latest_on, latest_off, dropped), out

    if params.shot_rate_hz > 0:
        u = jax.random.uniform(key, intensities.shape)
    else:
        u = jnp.ones(intensities.shape)
    none = jnp.full(intensities.shape[1:], NO_EVENT)
    (pixels, latest_on, latest_off, dropped), out = jax.lax.scan(
        interval, (pixels, none, none, jnp.zeros((), jnp.int32)), (intensities, times_us.astype(jnp.float32), u))
    dt, on = out if every_event else (None, None)
    return pixels, Dense(t0, latest_on, latest_off, dt, on, dropped)


def sae_of(dense: Dense, t_init, window_us) -> jnp.ndarray:
    """(2, H, W) SAE (paper Eq. 1; 0 OFF, 1 ON) of the window's events with t > t_init, where
    t_init is absolute [us] and the window is `window_us` long."""
    def channel(latest):
        rel = latest + dense.t0 - t_init  # us after t_init
        return jnp.where((latest >= 0) & (rel > 0), 255.0 * rel / window_us, 0.0)

    return jnp.stack([channel(dense.last_off), channel(dense.last_on)])


def events_of(dense: Dense, capacity: int) -> tuple[sae.Events, jnp.ndarray]:
    """The window's events as a list sorted by time, padded to `capacity` (`valid` marks the real
    ones), and the number of events the window made (more than `capacity`: the rest are dropped)."""
    s, k, h, w = dense.dt.shape
    flat_t = dense.dt.reshape(-1)
    valid = flat_t >= 0
    count = jnp.sum(valid).astype(jnp.int32)
    (index,) = jnp.nonzero(valid, size=capacity, fill_value=flat_t.size)
    safe = jnp.minimum(index, flat_t.size - 1)
    present = index < flat_t.size
    t = jnp.where(present, flat_t[safe], jnp.inf)
    order = jnp.argsort(t)
    index, present, t = safe[order], present[order], t[order]
    pixel = index % (h * w)
    t_us = jnp.where(present, jnp.round(t + dense.t0), 0).astype(jnp.int32)
    p = dense.on.reshape(-1)[index].astype(jnp.int32)
    events = sae.Events(t_us, (pixel % w).astype(jnp.int32), (pixel // w).astype(jnp.int32),
                        jnp.where(present, p, 0), present)
    return events, count
