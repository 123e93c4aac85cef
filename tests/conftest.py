"""Shared fixtures, and one compilation cache for the whole run.

Most of the suite's time is XLA compiling; several tests compile the same program (the same env
stepped by the same policy, a training run and its resumption). jax's persistent compilation
cache, in a temporary folder made for this run and shared by the xdist workers and the
subprocesses the tests start, compiles each such program once. It starts empty and is removed at
the end, so nothing carries over between runs. XLA also optimises less (backend level 0) and
emits its CPU fusions the older way (no fusion emitters): the tests time nothing, and their
programs compile about a third faster for each (the learner's 24 s -> 16 s at level 0; an
evaluation among 2 others 4.5 s -> 2.8 s without the emitters).
"""

import os
import shutil
import tempfile

import pytest

_CACHE = "JAX_COMPILATION_CACHE_DIR"


def pytest_configure(config):
    if _CACHE not in os.environ:  # the controller (or a plain run) makes it; workers inherit it
        os.environ[_CACHE] = tempfile.mkdtemp(prefix="jax-cache-")
        config._jax_cache_owner = True
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    flags = os.environ.get("XLA_FLAGS", "")
    for flag in ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"):
        if flag.split("=")[0] not in flags:
            flags = f"{flags} {flag}".strip()
    os.environ["XLA_FLAGS"] = flags


def with_devices(count: int) -> dict:
    """The environment for a subprocess that sees `count` CPU devices (other XLA flags kept)."""
    return {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} "
                                       f"--xla_force_host_platform_device_count={count}".strip()}


def pytest_unconfigure(config):
    if getattr(config, "_jax_cache_owner", False):
        shutil.rmtree(os.environ.pop(_CACHE), ignore_errors=True)


@pytest.fixture(scope="session")
def env():
    import jaxnav

    return jaxnav.make_env()


@pytest.fixture(scope="session")
def ideal_env():
    """The paper env with the ideal detector plus 2 px noise (the learning tests' easy setting)."""
    import jaxnav

    return jaxnav.make_env(detector=jaxnav.GaussianDetector())


@pytest.fixture(scope="session")
def quiet_env():
    """The paper env with every noise source off."""
    import jaxnav

    return jaxnav.make_env(
        lidar_noise=0.0, depth_noise_2m=0.0, detector=jaxnav.GaussianDetector(sigma_px=0.0)
    )


def read_scalars(logdir) -> dict:
    """TensorBoard scalars written under `logdir`: tag -> [(step, value)], read from the event
    files' TFRecords (length, crc, Event proto, crc) with tensorboardX's proto classes."""
    import pathlib
    import struct

    from tensorboardX.proto import event_pb2

    out = {}
    for path in sorted(pathlib.Path(logdir).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (length,) = struct.unpack("<Q", data[i:i + 8])
            event = event_pb2.Event.FromString(data[i + 12:i + 12 + length])
            i += 12 + length + 4
            for value in event.summary.value:
                out.setdefault(value.tag, []).append((event.step, value.simple_value))
    return out
