"""DDPG / TD3 as pure functions: collection, replay and updates of a whole call under one jit.

`make_learner(config, env, mesh)` returns `init`, `prefill` and `run`: `run(state)` steps the env
batch `config.steps_per_call` times in a loop, each step followed by `config.updates_per_step`
gradient updates (paper Alg. 2); `prefill` is the same compiled program with no updates. The
state is split into `config.shards` shards (envs, OU noise, replay, key), mapped over the mesh's
devices with `shard_map`; the networks are replicated and their gradients averaged over
shards, so every device count that divides the shards computes the same run.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.flatten_util import ravel_pytree
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxnav import privileged
from jaxnav.flags import require
from jaxnav.reward import Cause
from jaxnav.wrappers import AutoReset, Batch
from train import replay
from train.config import DDPGConfig
from train.losses import (actor_loss, clipped_double_q, critic_loss, schedule, smoothed, soft_update,
                          td_target)
from train.networks import Actor, Critic
from train.noise import ou_update

AXIS = "env"  # the mesh axis of jaxnav.parallel.env_mesh: shards are blocks of envs


@struct.dataclass
class Agent:
    """Networks and optimisers, replicated on every device."""

    actor: Any  # actor params
    critic: Any  # critic params, stacked: leading axis = number of critics (1, or 2 for TD3)
    target_actor: Any
    target_critic: Any
    actor_opt: Any  # Adam state
    critic_opt: Any
    updates: jnp.ndarray  # () int32, gradient updates done
    anchor: Any  # the initial actor's params, frozen: what `config.anchor` pulls toward


@struct.dataclass
class Shard:
    """One shard's part of the run; in `State` every field has a leading (shards,) axis."""

    envs: Batch  # (envs per shard,) auto-resetting episodes
    noise: jnp.ndarray  # (envs per shard, 2) OU exploration noise, normalised action units
    ret: jnp.ndarray  # (envs per shard,) return of the running episodes so far
    replay: replay.Replay  # this shard's ring, buffer_size / shards rows
    key: jax.Array  # typed PRNG key, this shard's stream: OU noise, replay rows, target smoothing


@struct.dataclass
class State:
    agent: Agent
    shards: Shard
    env_steps: jnp.ndarray  # () int32, transitions collected


class Metrics(NamedTuple):
    """Per call: loss and Q averages over its updates, sums over the episodes that ended."""

    critic_loss: jnp.ndarray
    actor_loss: jnp.ndarray
    q: jnp.ndarray  # mean Q(s, a) of the sampled transitions, in scaled reward units
    episodes: jnp.ndarray  # episodes that ended in the call
    successes: jnp.ndarray  # of which reached the end of the path
    return_sum: jnp.ndarray  # sum of their returns (unscaled rewards)
    finite: jnp.ndarray  # () bool: losses and every parameter are finite


class Learner(NamedTuple):
    init: Any  # (key, actor_params) -> State, sharded
    prefill: Any  # State -> State: collect config.prefill_steps steps, no updates
    run: Any  # State -> (State, Metrics): one call
    steps: Any  # (State, num_steps, num_updates) -> (State, Metrics): both, with counts of one's choosing
    program: Any  # the jitted program that `steps` runs: compiled once for all three
    actor: Actor
    abstract: Any  # State of ShapeDtypeStructs with their shardings: a restore target


