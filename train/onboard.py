"""The robot's side of an exported actor, with NumPy alone: what the actor reads, built each
control period from the robot's own readings, as `jaxnav.env` builds it in training.

`python -m train.export CHECKPOINT --numpy actor.npz` writes the actor's weights and, beside them,
`spec`: what its observation holds (`obs_names`), the track's parameters and the geometry it
needs, the LIDAR's field of view and range, and the association's gate. On the robot, copy this
file and `jaxnav/track.py` (the same filter the env runs, NumPy alone) into one directory:

    follower = Follower(dict(np.load("actor.npz")))
    follower.reset()                                   # at each start
    obs = follower.observe(v, w, boxes, scan)          # every 0.1 s
    a_v, a_w = follower.act(obs)

`boxes`: the period's person boxes as (centre column px, depth m read there), any number (the
detector's, several among a crowd); `scan`: the LIDAR's ranges [m], its beams evenly across the
field of view, right to left. The robot's box is taken as in training (`associate`), the depth
and column held while none is, the track stepped by the robot's speeds, the sectors read from
the scan, and the last `stack` observations kept, newest first.
"""

from __future__ import annotations

import json

import numpy as np

try:  # on the robot: track.py copied beside this file
    import track
except ModuleNotFoundError:
    from jaxnav import track

OBS_NAMES = ("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")  # jaxnav.OBS_NAMES, kept here for the robot


def spec_of(weights) -> dict:
    """The observation's spec of exported `weights` (`train.export.robot_spec`); an export without
    one reads the paper's six numbers."""
    if "spec" not in weights:
        return {"obs_names": list(OBS_NAMES), "observation": {"track": False, "sectors": 0, "stack": 1}}
    return json.loads(str(weights["spec"]))


def scan_readings(scan, fov: float, sectors: int, r_max: float):
    """From a scan (beams evenly across `fov`, right to left): d_obs (the closest return), its
    bearing theta_obs (0 with none within r_max) and the closest return in each of `sectors` equal
    sectors (r_max where a sector has none)."""
    scan = np.asarray(scan, np.float64)
    angles = np.linspace(-0.5 * fov, 0.5 * fov, scan.shape[0])
    d_obs = float(np.min(scan))
    theta_obs = float(angles[int(np.argmin(scan))]) if d_obs < r_max else 0.0
    which = np.clip(np.floor((angles + 0.5 * fov) / (fov / max(sectors, 1))).astype(int), 0, max(sectors, 1) - 1)
    near = np.full(sectors, r_max)
    for j in range(sectors):
        if np.any(which == j):
            near[j] = min(r_max, float(np.min(scan[which == j])))
    return d_obs, theta_obs, near


def associate(columns, last_x: float, unassociated: int, gate_px: float, growth_px: float,
              spread: float | None = None, sigmas: float = 0.0):
    """The index of the box among `columns` (px) nearest `last_x`, if within the gate gate_px +
    growth_px x `unassociated` (periods since one was last taken), or, given the track's
    `spread` [px] of its predicted column and `sigmas` > 0, within `sigmas` spreads; None
    otherwise (`jaxnav.env.associate`)."""
    if len(columns) == 0:
        return None
    dist = np.abs(np.asarray(columns, np.float64) - last_x)
    i = int(np.argmin(dist))
    gate = sigmas * spread if spread is not None and sigmas > 0 else gate_px + growth_px * unassociated
    return i if dist[i] <= gate else None


class Follower:
    """The actor and the state its observation needs: held box, track, history (`reset` at a start)."""

    def __init__(self, weights: dict):
        self.weights = weights
        self.spec = spec_of(weights)
        if "geometry" not in self.spec:
            raise ValueError("weights: expected an export of train.export (with its spec), got one without; "
                             "export the actor again")
        check_weights(weights, len(self.spec["obs_names"]))
        tracked = self.spec["observation"]["track"]
        self.tracking = track.TrackParams(**self.spec["tracking"]) if tracked else None
        self.geometry = track.Geometry(**self.spec["geometry"]) if tracked else None
        self.reset()

    def reset(self) -> None:
        self.held = None  # (x_box px, d_ped m) last taken
        self.state = None  # track.TrackState
        self.history = []  # earlier observations, newest first
        self.unassociated = 0

    def observe(self, v: float, w: float, boxes, scan) -> np.ndarray:
        """The observation of this period (float32, as `spec["obs_names"]`) from the robot's speeds
        after this period's command (`v` m/s, `w` rad/s), the person boxes and the scan.

        Raises:
          ValueError: a NaN or infinite reading, or a start without a box of the person.
        """
        spec, observation = self.spec, self.spec["observation"]
        readings = [v, w, *(x for box in boxes for x in box), *np.ravel(scan)]
        if not np.all(np.isfinite(np.asarray(readings, np.float64))):
            raise ValueError("observe: expected finite speeds, boxes and scan readings, got a NaN or infinite one")
        tp, geo = self.tracking, self.geometry
        predicted = None
        if tp is not None and self.state is not None:
            predicted = track.predict(np, tp, geo, self.state, v, w)
        columns = [float(b[0]) for b in boxes]
        if self.held is None:
            if not boxes:
                raise ValueError("observe: the first period of an episode needs a box of the person")
            taken = 0
        elif spec["associate"]:
            last_x, spread = (self.held[0], None) if predicted is None else (
                float(track.column(np, geo, predicted)), float(track.column_sigma(np, tp, geo, predicted)))
            taken = associate(columns, last_x, self.unassociated, spec["gate_px"], spec["gate_growth_px"],
                              spread, spec.get("gate_sigmas", 0.0))  # exports before the track's gate: 0
        else:
            taken = 0 if boxes else None
        if taken is not None:
            column = min(max(columns[taken], 0.0), spec["width_px"])
            self.held = (column, float(boxes[taken][1]))
        self.unassociated = 0 if taken is not None else self.unassociated + 1
        d_obs, theta_obs, near = scan_readings(scan, spec["lidar_fov"], observation["sectors"], spec["lidar_range_max"])
        parts = [np.array([v, w, self.held[0], self.held[1], d_obs, theta_obs])]
        if tp is not None:
            if self.state is None:
                self.state = track.init(np, tp, geo, self.held[0], self.held[1])
            else:
                self.state = track.update(np, tp, geo, predicted, taken is not None, self.held[0], self.held[1])[0]
            parts.append(np.asarray(track.features(np, geo, self.state)))
        if observation["sectors"]:
            parts.append(np.clip(near, spec["lidar_range_min"], spec["lidar_range_max"]))
        obs = np.concatenate(parts).astype(np.float32)
        earlier = self.history or [obs] * (observation["stack"] - 1)
        self.history = ([obs] + earlier)[: observation["stack"] - 1]
        return np.concatenate([obs, *earlier])

    def act(self, obs) -> np.ndarray:
        """The normalised action (a_v, a_w) in [-1, 1] (`train.export.actor_forward`)."""
        return actor_forward(self.weights, obs)


