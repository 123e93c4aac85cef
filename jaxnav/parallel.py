"""Envs sharded over devices: each device steps its own block of the batch, with no traffic
between devices (`jax.shard_map` over a one-axis mesh named "env").

On a CPU, XLA gives one device unless told otherwise; `use_cpu_cores()` asks for one device per
core. That matters: XLA's CPU code runs a large fusion (the 683-beam scan) on one thread, so two
single-threaded devices step 2.4x faster than one device with two threads.
"""

from __future__ import annotations

import os

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def use_cpu_cores(count: int | None = None) -> bool:
    """Ask jax for `count` (default: all cores) CPU devices, through its config (the environment
    and so subprocesses are left alone). It takes effect only before jax first runs anything, and
    not where XLA_FLAGS already sets a device count; returns whether it did."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return False
    try:
        jax.config.update("jax_num_cpu_devices", count or os.cpu_count() or 1)
    except RuntimeError:  # jax has started: its device count is fixed
        return False
    return True


def env_mesh(num_envs: int, max_devices: int | None = None) -> Mesh:
    """A mesh over as many devices as evenly divide `num_envs` (at most `max_devices`)."""
    devices = jax.devices()[: max_devices or None]
    n = max(d for d in range(1, len(devices) + 1) if num_envs % d == 0)
    return Mesh(devices[:n], ("env",))


def per_device(fn, mesh: Mesh):
    """Runs `fn` on each device's block of arrays whose leading axis is the device axis.

    `fn` sees its block without that axis (size 1 on each device) and returns a pytree the same
    way; the result has the device axis back, sharded over the mesh.
    """

    def local(*args):
        out = fn(*jax.tree.map(lambda x: x[0], args))
        return jax.tree.map(lambda x: x[None], out)

    spec = PartitionSpec("env")
    return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)


def device_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis over the mesh's devices."""
    return NamedSharding(mesh, PartitionSpec("env"))
