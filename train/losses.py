"""DDPG's losses and target update as pure functions (paper Eq. 7-11)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def td_target(reward: jnp.ndarray, terminal: jnp.ndarray, next_q: jnp.ndarray, gamma: float) -> jnp.ndarray:
    """y = r + gamma Q'(s', mu'(s')) (paper Eq. 9), with no bootstrap from terminal states.

    A time-limit truncation is not terminal: it bootstraps like any other step.
    """
    return reward + gamma * jnp.where(terminal, 0.0, next_q)


def critic_loss(q: jnp.ndarray, target: jnp.ndarray) -> jnp.ndarray:
    """Mean squared TD error (paper Eq. 8); no gradient flows into the target."""
    return jnp.mean((q - jax.lax.stop_gradient(target)) ** 2)


def actor_loss(q_of_policy: jnp.ndarray, action=None, anchor_action=None, anchor: float = 0.0) -> jnp.ndarray:
    """-Q(s, mu(s)) averaged: its gradient is the deterministic policy gradient (paper Eq. 10).

    With `anchor` > 0, plus anchor * mean|Q| * mean ||mu(s) - mu_0(s)||^2: a pull toward the
    anchor actor's actions (TD3+BC, Fujimoto and Gu 2021, with the initial actor in place of a
    data set's actions). The |Q| factor, without gradient, makes the weight independent of the
    reward's scale.
    """
    loss = -jnp.mean(q_of_policy)
    if anchor > 0:
        scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(q_of_policy)))
        loss = loss + anchor * scale * jnp.mean(jnp.sum((action - anchor_action) ** 2, -1))
    return loss


def soft_update(target, online, tau: float):
    """theta' <- tau theta + (1 - tau) theta' for every leaf (paper Eq. 7 and 11)."""
    return jax.tree.map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def clipped_double_q(next_qs: jnp.ndarray) -> jnp.ndarray:
    """TD3's clipped double Q: the smaller of the target critics' values, (critics, rows) -> (rows,).
    With one critic (DDPG) it is that critic's value."""
    return jnp.min(next_qs, 0)


def smoothed(action: jnp.ndarray, eps: jnp.ndarray, noise: float, clip: float) -> jnp.ndarray:
    """TD3's target policy smoothing: action + clip(noise eps, -clip, clip), kept in [-1, 1]."""
    return jnp.clip(action + jnp.clip(noise * eps, -clip, clip), -1.0, 1.0)


def schedule(updates: jnp.ndarray, policy_delay: int, critic_warmup: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(actor learns, targets follow) at update number `updates` (0-based): the targets every
    `policy_delay` updates (TD3's delay; 1 = DDPG), the actor on those updates once the critic's
    `critic_warmup` updates are done."""
    targets = updates % policy_delay == 0
    return targets & (updates >= critic_warmup), targets
