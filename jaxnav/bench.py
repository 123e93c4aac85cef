"""Env throughput: `python -m jaxnav.bench [--batch 1 256 4096 16384] [--json PATH]`.

Four cases, each stepping auto-resetting batches under one jit (`lax.scan` over steps) with a
cheap proportional follower as the policy:
- `policy-obs`: what training needs each step (d_obs and theta_obs, box, depth), with the default
  detection model (the distilled YOLOv5s table);
- `policy-ideal`: the same with the ideal-plus-Gaussian detector (the table's cost is the gap);
- `full-scan`: the 683-beam scan computed every step as well (default detection model);
- `policy-maps`: `policy-obs` with domain randomisation: each episode on its own map of the 64
  procedural training maps (padded to common shapes) with its own walking-speed profile;
- `crowd-4`, `crowd-8`, `crowd-16`: `policy-obs` with that many others walking (`jaxnav.crowd`).
Compile time is measured apart from the timed runs; figures are env-steps per second. The batch
is split over the devices (on a CPU, one device per core: see `jaxnav.parallel`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import jax

from jaxnav import flags, parallel
from jaxnav.detection import GaussianDetector
from jaxnav.env import make_env
from jaxnav.flags import integer, require
from jaxnav.policies import follower
from jaxnav.wrappers import AutoReset

CASES = {"policy-obs": {"lidar_mode": "nearest"},
         "policy-ideal": {"lidar_mode": "nearest", "detector": GaussianDetector()},
         "full-scan": {"lidar_mode": "scan"},
         "policy-maps": {"lidar_mode": "nearest", "scenario": "procedural"},
         **{f"crowd-{n}": {"lidar_mode": "nearest", "crowd": n} for n in (4, 8, 16)}}


def measure(case: str, num_envs: int, num_steps: int, repeats: int = 3, scenario: str = "paper",
            max_devices: int | None = None) -> dict:
    """Compile once, then time `repeats` runs of `num_steps` steps of `num_envs` envs, the batch
    split evenly over the devices (at most `max_devices`)."""
    mesh = parallel.env_mesh(num_envs, max_devices)
    n = mesh.devices.size
    options = dict(CASES[case])
    env = AutoReset(make_env(options.pop("scenario", scenario), **options), num_envs // n)

    def steps(batch):  # one device's block: collection only, nothing leaves the device
        def one(batch, _):
            return env.step(batch, jax.vmap(follower)(batch.state.obs)), ()

        return jax.lax.scan(one, batch, (), length=num_steps)[0]

    run = jax.jit(parallel.per_device(steps, mesh))
    reset = jax.jit(jax.vmap(env.reset), out_shardings=parallel.device_sharding(mesh))
    batch = reset(jax.random.split(jax.random.key(0), n))
    t0 = time.perf_counter()
    compiled = run.lower(batch).compile()
    compile_s = time.perf_counter() - t0
    batch = jax.block_until_ready(compiled(batch))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        batch = jax.block_until_ready(compiled(batch))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "case": case, "num_envs": num_envs, "devices": n, "num_steps": num_steps,
        "compile_s": round(compile_s, 2), "best_s": round(best, 6),
        "steps_per_s": round(num_envs * num_steps / best),
    }


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Settings of `python -m jaxnav.bench` (each is a flag of the same name, `_` written `-`)."""

    batch: tuple[int, ...] = (1, 256, 4096, 16384)
    """Numbers of parallel envs, each timed on its own."""
    cases: tuple[str, ...] = tuple(CASES)
    """What is stepped: policy-obs (training's path, distilled detector), policy-ideal (ideal detector), full-scan (every beam cast), policy-maps (the 64-map pool, varied walks), crowd-N (policy-obs with N others)."""
    env_steps: int = 2_000_000
    """Env-steps per timed run, per batch size (50 to 20,000 steps each)."""
    repeats: int = 3
    """Timed runs per case and batch; the best is reported."""
    json: str = ""
    """Also write the results to this JSON file; empty: none."""
    devices: int | None = None
    """At most this many XLA devices; on a CPU, one device per core by default."""

    def __post_init__(self):
        for b in self.batch:
            integer("batch", b, 1)
        for c in self.cases:
            require("cases", c, c in CASES, f"one of {', '.join(CASES)}")
        integer("env_steps", self.env_steps, 1)
        integer("repeats", self.repeats, 1)
        if self.devices is not None:
            integer("devices", self.devices, 1)
        if self.json:
            flags.output_file("json", self.json, (".json",))


def main(argv=None) -> None:
    args = flags.parse(BenchConfig, argv, "python -m jaxnav.bench", __doc__.splitlines()[0])
    parallel.use_cpu_cores(args.devices)  # only takes effect if jax has not started yet
    device = jax.devices()[0]
    print(f"jaxnav.bench on {jax.device_count()} {device.platform} device(s) "
          f"({platform.machine()}, {os.cpu_count()} cores), jax {jax.__version__}")
    print(f"{'case':<12} {'envs':>6} {'devices':>7} {'steps':>6} {'compile s':>10} {'run s':>8} {'env-steps/s':>13}")
    results = []
    for case in args.cases:
        for b in args.batch:
            steps = max(50, min(args.env_steps // b, 20_000))
            r = measure(case, b, steps, args.repeats, max_devices=args.devices)
            results.append(r)
            print(f"{case:<12} {b:>6} {r['devices']:>7} {steps:>6} {r['compile_s']:>10.2f} {r['best_s']:>8.3f} "
                  f"{r['steps_per_s']:>13,}", flush=True)
    best = {c: max((r for r in results if r["case"] == c), key=lambda r: r["steps_per_s"]) for c in args.cases}
    for c, r in best.items():
        print(f"best {c}: {r['steps_per_s']:,} env-steps/s at {r['num_envs']} envs")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": str(device), "jax": jax.__version__, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
