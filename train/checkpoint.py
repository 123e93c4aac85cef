"""Policy checkpoints that rebuild without training code: the params pytree through orbax, and
the network settings as JSON beside it (`network.json`)."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import logging
import os
import pathlib
import sys
import tempfile
import time

import jax
import orbax.checkpoint as ocp

from jaxnav.env import OBSERVATION_FIELDS, EnvConfig, make_env, obs_names, observation_of
from jaxnav.flags import finite
from jaxnav.policies import PDGains
from train.networks import Actor, pd_base


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or cannot be read; the message names the path."""


def _checkpointer() -> ocp.StandardCheckpointer:
    """Orbax's checkpointer for this process alone: in a run over several processes
    (train.distributed) an actor is written or read by one process, without the others."""
    me = jax.process_index()
    return ocp.StandardCheckpointer(multiprocessing_options=ocp.options.MultiprocessingOptions(
        primary_host=me, active_processes={me} if jax.process_count() > 1 else None))


def residual_base(residual: dict | None, observation: dict):
    """The base controller of a residual actor (`train.networks.Actor`'s `base`) from its settings:
    `residual` ({"gains": the PD's gains}, network.json's "residual"), for the task of the env that
    `observation` (`make_env` options) makes; None for a plain actor (`residual` None).

    Raises:
      ValueError: `residual` is not {"gains": {gain: number}} of `PDGains`' gains.
    """
    if residual is None:
        return None
    names = {f.name for f in dataclasses.fields(PDGains)}
    gains = residual.get("gains") if isinstance(residual, dict) else None
    if not isinstance(gains, dict) or set(gains) - names or not all(map(finite, gains.values())):
        raise ValueError(f"residual: expected {{\"gains\": {{gain: number}}}} of the gains {', '.join(sorted(names))}, "
                         f"got {residual!r}")
    return pd_base(PDGains(**{k: float(v) for k, v in gains.items()}), make_env("paper", **observation).params)


def save_actor(path: str | pathlib.Path, params, hidden: tuple[int, ...], extra: dict | None = None,
               observation: dict | None = None, residual: dict | None = None) -> pathlib.Path:
    """Writes `path/params` (orbax) and `path/network.json` (with `observation`: the `make_env`
    options of what the actor reads, `jaxnav.env.observation_of`; None: the paper's six numbers;
    and `residual`: for a residual actor, {"gains": the PD's gains} that `residual_base` reads);
    returns the directory."""
    path = pathlib.Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    checkpointer = _checkpointer()
    checkpointer.save(path / "params", params, force=True)
    checkpointer.wait_until_finished()
    config = EnvConfig(**(observation or {}))
    settings = {"network": "Actor", "hidden": list(hidden), "observation": observation_of(config),
                "obs_names": list(obs_names(config)), **({"residual": residual} if residual else {}), **(extra or {})}
    (path / "network.json").write_text(json.dumps(settings, indent=1) + "\n")
    return path


def _unretrieved(record) -> bool:
    """False (drop) for asyncio's "Task exception was never retrieved" of a failed restore's tasks."""
    return not str(record.msg).startswith("Task exception was never retrieved")


@contextlib.contextmanager
def quiet_on_failure(grace_s: float = 0.5):
    """Holds back what is written to stderr (file descriptor 2) inside: replayed if the block
    succeeds, dropped if it raises. After a failed restore, tensorstore's threads print asyncio
    tracebacks ("Event loop is closed") for a moment, and orbax's failed tasks log "Task exception
    was never retrieved" when they are collected; the error itself names the path."""
    sys.stderr.flush()
    saved, sink = os.dup(2), tempfile.TemporaryFile()
    os.dup2(sink.fileno(), 2)
    failed = True
    try:
        yield
        failed = False
    finally:
        if failed:  # the stray callbacks, and the failed tasks' "never retrieved" logs, land in the sink
            logging.getLogger("asyncio").addFilter(_unretrieved)  # and any such task collected later is not logged
            time.sleep(grace_s)
            gc.collect()
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        if not failed:
            sink.seek(0)
            os.write(2, sink.read())
        sink.close()


def load_actor(path: str | pathlib.Path):
    """The actor and its params from a checkpoint directory.

    Returns:
      (policy, params, settings): policy(obs, key) -> action (2,), obs as the env with
      `settings["observation"]` (`make_env(..., **settings["observation"])`) makes it; an actor
      saved before the observation had options reads the paper's six numbers; a residual actor
      (`settings["residual"]`) adds its correction to the PD's action.
    Raises:
      CheckpointError: naming the path, if it is missing, incomplete or corrupt.
    """
    path = pathlib.Path(path).resolve()
    settings_file = path / "network.json"
    if not settings_file.is_file():
        raise CheckpointError(f"{path}: not a checkpoint (no network.json)")
    try:
        settings = json.loads(settings_file.read_text())
        hidden = tuple(int(h) for h in settings["hidden"])
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden: expected positive layer widths, got {settings['hidden']!r}")
        if settings.get("network") != "Actor":
            raise ValueError(f"unknown network {settings.get('network')!r}")
        observation = settings.setdefault("observation", observation_of(EnvConfig()))
        if not isinstance(observation, dict) or set(observation) - set(OBSERVATION_FIELDS):
            raise ValueError(f"observation: expected the options {', '.join(OBSERVATION_FIELDS)}, got {observation!r}")
        names = obs_names(EnvConfig(**observation))
        base = residual_base(settings.get("residual"), observation)
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{settings_file}: corrupt network settings ({e})") from e
    actor = Actor(hidden, names, base)
    template = actor.init(jax.random.key(0), jax.numpy.zeros(len(names)))
    with quiet_on_failure():
        checkpointer = _checkpointer()
        try:
            params = checkpointer.restore(path / "params", template)
        except Exception as e:  # orbax raises several kinds for missing or damaged files
            reason = str(e).splitlines()[0][:200]
            raise CheckpointError(f"{path / 'params'}: cannot restore the parameters ({type(e).__name__}: "
                                  f"{reason})") from None
        finally:
            checkpointer.close()

    def policy(obs, key=None):
        return actor.apply(params, obs)

    return policy, params, settings
