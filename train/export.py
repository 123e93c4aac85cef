"""A trained actor for the robot, without JAX: `python -m train.export CHECKPOINT --onnx FILE --numpy FILE`.

The actor maps the observation (the paper's six: v_r m/s, w_r rad/s, x_box px, d_ped m, d_obs m,
theta_obs rad; then, as it was trained, the person's track, the LIDAR's sectors and the earlier
observations) to a normalised action (a_v, a_w) in [-1, 1]; the robot adds the increments
(0.2 a_v m/s, 0.5 a_w rad/s) to its velocity command each 0.1 s control step, then clips v to
[0, 1] m/s and w to [-0.5, 0.5] rad/s (`jaxnav.robot.apply_action`).

- `--onnx FILE`: the network as an ONNX graph (opset 17: Sub, Div, Gemm, Relu, Tanh; a residual
  actor's PD adds Gather, Add, Mul, Neg, Abs, Less, And, Where, Sign, Concat and Clip), input
  "obs" (N, readings) float32, output "action" (N, 2); onnxruntime, OpenCV's dnn and TensorRT run it.
- `--numpy FILE`: an .npz of the weights, the input scaling and `spec` (`robot_spec`: what the
  observation holds and how to build it); `train.onboard` (NumPy alone: copy it and
  jaxnav/track.py to the robot) builds the observation from the robot's readings and runs the
  actor (`actor_forward`).
Files are written to a temporary name first and renamed, so a failed export leaves nothing.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys

import numpy as np

from jaxnav import extras
from train.onboard import actor_forward  # noqa: F401  (the robot's copy lives in train.onboard)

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


def _pd_nodes(pd: dict, helper, numpy_helper):
    """ONNX nodes and initialisers of the PD expert (`train.onboard.pd_forward`): "obs" -> "pd"
    (batch, 2), the normalised action before the residual's correction."""
    nodes, inits = [], []

    def const(name, value, dtype=np.float32):
        inits.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(kind, *inputs, **attrs):
        out = f"pd_{len(nodes)}"
        nodes.append(helper.make_node(kind, list(inputs), [out], **attrs))
        return out

    columns = (op("Gather", "obs", const(f"pd_column{i}", [i], np.int64), axis=1) for i in range(6))
    v, w, x_box, d_ped, d_obs, theta_obs = columns
    zero, one = const("pd_zero", 0.0), const("pd_one", 1.0)
    v_ff, d_safe = const("pd_v_ff", pd["v_ff"]), const("pd_d_safe", pd["d_safe"])
    e_d = op("Sub", d_ped, const("pd_d_target", pd["d_target"]))
    e_x = op("Sub", x_box, const("pd_x_target", pd["x_target"]))
    v_target = op("Sub", op("Add", v_ff, op("Mul", const("pd_kp_d", pd["kp_d"]), e_d)),
                  op("Mul", const("pd_kd_d", pd["kd_d"]), op("Sub", v, v_ff)))
    w_target = op("Sub", op("Neg", op("Mul", const("pd_kp_x", pd["kp_x"]), e_x)),
                  op("Mul", const("pd_kd_x_fx", pd["kd_x"] * pd["fx"]), w))
    near = op("And", op("Less", op("Abs", theta_obs), const("pd_half_pi", np.pi / 2)), op("Less", d_obs, d_safe))
    push = op("Where", near, op("Sub", d_safe, d_obs), zero)
    v_target = op("Mul", v_target, op("Sub", one, op("Clip", op("Div", push, d_safe), zero, one)))
    w_target = op("Sub", w_target, op("Mul", const("pd_k_avoid", pd["k_avoid"]), op("Mul", push, op("Sign", theta_obs))))
    a_v = op("Div", op("Sub", v_target, v), const("pd_dv_max", pd["dv_max"]))
    a_w = op("Div", op("Sub", w_target, w), const("pd_dw_max", pd["dw_max"]))
    nodes.append(helper.make_node("Clip", [op("Concat", a_v, a_w, axis=1), const("pd_minus_one", -1.0), one], ["pd"]))
    return nodes, inits


def onnx_model(weights: dict, pd: dict | None = None):
    """The actor as an onnx ModelProto; with `pd` (`robot_spec`'s of a residual actor), the PD's
    action plus the last layer's, clipped to [-1, 1]."""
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
        if i < n - 1:
            nodes.append(helper.make_node("Relu", [f"z{i}"], [f"h{i + 1}"]))
    if pd is None:
        nodes.append(helper.make_node("Tanh", [f"z{n - 1}"], ["action"]))
    else:
        pd_nodes, pd_inits = _pd_nodes(pd, helper, numpy_helper)
        nodes += pd_nodes + [helper.make_node("Add", ["pd", f"z{n - 1}"], ["residual"]),
                             helper.make_node("Clip", ["residual", "pd_minus_one", "pd_one"], ["action"])]
        inits += pd_inits
    graph = helper.make_graph(
        nodes, "jaxnav_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", weights["w0"].shape[0]])],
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


def robot_spec(settings: dict) -> dict:
    """What the robot needs beside the weights to build the actor's observation (`train.onboard`),
    from the checkpoint's `settings` (network.json): the readings, the track's parameters and
    geometry, the LIDAR's field of view and range, and the association (its gate, applied when the
    actor was trained among others); for a residual actor, `pd`: the PD's gains and the task's
    numbers it reads (`train.onboard.pd_forward`)."""
    from jaxnav.env import make_env, track_geometry
    from jaxnav.policies import PDGains

    env = make_env("paper", **settings["observation"])
    params = env.params
    residual = settings.get("residual")
    pd = None if residual is None else {**dataclasses.asdict(PDGains(**residual["gains"])), "d_target": params.task.d_target,
                                        "x_target": params.task.x_target, "fx": params.camera.davis.fx,
                                        "dv_max": params.robot.dv_max, "dw_max": params.robot.dw_max}
    return {"obs_names": list(env.obs_names), "observation": env.observation, "pd": pd,
            "tracking": dataclasses.asdict(params.tracking), "geometry": track_geometry(params)._asdict(),
            "lidar_fov": params.lidar.lidar_fov, "lidar_range_min": params.lidar.lidar_range_min,
            "lidar_range_max": params.lidar.lidar_range_max, "width_px": params.camera.davis.width,
            "associate": settings.get("crowd", 0) > 0, "gate_px": params.others.assoc_gate_px,
            "gate_growth_px": params.others.assoc_gate_growth_px, "gate_sigmas": params.others.assoc_gate_sigmas}


def export(checkpoint, onnx_path=None, numpy_path=None) -> dict:
    """Writes the actor of `checkpoint` as ONNX and/or NumPy (with the `robot_spec` of its
    observation as `spec`); returns the weights."""
    from train.checkpoint import CheckpointError, load_actor
    from train.networks import scales

    try:
        _, params, settings = load_actor(checkpoint)
    except CheckpointError as e:
        raise ExportError(f"{checkpoint}: not an actor checkpoint ({e})") from e
    spec = robot_spec(settings)
    weights = actor_weights(params, *scales(spec["obs_names"]))
    size = len(spec["obs_names"])
    if weights["w0"].shape[0] != size or weights[f"w{len(settings['hidden'])}"].shape[1] != 2:
        raise ExportError(f"{checkpoint}: not a {size}-input, 2-output actor")
    if onnx_path:
        onnx = extras.load("onnx", __name__)
        _write(pathlib.Path(onnx_path), lambda tmp: onnx.save(onnx_model(weights, spec["pd"]), str(tmp)))
    weights["spec"] = np.array(json.dumps(spec))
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
