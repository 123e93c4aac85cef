"""Policy checkpoints that rebuild without training code: the params pytree through orbax, and
the network settings as JSON beside it (`network.json`)."""

from __future__ import annotations

import json
import pathlib

import jax
import orbax.checkpoint as ocp

from train.networks import Actor


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or cannot be read; the message names the path."""


def save_actor(path: str | pathlib.Path, params, hidden: tuple[int, ...], extra: dict | None = None) -> pathlib.Path:
    """Writes `path/params` (orbax) and `path/network.json`; returns the directory."""
    path = pathlib.Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(path / "params", params, force=True)
    checkpointer.wait_until_finished()
    settings = {"network": "Actor", "hidden": list(hidden), **(extra or {})}
    (path / "network.json").write_text(json.dumps(settings, indent=1) + "\n")
    return path


def load_actor(path: str | pathlib.Path):
    """The actor and its params from a checkpoint directory.

    Returns:
      (policy, params, settings): policy(obs (6,), key) -> action (2,).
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
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{settings_file}: corrupt network settings ({e})") from e
    actor = Actor(hidden)
    template = actor.init(jax.random.key(0), jax.numpy.zeros(6))
    checkpointer = ocp.StandardCheckpointer()
    try:
        params = checkpointer.restore(path / "params", template)
    except Exception as e:  # orbax raises several kinds for missing or damaged files
        reason = str(e).splitlines()[0][:200]
        raise CheckpointError(f"{path / 'params'}: cannot restore the parameters ({type(e).__name__}: {reason})") from None
    finally:
        checkpointer.close()  # its threads end here, not in a traceback at exit

    def policy(obs, key=None):
        return actor.apply(params, obs)

    return policy, params, settings
