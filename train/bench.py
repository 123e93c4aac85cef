"""Where the learner's time goes, and what its gradient all-reduce costs: `python -m train.bench`,
over several processes `python -m train.launch --processes 2 --module train.bench`.

Two parts, over the run's mesh (`train.distributed.mesh`: every process's devices):
- the learner of `train.ddpg`'s default config (from a random actor): one call's collection alone
  (500 steps of the env batch, as the prefill runs them) and one whole call (the same steps, each
  followed by 4 updates); the difference per update is what an update costs, all-reduce included;
- the all-reduce alone: each update of `train.learner` averages two flat vectors over all shards
  (`jax.lax.pmean`), the critic's gradients with its loss and mean Q, then the actor's gradients
  with its loss; a `lax.scan` of updates that do only those two all-reduces, of the same sizes,
  against the same scan without them.
Compile time is kept apart; the figures are the best of the repeats.
"""

from __future__ import annotations

import dataclasses
import os
import time

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec

from jaxnav import flags
from jaxnav.flags import integer
from train import distributed
from train.config import CRITIC_HIDDEN, check_placement
from train.ddpg import HIDDEN
from train.learner import AXIS
from train.networks import Actor, Critic



@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Settings of `python -m train.bench` (the last four as train.ddpg's, set by train.launch)."""

    updates: int = 2000
    """Updates per timed run of the all-reduce alone, each two all-reduces."""
    learner: bool = True
    """Also time the learner's collection and its whole call."""
    scenario: str = "procedural"
    """Where the learner's envs run, as train.ddpg's --scenario."""
    repeats: int = 5
    """Timed runs; the best is reported."""
    shards: int = 0
    """Shards of the mesh (0: one per device of all processes)."""
    coordinator: str = ""
    """HOST:PORT of process 0, 'auto' or '' (one process), as train.ddpg's."""
    num_processes: int = 1
    """Processes of the run, as train.ddpg's."""
    process_id: int = 0
    """This process's number, as train.ddpg's."""
    cluster_timeout_s: int = 120
    """Seconds to wait for the other processes, as train.ddpg's."""

    def __post_init__(self):
        for name in ("updates", "repeats"):
            integer(name, getattr(self, name), 1)
        integer("shards", self.shards, 0)
        check_placement(self)


def vector_sizes(hidden: tuple[int, ...] = HIDDEN, num_critics: int = 1,
                 critic_hidden: tuple[int, ...] = CRITIC_HIDDEN) -> tuple[int, int]:
    """Floats in the learner's two all-reduced vectors per update: critic (loss, mean Q,
    gradients), actor (loss, gradients)."""
    obs, act = jnp.zeros((1, 6)), jnp.zeros((1, 2))
    critic = jax.eval_shape(lambda k: jax.vmap(lambda k: Critic(critic_hidden).init(k, obs, act))(
        jax.random.split(k, num_critics)), jax.random.key(0))
    actor = jax.eval_shape(lambda k: Actor(hidden).init(k, jnp.zeros(6)), jax.random.key(0))
    count = lambda tree: sum(x.size for x in jax.tree.leaves(tree))  # noqa: E731
    return 2 + count(critic), 1 + count(actor)


def measure(updates: int, repeats: int, shards: int = 0) -> dict:
    """Seconds per update of the two all-reduces over the run's mesh, and of the same scan without them."""
    mesh = distributed.mesh(shards or jax.device_count())
    critic_size, actor_size = vector_sizes()

    def scan(reduce: bool):
        def local(c, a):
            def one(carry, _):
                c, a = carry
                c, a = c * 0.5 + 1.0, a * 0.5 + 1.0  # a chain: no update can be merged with the next
                if reduce:
                    c = jax.lax.pmean(c, AXIS)
                    a = jax.lax.pmean(a, AXIS)
                return (c, a), None

            return jax.lax.scan(one, (c, a), None, length=updates)[0]

        spec = PartitionSpec(AXIS)
        return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))

    n = mesh.devices.size
    sharding = jax.NamedSharding(mesh, PartitionSpec(AXIS))
    inputs = [jax.jit(lambda: jnp.zeros((n, size)), out_shardings=sharding)() for size in (critic_size, actor_size)]
    seconds = {}
    for reduce in (True, False):
        fn = scan(reduce)
        jax.block_until_ready(fn(*inputs))  # compile, and a first run
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*inputs))
            best = min(best, time.perf_counter() - t0)
        seconds[reduce] = best / updates
    return {"devices": n, "processes": jax.process_count(), "floats": (critic_size, actor_size),
            "bytes_per_update": 4 * (critic_size + actor_size),
            "us_per_update": 1e6 * seconds[True], "us_without": 1e6 * seconds[False],
            "allreduce_us_per_update": 1e6 * (seconds[True] - seconds[False])}


def measure_learner(repeats: int, scenario: str = "procedural") -> dict:
    """Seconds of one call of train.ddpg's default learner: collection alone, and the whole call."""
    from jaxnav import seeds
    from jaxnav.env import make_env
    from train.config import DDPGConfig, env_options
    from train.learner import make_learner

    base = DDPGConfig(scenario=scenario)
    config = dataclasses.replace(base, learning_starts=base.env_steps_per_call)  # prefill = one call's steps
    env = make_env(scenario, **env_options(config))  # the main job's crowd mixture and observation
    learner = make_learner(config, env, distributed.mesh(config.shards), HIDDEN)
    state = learner.init(seeds.stream(0, "training"),
                         Actor(HIDDEN, env.obs_names).init(jax.random.key(1), jnp.zeros(len(env.obs_names))))
    best = {"collect": float("inf"), "call": float("inf")}
    for i in range(repeats + 1):  # the first of each compiles
        t0 = time.perf_counter()
        state = jax.block_until_ready(learner.prefill(state))
        t1 = time.perf_counter()
        state = jax.block_until_ready(learner.run(state)[0])
        t2 = time.perf_counter()
        if i:
            best = {"collect": min(best["collect"], t1 - t0), "call": min(best["call"], t2 - t1)}
    updates = config.steps_per_call * config.updates_per_step
    return {"env_steps": config.env_steps_per_call, "updates": updates, "collect_s": best["collect"],
            "call_s": best["call"], "ms_per_update": 1e3 * (best["call"] - best["collect"]) / updates}


def main(argv=None) -> None:
    args = flags.parse(BenchConfig, argv, "python -m train.bench", __doc__.splitlines()[0])
    distributed.join(args.coordinator, args.num_processes, args.process_id, args.cluster_timeout_s)
    learner = measure_learner(args.repeats, args.scenario) if args.learner else None
    r = measure(args.updates, args.repeats, args.shards)
    if jax.process_index() == 0:
        print(f"train.bench: {r['devices']} {jax.devices()[0].platform} device(s) in {r['processes']} process(es) "
              f"({os.cpu_count()} cores), jax {jax.__version__}")
        if learner:
            print(f"learner call: {learner['env_steps']:,} env-steps and {learner['updates']:,} updates in "
                  f"{learner['call_s']:.2f} s ({learner['env_steps'] / learner['call_s']:,.0f} env-steps/s); "
                  f"collection alone {learner['collect_s']:.2f} s; {learner['ms_per_update']:.3f} ms per update")
        print(f"all-reduced per update: {r['floats'][0]:,} + {r['floats'][1]:,} floats ({r['bytes_per_update']:,} bytes)")
        print(f"{r['us_per_update']:.1f} us per update with the two all-reduces, {r['us_without']:.1f} us without: "
              f"the all-reduce costs {r['allreduce_us_per_update']:.1f} us per update")


if __name__ == "__main__":
    main()
