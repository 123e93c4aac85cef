"""One run over several processes: JAX's multi-controller runtime (`jax.distributed`) for
`train.ddpg`.

Every process runs the same program on the same config. `join` connects it to the others (CPU
collectives through gloo) before JAX computes anything; `mesh` is then the one mesh over every
process's devices, so the learner's `shard_map` places each process's shards on its own devices
and averages the gradients over all of them, as it does over one process's devices. `agree`
compares what the processes were told before any work, so a run whose processes differ stops
with the field and the processes named.

Failures do not hang: a process that does not join within `cluster_timeout_s` ends with the
coordinator's address named, and one that dies while running stops the others within the same
time (the coordination service's heartbeat); `train.launch` stops them at once on one machine.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import sys
import threading

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh

from train.config import PLACEMENT, DDPGConfig, differing_field


class ClusterError(RuntimeError):
    """Processes that cannot form one run, or that were told different things; the message names
    the process, the setting and the values."""


def join(coordinator: str, num_processes: int = 1, process_id: int = 0, timeout_s: int = 120) -> None:
    """Joins the multi-process run at `coordinator` (HOST:PORT of process 0, 'auto' for the
    cluster JAX detects; '': none, nothing happens), as `DDPGConfig`'s fields of those names say.
    Must run before JAX computes anything in this process; a process that has not joined within
    `timeout_s` prints why and exits with status 1 (JAX itself would abort)."""
    if not coordinator:
        return
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if coordinator == "auto":
        where, options = "the coordinator of the cluster JAX detects", {}
    else:
        where = f"coordinator {coordinator}"
        options = dict(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    me = f"process {process_id} of {num_processes}" if options else "this process"

    def too_late():
        reachable = options and _answers(coordinator)
        why = ("it answers, but not every process joined it" if reachable else
               "nothing answers there (is process 0 running, and the address one the others reach?)")
        print(f"error: {me}: {where} did not form the run within {timeout_s} s (--cluster-timeout-s): "
              f"{why if options else 'see JAX log above'}", file=sys.stderr, flush=True)
        os._exit(1)

    watchdog = threading.Timer(timeout_s, too_late)
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(**options, initialization_timeout=timeout_s + 30, heartbeat_timeout_seconds=timeout_s,
                                   shutdown_timeout_seconds=timeout_s)
    except ValueError as e:  # 'auto' outside a cluster: "coordinator_address should be defined"
        if options:
            raise
        raise ClusterError(f"coordinator: 'auto' found no cluster that JAX detects (SLURM, Open MPI, Kubernetes, a "
                           f"TPU pod; JAX: {e}); give process 0's HOST:PORT with --num-processes and --process-id, "
                           f"or run python -m train.launch on one machine") from None
    finally:
        watchdog.cancel()


def _answers(address: str) -> bool:
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=2).close()
        return True
    except OSError:
        return False


def mesh(shards: int) -> Mesh:
    """The run's mesh (axis "env") over every process's devices, each process's own together.

    Raises:
      ClusterError: if the devices of all processes do not divide `shards`.
    """
    if jax.process_count() == 1:
        from jaxnav import parallel

        return parallel.env_mesh(shards)  # the most devices that divide the shards
    devices = jax.devices()
    if shards % len(devices):
        per = ", ".join(str(len([d for d in devices if d.process_index == p])) for p in range(jax.process_count()))
        raise ClusterError(f"shards: {shards} shards do not divide over the {len(devices)} devices of "
                           f"{jax.process_count()} processes ({per} each); choose a multiple of {len(devices)}")
    return Mesh(np.array(sorted(devices, key=lambda d: (d.process_index, d.id))), ("env",))


def barrier(name: str) -> None:
    """Every process waits here until all have come (nothing with one process). A process that
    leaves early would wait at JAX's shutdown barrier, which gives up after --cluster-timeout-s."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def gather(text: str) -> list[str]:
    """Every process's `text`, in process order (each process calls it with its own)."""
    if jax.process_count() == 1:
        return [text]
    data = np.frombuffer(text.encode(), np.uint8)
    longest = int(np.max(multihost_utils.process_allgather(np.array([data.size]))))
    padded = np.zeros(longest + 1, np.int32)  # + 1: never empty
    padded[: data.size] = data
    padded[-1] = data.size
    rows = np.asarray(multihost_utils.process_allgather(padded))
    return [bytes(row[: row[-1]].astype(np.uint8)).decode() for row in rows]


def agree(config: DDPGConfig, problem: str = "") -> None:
    """Before any work: every process has the same config (PLACEMENT apart) and none found a
    `problem` (its message, '' for none) with the run directory; called by every process.

    Raises:
      ClusterError: on every process alike, naming the field and the processes that differ, or
        the process and its problem.
    """
    told = [json.loads(x) for x in gather(json.dumps({"config": dataclasses.asdict(config), "problem": problem}))]
    first = told[0]["config"]
    for p, other in enumerate(told[1:], 1):
        name = differing_field(first, other["config"], PLACEMENT)
        if name is not None:
            raise ClusterError(f"{name} is {other['config'].get(name)!r} in process {p} but {first.get(name)!r} in "
                               f"process 0: every process of a run must be given the same flags")
    for p, other in enumerate(told):
        if other["problem"]:
            raise ClusterError(f"process {p}: {other['problem']}")