def make_learner(config: DDPGConfig, env, mesh: Mesh, hidden: tuple[int, ...] = (30, 30), base=None) -> Learner:
    """The jitted learner for `config` on `env`, its shards spread over `mesh` (axis "env", as
    `jaxnav.parallel.env_mesh(config.shards)` makes it); with `base`, of a residual actor
    (`train.networks.Actor`)."""
    num_devices = mesh.devices.size
    obs_size = len(env.obs_names)
    # With a privileged critic a replay row is the observation, then the true state's readings
    # (jaxnav.privileged): the actor reads the first obs_size numbers, the critic all.
    critic_names = env.obs_names + (privileged.NAMES if config.privileged_critic else ())
    row_size = len(critic_names)
    if config.shards % num_devices:
        raise ValueError(f"shards: expected a multiple of the device count ({num_devices}), got {config.shards}")
    envs_per_shard = config.num_envs // config.shards
    rows_per_shard = config.batch_size // config.shards
    num_critics = 2 if config.twin_critics else 1
    actor, critic = Actor(tuple(hidden), env.obs_names, base), Critic(tuple(config.critic_hidden), critic_names)
    truth = jax.vmap(functools.partial(privileged.features, env.params))

    def row(state):  # what the replay keeps of a batch's observation
        if not config.privileged_critic:
            return state.obs
        return jnp.concatenate([state.obs, truth(state.pipeline_state)], -1)
    actor_optimiser, critic_optimiser = optax.adam(config.actor_lr), optax.adam(config.critic_lr)
    batched = AutoReset(env, envs_per_shard)
    mu, theta, sigma = (jnp.asarray(p) for p in (config.ou_mu, config.ou_theta, config.ou_sigma))

    def q_values(critic_params, obs, action):  # (critics, rows)
        return jax.vmap(critic.apply, in_axes=(0, None, None))(critic_params, obs, action)

    # -- collection: one shard, one step ------------------------------------------------------

    def collect(actor_params, shard: Shard, z):
        noise = ou_update(shard.noise, z, mu, theta, sigma)
        action = jnp.clip(actor.apply(actor_params, shard.envs.state.obs) + noise, -1.0, 1.0)
        envs = batched.step(shard.envs, action)
        final = envs.final
        transitions = replay.Transition(row(shard.envs.state), action, final.reward, row(final), envs.terminated)
        ret = shard.ret + final.reward
        done = envs.done
        stats = (jnp.sum(done), jnp.sum(envs.cause == Cause.PATH_END), jnp.sum(jnp.where(done, ret, 0.0)))
        shard = shard.replace(envs=envs, noise=jnp.where(done[:, None], 0.0, noise), ret=jnp.where(done, 0.0, ret),
                              replay=replay.add(shard.replay, transitions))
        return shard, stats

    # -- one gradient update: every shard samples, gradients are averaged over shards ---------

    def shard_mean(tree):
        """Mean over this device's shards, then over devices: one all-reduce of one flat vector."""
        flat, unflatten = ravel_pytree(jax.tree.map(lambda x: jnp.mean(x, 0), tree))
        return unflatten(jax.lax.pmean(flat, AXIS))

    def critic_objective(critic_params, agent: Agent, batch: replay.Transition, eps):
        next_action = actor.apply(agent.target_actor, batch.next_obs[:, :obs_size])
        if config.target_noise > 0:
            next_action = smoothed(next_action, eps, config.target_noise, config.target_noise_clip)
        next_q = clipped_double_q(q_values(agent.target_critic, batch.next_obs, next_action))
        target = td_target(config.reward_scale * batch.reward, batch.terminal, next_q, config.gamma)  # paper Eq. 9
        q = q_values(critic_params, batch.obs, batch.action)
        return sum(critic_loss(q[i], target) for i in range(num_critics)), jnp.mean(q[0])  # paper Eq. 8

    def actor_objective(actor_params, critic_params, anchor_params, obs):
        action = actor.apply(actor_params, obs[:, :obs_size])
        anchor_action = actor.apply(anchor_params, obs[:, :obs_size]) if config.anchor > 0 else None
        return actor_loss(q_values(critic_params, obs, action)[0], action, anchor_action, config.anchor)  # paper Eq. 10

    def update(agent: Agent, shards: Shard, u, eps):
        """u (L, rows) uniforms picking each shard's rows; eps (L, rows, 2) smoothing normals."""
        batch = jax.vmap(replay.take)(shards.replay, u)
        (c_loss, q_mean), c_grads = jax.vmap(
            jax.value_and_grad(critic_objective, has_aux=True), in_axes=(None, None, 0, 0)
        )(agent.critic, agent, batch, eps)
        c_loss, q_mean, c_grads = shard_mean((c_loss, q_mean, c_grads))
        c_step, critic_opt = critic_optimiser.update(c_grads, agent.critic_opt)
        critic_params = optax.apply_updates(agent.critic, c_step)

        a_loss, a_grads = jax.vmap(jax.value_and_grad(actor_objective), in_axes=(None, None, None, 0))(
            agent.actor, critic_params, agent.anchor, batch.obs)
        a_loss, a_grads = shard_mean((a_loss, a_grads))
        a_step, actor_opt = actor_optimiser.update(a_grads, agent.actor_opt)
        # The targets follow every policy_delay updates (paper Eq. 7, 11), the actor too once the
        # critic's warm-up is done.
        learn, delayed = schedule(agent.updates, config.policy_delay, config.critic_warmup)
        actor_params, actor_opt = jax.tree.map(
            lambda new, old: jnp.where(learn, new, old),
            (optax.apply_updates(agent.actor, a_step), actor_opt), (agent.actor, agent.actor_opt))
        target_actor, target_critic = jax.tree.map(
            lambda new, old: jnp.where(delayed, new, old),
            (soft_update(agent.target_actor, actor_params, config.tau),
             soft_update(agent.target_critic, critic_params, config.tau)),
            (agent.target_actor, agent.target_critic))
        agent = agent.replace(actor=actor_params, critic=critic_params, target_actor=target_actor,
                              target_critic=target_critic, actor_opt=actor_opt, critic_opt=critic_opt,
                              updates=agent.updates + 1)
        return agent, jnp.stack([c_loss, a_loss, q_mean])

    # -- one call: steps of the env batch, each followed by updates ---------------------------

    # The prefill and every call run one compiled program: the counts are traced. A call's random
    # numbers are drawn for the longer of the two; a longer draw begins with a shorter one's numbers
    # (jax's partitionable threefry), so either count sees the same numbers it would alone.
    max_steps = max(config.steps_per_call, config.prefill_steps)

    def local_call(agent: Agent, shards: Shard, num_steps, num_updates):
        """On one device: its L shards, `num_steps` steps (at most max_steps) of `num_updates`
        updates each (at most config.updates_per_step; 0 collects only)."""

        def draws(key):  # a whole call's random numbers for one shard, in three RNG calls
            key, key_noise, key_rows, key_smooth = jax.random.split(key, 4)
            z = jax.random.normal(key_noise, (max_steps, envs_per_shard, 2))
            u = jax.random.uniform(key_rows, (max_steps, config.updates_per_step, rows_per_shard))
            smoothing = (max_steps, config.updates_per_step, rows_per_shard, 2 if config.target_noise > 0 else 0)
            return key, (z, u, jax.random.normal(key_smooth, smoothing))

        keys, (z, u, eps) = jax.vmap(draws)(shards.key)
        z, u, eps = jnp.moveaxis(z, 1, 0), jnp.moveaxis(u, (1, 2), (0, 1)), jnp.moveaxis(eps, (1, 2), (0, 1))  # (T, [U,] L, ...)

        def step(t, carry):
            agent, shards, losses, stats = carry
            shards, new = jax.vmap(collect, in_axes=(None, 0, 0))(agent.actor, shards, z[t])

            def one(i, carry):
                agent, total = carry
                agent, loss = update(agent, shards, u[t, i], eps[t, i])
                return agent, total + loss

            agent, total = jax.lax.fori_loop(0, num_updates, one, (agent, jnp.zeros(3)))
            return agent, shards, losses + total / jnp.maximum(num_updates, 1), jax.tree.map(jnp.add, stats, new)

        zero = jnp.zeros(shards.ret.shape[:1])
        stats = (zero.astype(jnp.int32), zero.astype(jnp.int32), zero)  # per shard: episodes, successes, returns
        agent, shards, losses, stats = jax.lax.fori_loop(0, num_steps, step, (agent, shards, jnp.zeros(3), stats))
        episodes, successes, returns = (jax.lax.psum(jnp.sum(x), AXIS) for x in stats)
        leaves = jax.tree.leaves((agent.actor, agent.critic))
        finite = jnp.all(jnp.isfinite(losses)) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        losses = losses / jnp.maximum(num_steps, 1)
        metrics = Metrics(losses[0], losses[1], losses[2], episodes, successes, returns, finite)
        return agent, shards.replace(key=keys), metrics

    shard_spec, replicated = PartitionSpec(AXIS), PartitionSpec()
    call = jax.shard_map(local_call, mesh=mesh, in_specs=(replicated, shard_spec, replicated, replicated),
                         out_specs=(replicated, shard_spec, replicated), check_vma=False)

    def steps(state: State, num_steps, num_updates):
        agent, shards, metrics = call(state.agent, state.shards, num_steps, num_updates)
        return State(agent, shards, state.env_steps + num_steps * config.num_envs), metrics

    def init(key: jax.Array, actor_params) -> State:
        key_critic, key_envs = jax.random.split(key)
        obs, act = jnp.zeros((1, row_size)), jnp.zeros((1, 2))
        critic_params = jax.vmap(lambda k: critic.init(k, obs, act))(jax.random.split(key_critic, num_critics))
        agent = Agent(actor_params, critic_params, actor_params, critic_params,
                      actor_optimiser.init(actor_params), critic_optimiser.init(critic_params),
                      jnp.zeros((), jnp.int32), actor_params)

        def one_shard(key):
            key_reset, key_own = jax.random.split(key)
            return Shard(batched.reset(key_reset), jnp.zeros((envs_per_shard, 2)), jnp.zeros(envs_per_shard),
                         replay.init(config.buffer_size // config.shards, row_size), key_own)

        shards = jax.vmap(one_shard)(jax.random.split(key_envs, config.shards))
        return State(agent, shards, jnp.zeros((), jnp.int32))

    # A prefix of State: each part's leaves share one sharding.
    shardings = State(NamedSharding(mesh, replicated), NamedSharding(mesh, shard_spec), NamedSharding(mesh, replicated))
    program = jax.jit(steps, donate_argnums=0, out_shardings=(shardings, None))

    def checked(state: State, num_steps: int, num_updates: int):
        """`program` for counts it has random numbers for (a larger count would read past them)."""
        for name, count, most in (("num_steps", num_steps, max_steps), ("num_updates", num_updates, config.updates_per_step)):
            whole = isinstance(count, (int, np.integer)) and not isinstance(count, bool)
            require(name, count, whole and 0 <= count <= most, f"an integer from 0 to {most}")
        return program(state, np.int32(num_steps), np.int32(num_updates))

    init = jax.jit(init, in_shardings=NamedSharding(mesh, replicated), out_shardings=shardings)
    # traced once: the first init call reuses this trace
    template = init.eval_shape(jax.random.key(0), actor.init(jax.random.key(0), jnp.zeros(obs_size)))
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), template)
    return Learner(init, lambda s: checked(s, config.prefill_steps, 0)[0],
                   lambda s: checked(s, config.steps_per_call, config.updates_per_step), checked, program, actor, abstract)
