"""A trained actor for the robot, without JAX: `python -m train.export CHECKPOINT --onnx FILE --numpy FILE`.

The actor maps the observation (v_r m/s, w_r rad/s, x_box px, d_ped m, d_obs m, theta_obs rad)
to a normalised action (a_v, a_w) in [-1, 1]; the robot adds the increments (0.2 a_v m/s,
0.5 a_w rad/s) to its velocity command each 0.1 s control step, then clips v to [0, 1] m/s and
w to [-0.5, 0.5] rad/s (`jaxnav.robot.apply_action`).

- `--onnx FILE`: the network as an ONNX graph (opset 17: Sub, Div, Gemm, Relu, Tanh), input
  "obs" (N, 6) float32, output "action" (N, 2); onnxruntime, OpenCV's dnn and TensorRT run it.
- `--numpy FILE`: an .npz of the weights and the input scaling; `actor_forward(weights, obs)`
  below runs it with NumPy alone (copy the function to the robot; it imports nothing else).
Files are written to a temporary name first and renamed, so a failed export leaves nothing.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import sys

import numpy as np

from jaxnav import extras

OPSET = 17


class ExportError(RuntimeError):
    """A checkpoint that is not an actor, or a path that cannot be written; the message names it."""


def actor_weights(params, offset, scale) -> dict[str, np.ndarray]:
    """The actor's flax params as plain arrays: obs_offset, obs_scale, w0, b0, w1, b1, ..."""
    layers = params["params"]
    names = sorted(layers, key=lambda n: int(n.split("_")[-1]))  # Dense_0, Dense_1, ...
    out = {"obs_offset": np.asarray(offset, np.float32), "obs_scale": np.asarray(scale, np.float32)}
    for i, name in enumerate(names):
        out[f"w{i}"] = np.asarray(layers[name]["kernel"], np.float32)
        out[f"b{i}"] = np.asarray(layers[name]["bias"], np.float32)
    return out


OBS_NAMES = ("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")  # jaxnav.OBS_NAMES, kept here for the robot


def actor_forward(weights, obs):
    """The actor in NumPy: obs (..., 6) -> action (..., 2) in [-1, 1] (ReLU hidden layers, tanh out).

    Raises:
      ValueError: a NaN or infinite reading, named: a bad sensor value must not become a motor
        command (the robot's loop stops the robot instead, as docs/interop.md shows).
    """
    obs = np.asarray(obs, np.float32)
    if obs.shape[-1:] != (len(OBS_NAMES),):
        raise ValueError(f"obs: expected (..., 6) readings {', '.join(OBS_NAMES)}, got shape {obs.shape}")
    bad = ~np.isfinite(obs)
    if bad.any():
        i = int(np.argwhere(bad)[0][-1])
        raise ValueError(f"obs: expected finite readings, got {obs[..., i].ravel()[bad[..., i].ravel()][0]} "
                         f"in {OBS_NAMES[i]}")
    x = (obs - weights["obs_offset"]) / weights["obs_scale"]
    n = sum(1 for k in weights if k.startswith("w"))
    for i in range(n):
        x = x @ weights[f"w{i}"] + weights[f"b{i}"]
        x = np.tanh(x) if i == n - 1 else np.maximum(x, 0.0)
    return x


def onnx_model(weights: dict):
    """The actor as an onnx ModelProto."""
    onnx = extras.load("onnx", __name__)
    from onnx import TensorProto, helper, numpy_helper

    n = sum(1 for k in weights if k.startswith("w"))
    inits = [numpy_helper.from_array(weights["obs_offset"], "obs_offset"),
             numpy_helper.from_array(weights["obs_scale"], "obs_scale")]
    nodes = [helper.make_node("Sub", ["obs", "obs_offset"], ["centred"]),
             helper.make_node("Div", ["centred", "obs_scale"], ["h0"])]
    for i in range(n):
        inits += [numpy_helper.from_array(weights[f"w{i}"], f"w{i}"), numpy_helper.from_array(weights[f"b{i}"], f"b{i}")]
        nodes.append(helper.make_node("Gemm", [f"h{i}", f"w{i}", f"b{i}"], [f"z{i}"]))
        last = i == n - 1
        nodes.append(helper.make_node("Tanh" if last else "Relu", [f"z{i}"], ["action" if last else f"h{i + 1}"]))
    graph = helper.make_graph(
        nodes, "jaxnav_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 6])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", 2])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="jaxnav")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def _write(path: pathlib.Path, write) -> None:
    """write(tmp_path) then rename; nothing is left behind on failure."""
    path = pathlib.Path(path)
    if not path.parent.is_dir() or not os.access(path.parent, os.W_OK):
        raise ExportError(f"{path}: cannot write here (no such directory, or not writable)")
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def export(checkpoint, onnx_path=None, numpy_path=None) -> dict:
    """Writes the actor of `checkpoint` as ONNX and/or NumPy; returns the weights."""
    from train.checkpoint import CheckpointError, load_actor
    from train.networks import OBS_OFFSET, OBS_SCALE

    try:
        _, params, settings = load_actor(checkpoint)
    except CheckpointError as e:
        raise ExportError(f"{checkpoint}: not an actor checkpoint ({e})") from e
    weights = actor_weights(params, OBS_OFFSET, OBS_SCALE)
    if weights["w0"].shape[0] != 6 or weights[f"w{len(settings['hidden'])}"].shape[1] != 2:
        raise ExportError(f"{checkpoint}: not a 6-input, 2-output actor")
    if onnx_path:
        onnx = extras.load("onnx", __name__)
        _write(pathlib.Path(onnx_path), lambda tmp: onnx.save(onnx_model(weights), str(tmp)))
    if numpy_path:
        def save(tmp):
            with open(tmp, "wb") as f:
                np.savez(f, **weights)

        _write(pathlib.Path(numpy_path), save)
    return weights


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    """Settings of `python -m train.export` (CHECKPOINT is given without its flag)."""

    checkpoint: str
    """An actor checkpoint directory (train.bc, train.ddpg)."""
    onnx: str = ""
    """ONNX file to write; empty: none."""
    numpy: str = ""
    """.npz file to write (run with train.export.actor_forward); empty: none."""

    def __post_init__(self):
        from jaxnav import flags

        if not self.onnx and not self.numpy:
            raise ValueError("onnx, numpy: expected at least one file to write, got neither (give --onnx FILE "
                             "and/or --numpy FILE)")
        for name, suffix in (("onnx", ".onnx"), ("numpy", ".npz")):
            if getattr(self, name):
                flags.output_file(name, getattr(self, name), (suffix,))


def main(argv=None) -> None:
    from jaxnav import flags  # not at the top: the robot imports actor_forward with NumPy alone

    args = flags.parse(ExportConfig, argv, "python -m train.export", __doc__.splitlines()[0], positional=("checkpoint",))
    try:
        export(args.checkpoint, args.onnx or None, args.numpy or None)
    except ExportError as e:
        sys.exit(f"error: {e}")
    for path in (args.onnx, args.numpy):
        if path:
            print(f"wrote {path}")


if __name__ == "__main__":
    main()