def check_weights(weights, n: int) -> None:
    """ValueError naming the array unless exported `weights` are an actor of `n` readings:
    obs_offset and obs_scale (n,) (no zero scale), then layers w0, b0, w1, b1, ... whose shapes
    chain from n to the 2 actions, every number finite (a NaN weight would be a NaN motor command)."""
    layers = sum(1 for k in weights if k[:1] == "w" and k[1:].isdigit())
    need = ["obs_offset", "obs_scale"] + [f"{p}{i}" for i in range(layers) for p in "wb"]
    missing = [k for k in need if k not in weights]
    if missing or not layers:
        raise ValueError(f"weights: expected the arrays {', '.join(need if layers else need + ['w0', 'b0'])} "
                         f"(python -m train.export --numpy), missing {', '.join(missing or ['w0', 'b0'])}")
    width = n
    for k in need:
        a = np.asarray(weights[k])
        i = int(k[1:]) if k[0] in "wb" else -1
        out = a.shape[-1] if a.ndim else 0
        want = {"obs_offset": (n,), "obs_scale": (n,), "w": (width, out), "b": (width,)}[k if i < 0 else k[0]]
        if k[0] == "w" and i == layers - 1:
            want = (width, 2)
        if a.shape != want:
            raise ValueError(f"weights: {k}: expected shape {want}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"weights: {k}: expected finite numbers, got {a.ravel()[~np.isfinite(a.ravel())][0]}")
        if k[0] == "w":
            width = out
    if np.any(np.asarray(weights["obs_scale"]) == 0):
        raise ValueError("weights: obs_scale: expected no zero scale")


def pd_forward(pd: dict, obs):
    """The PD expert (`jaxnav.policies.pd_action`) in NumPy: obs (..., n) -> normalised action
    (..., 2) in [-1, 1] from the first six readings; `pd` its gains and the task's numbers
    (`spec["pd"]` of a residual actor's export)."""
    v, w, x_box, d_ped, d_obs, theta_obs = (obs[..., i] for i in range(6))
    v_target = pd["v_ff"] + pd["kp_d"] * (d_ped - pd["d_target"]) - pd["kd_d"] * (v - pd["v_ff"])
    w_target = -pd["kp_x"] * (x_box - pd["x_target"]) - pd["kd_x"] * pd["fx"] * w
    push = np.where((np.abs(theta_obs) < np.pi / 2) & (d_obs < pd["d_safe"]), pd["d_safe"] - d_obs, 0.0)
    v_target = v_target * (1.0 - np.clip(push / pd["d_safe"], 0.0, 1.0))
    w_target = w_target - pd["k_avoid"] * push * np.sign(theta_obs)
    return np.clip(np.stack([(v_target - v) / pd["dv_max"], (w_target - w) / pd["dw_max"]], -1), -1.0, 1.0)


def actor_forward(weights, obs):
    """The actor in NumPy: obs (..., n) -> action (..., 2) in [-1, 1] (ReLU hidden layers, tanh
    out; a residual actor's last layer is added to the PD's action, `pd_forward`, and clipped),
    n the exported actor's readings (`spec_of(weights)["obs_names"]`).

    Raises:
      ValueError: a NaN or infinite reading, named: a bad sensor value must not become a motor
        command (the robot's loop stops the robot instead, as docs/interop.md shows); weights
        that are not such an actor (`check_weights`), naming the array.
    """
    spec = spec_of(weights)
    names = spec["obs_names"]
    check_weights(weights, len(names))
    obs = np.asarray(obs, np.float32)
    if obs.shape[-1:] != (len(names),):
        raise ValueError(f"obs: expected (..., {len(names)}) readings {', '.join(names)}, got shape {obs.shape}")
    bad = ~np.isfinite(obs)
    if bad.any():
        i = int(np.argwhere(bad)[0][-1])
        raise ValueError(f"obs: expected finite readings, got {obs[..., i].ravel()[bad[..., i].ravel()][0]} "
                         f"in {names[i]}")
    x = (obs - weights["obs_offset"]) / weights["obs_scale"]
    n = sum(1 for k in weights if k.startswith("w"))
    for i in range(n - 1):
        x = np.maximum(x @ weights[f"w{i}"] + weights[f"b{i}"], 0.0)
    x = x @ weights[f"w{n - 1}"] + weights[f"b{n - 1}"]
    if spec.get("pd") is None:
        return np.tanh(x)
    return np.clip(pd_forward(spec["pd"], obs) + x, -1.0, 1.0)
