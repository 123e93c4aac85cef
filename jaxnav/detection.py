"""Detection models: what the policy observes of the true target (docs/noise_model.md, docs/world.md: Detection).

A detection model is a pytree (so it can live in the env's `Params` and be vmapped) with
`num_uniforms` (how many U(0, 1) variates it needs per step), `initial()` (its state at an
episode's start) and `sample(u, target, state) -> (Detection, state)`; with a crowd also
`sample_crowd(u, targets, state) -> (Candidates, state)`, the others' boxes (one more uniform per
other), among which the env associates the robot's box (`jaxnav.env.associate`). The state rides in the
episode state, so a model can carry misses and errors in time; the env draws the uniforms with
its own per-step draw, so a model adds no random key splits to the step. `jaxnav.camera.Target`
carries the conditions a model looks up: range, true x_box, image speed, walking speed, and how
far behind the person the background is.

Three models:
- `ExternalDetector`: detections made outside the env (the real YOLOv5s on rendered events, in
  `python -m eval`), handed to each step through the model's state.
- `GaussianDetector`: an ideal detector plus Gaussian pixel noise, independent from step to step.
- `TableDetector`: the YOLOv5s distilled by `python -m detector.distill` into tables over bins of
  (range, offset of the box from the image centre, image speed, walking speed, distance from the
  person to the wall or obstacle behind them: `jaxnav.camera.behind`). Per bin: a
  two-state Markov chain on detected / missed (P(detect | detected before), P(detect | missed
  before)); the box-centre error as bias + scale x (an AR(1) standard normal, replaced with
  probability p_wide by a `wide` times wider draw: the heavy tail); the chance that the best box
  is on something else. Where the person is not visible, false positives follow their own
  two-state chain, at columns drawn from the detector's. The detector's processing latency
  delays what it sees: the box is where the body was `latency_s` ago. Among others (a crowd) a
  second, small table over bins of each person's place among the rest in the image
  (`CROWD_AXES`: how much of the box a nearer person covers, how far the nearest other person's
  box is: `jaxnav.camera.crowding`) scales the followed person's chance of a box (`crowd_detect`;
  the bin of a person alone keeps the one-person tables as they are), gives each other their own
  two-state chain by their range and the same bins (`crowd_others_stay`, `crowd_others_recover`:
  they are farther away, and smaller in the image, than the one-person tables were fitted for),
  and the chance that a box merges with the neighbour's (`crowd_merge`: its centre moves halfway
  to theirs). The default env loads
  `DEFAULT_NOISE_MODEL`, the shipped file.
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.camera import DAVIS346, Target

DEFAULT_NOISE_MODEL = pathlib.Path(__file__).parent / "noise" / "yolov5s_sae.json"
FORMAT, VERSION = "jaxnav.noise_model", 2
AXES = ("range_m", "offset", "image_speed_pxps", "walk_speed_mps", "behind_m")  # the bins' conditions, in order
# Version 1 files have no behind_m axis: they load as one bin along it (the tables do not depend on it).
AXES_V1 = AXES[:4]
PER_BIN = ("p_stay", "p_recover", "bias_px", "scale_px", "p_wrong", "p_wide")  # tables of one value per bin
SCALARS = ("rho", "wide", "fp_start", "fp_stay", "latency_s")
PER_BIN_RANGES = {"p_stay": (0.0, 1.0), "p_recover": (0.0, 1.0), "p_wrong": (0.0, 1.0), "p_wide": (0.0, 1.0),
                  "scale_px": (0.0, np.inf)}  # allowed values; bias_px may be any finite number
IMAGE_WIDTH_PX = DAVIS346.width  # false positives' columns lie in the image
CROWD_AXES = ("covered", "apart")  # the crowd table's conditions (jaxnav.camera.crowding), in order
CROWD_TABLES = ("detect", "merge")  # its tables of one value per bin: crowd_detect, crowd_merge; and the
# others' chains, "others_stay" and "others_recover", per bin of their range ("others_range_m") and the crowd bins


class NoiseModelError(ValueError):
    """A noise-model file that cannot be used; the message names the file and the field."""


class Detection(NamedTuple):
    detected: jnp.ndarray  # () bool: the detector reports a box this step
    x_box: jnp.ndarray  # () px, the reported box's centre column (meaningless if not detected)
    on_target: jnp.ndarray  # () bool: the box is on the pedestrian (not a false positive)


def _normal(u):
    return math.sqrt(2.0) * jax.lax.erf_inv(2.0 * u - 1.0)


def _found_and_normal(u, p):
    """From one U(0, 1) each: found with probability p, and, where found, a standard normal
    independent of that (u / p is U(0, 1) given u < p): half the random bits of two draws."""
    return u < p, _normal(jnp.clip(u / jnp.maximum(p, 1e-6), 1e-7, 1.0 - 1e-7))


@struct.dataclass
class GaussianDetector:
    """Ideal detector plus noise: a visible pedestrian is found with probability `p_detect`, its
    box centre off by N(0, sigma_px^2) pixels, independently each step; no false positives."""

    p_detect: float = 1.0
    sigma_px: float = 2.0  # px
    num_uniforms: ClassVar[int] = 2

    def initial(self) -> tuple:
        return ()

    def sample(self, u: jnp.ndarray, target: Target, state: tuple) -> tuple[Detection, tuple]:
        """Args: u (2,) iid U(0, 1); target: the true target; state: (). Returns: the detection."""
        found = target.visible & (u[0] < self.p_detect)
        return Detection(found, target.x_box + self.sigma_px * _normal(u[1]), found), state

    def sample_crowd(self, u: jnp.ndarray, targets: Target, state: tuple) -> Candidates:
        """The others' boxes, as the followed person's. Args: u (N,) iid U(0, 1); targets: (N,) fields."""
        found, z = _found_and_normal(u, self.p_detect)
        return Candidates(targets.visible & found, targets.x_box + self.sigma_px * z,
                          jnp.arange(1, targets.x_box.shape[0] + 1)), state


class Candidates(NamedTuple):
    """Boxes beside the detection model's own, for the env's association (`jaxnav.env.associate`)."""

    detected: jnp.ndarray  # (C,) bool, reported
    x_box: jnp.ndarray  # (C,) px, centre columns
    on: jnp.ndarray  # (C,) int32, whom each is on: k other k, 0 the followed person, -1 no one


class Given(NamedTuple):
    """An `ExternalDetector`'s state: the detection the caller hands to the next step."""

    detected: jnp.ndarray  # () bool; with `boxes` M: (M,), each box
    x_box: jnp.ndarray  # () px; (M,)
    on: jnp.ndarray | None = None  # (M,) int32 whom each box is on (the caller matches them to the people); None: M = 0


@struct.dataclass
class ExternalDetector:
    """Detections made outside the env: before each step the caller puts the step's detection in
    the episode's detection state (`state.pipeline_state.replace(tracker=Given(detected, x_box))`)
    and the step uses it as it would a sampled one (depth read at its column, hold-last-value,
    reward, termination). At an episode's start nothing is given: the env holds the truth.

    With a crowd the caller gives up to `boxes` boxes per step (`Given` of (M,) arrays, with whom
    each is on), and every one is a candidate of the env's association (`sample_crowd`)."""

    boxes: int = struct.field(pytree_node=False, default=0)  # boxes per step with a crowd; 0: one, as scalars
    num_uniforms: ClassVar[int] = 0

    def initial(self) -> Given:
        if not self.boxes:
            return Given(jnp.zeros((), bool), jnp.zeros((), jnp.float32))
        m = self.boxes
        return Given(jnp.zeros(m, bool), jnp.zeros(m, jnp.float32), jnp.full(m, -1, jnp.int32))

    def sample(self, u: jnp.ndarray, target: Target, state: Given) -> tuple[Detection, Given]:
        if self.boxes:  # the given boxes are all candidates (sample_crowd)
            return Detection(jnp.zeros((), bool), jnp.zeros(()), jnp.zeros((), bool)), state
        return Detection(state.detected, state.x_box, state.detected), state

    def sample_crowd(self, u: jnp.ndarray, targets: Target, state: Given) -> tuple[Candidates, Given]:
        return Candidates(state.detected, state.x_box, state.on), state


class TrackState(NamedTuple):
    """A `TableDetector`'s memory from one step to the next."""

    detected: jnp.ndarray  # () bool, a box was reported last step
    z: jnp.ndarray  # () the AR(1) standard normal of the box-centre error
    others: jnp.ndarray | None = None  # (N,) bool, each other was boxed last step (with a crowd table's chains)


@struct.dataclass
class TableDetector:
    """The distilled detector (module docstring); build it with `load_noise_model`.

    Per-bin tables are flat (num_bins,) arrays in C order over `AXES`; `edges` holds each axis's
    inner bin edges (values below the first fall in bin 0, above the last in the last bin).
    """

    edges: tuple  # per axis (n_bins - 1,) inner edges
    p_stay: jnp.ndarray  # (B,) P(detect | detected last step)
    p_recover: jnp.ndarray  # (B,) P(detect | missed last step)
    bias_px: jnp.ndarray  # (B,) mean box-centre error [px]
    scale_px: jnp.ndarray  # (B,) spread of the error's core [px]
    p_wrong: jnp.ndarray  # (B,) P(the best box is on something else | detected)
    p_wide: jnp.ndarray  # (B,) probability of a draw from the wide component
    rho: float  # lag-1 autocorrelation of the error's core, per control step
    wide: float  # the wide component's spread as a multiple of the core's
    fp_start: float  # P(false positive | none last step), person not visible
    fp_stay: float  # P(false positive | one last step)
    fp_columns: jnp.ndarray  # (Q,) quantiles of the false positives' centre columns [px]
    latency_s: float  # s from the window's end to the detection
    # Among others, per bin of CROWD_AXES (each axis's inner edges; none: one neutral bin): a factor
    # on the chance of a box, and P(the box merges with the neighbour's | found).
    crowd_edges: tuple = struct.field(default_factory=lambda: (jnp.zeros(0),) * 2)
    crowd_detect: jnp.ndarray = struct.field(default_factory=lambda: jnp.ones(1))  # (C,)
    crowd_merge: jnp.ndarray = struct.field(default_factory=lambda: jnp.zeros(1))  # (C,)
    # The others' chain, P(a box | one last step) and P(a box | none last step), (2 x R x C,) over
    # (the followed person's box this step: none / one, range bins, crowd bins): the YOLOv5s boxes
    # the one or the other of two people near each other more often than both. None: the followed
    # person's long-run rate at their conditions times crowd_detect, without memory.
    crowd_others_edges: jnp.ndarray | None = None  # (R - 1,) m
    crowd_others_stay: jnp.ndarray | None = None
    crowd_others_recover: jnp.ndarray | None = None
    num_uniforms: ClassVar[int] = 6

    def initial(self) -> TrackState:
        return TrackState(jnp.asarray(True), jnp.zeros(()))

    def bin_of(self, target: Target) -> jnp.ndarray:
        """() int32, the flat bin index of the target's conditions."""
        values = (target.range, target.offset, jnp.abs(target.image_speed), target.walk_speed, target.behind)
        index = jnp.zeros((), jnp.int32)
        for value, inner in zip(values, self.edges):
            index = index * (inner.shape[0] + 1) + jnp.sum(value >= inner).astype(jnp.int32)
        return index

    def crowd_bin_of(self, target: Target) -> jnp.ndarray:
        """() int32, the flat crowd bin of the target's place among others (`CROWD_AXES`)."""
        index = jnp.zeros((), jnp.int32)
        for value, inner in zip((target.covered, target.apart), self.crowd_edges):
            index = index * (inner.shape[0] + 1) + jnp.sum(value >= inner).astype(jnp.int32)
        return index

    def sample(self, u: jnp.ndarray, target: Target, state: TrackState) -> tuple[Detection, TrackState]:
        """Args: u (6,) iid U(0, 1); target: the true target; state: last step's. Returns: the
        detection and the next state."""
        b, c = self.bin_of(target), self.crowd_bin_of(target)
        p = jnp.minimum(self.crowd_detect[c] * jnp.where(state.detected, self.p_stay[b], self.p_recover[b]), 1.0)
        found = target.visible & (u[0] < p)
        z = self.rho * state.z + jnp.sqrt(1.0 - self.rho**2) * _normal(u[1])  # jnp: rho may be traced (vmapped Params)
        spread = jnp.where(u[2] < self.p_wide[b], self.wide * _normal(u[3]), z)
        seen = target.x_box - target.image_speed * self.latency_s  # where the body was when the window ended
        on_body = seen + self.bias_px[b] + self.scale_px[b] * spread
        # u[4] places a box elsewhere, which a merge never is: here it decides the merge.
        on_body = jnp.where(u[4] < self.crowd_merge[c], on_body + 0.5 * (target.neighbour_x - target.x_box), on_body)
        q = self.fp_columns
        f = u[4] * (q.shape[0] - 1)
        i = jnp.minimum(jnp.floor(f).astype(jnp.int32), q.shape[0] - 2)
        elsewhere = q[i] + (f - i) * (q[i + 1] - q[i])
        wrong = u[5] < self.p_wrong[b]
        fp = ~target.visible & (u[0] < jnp.where(state.detected, self.fp_stay, self.fp_start))
        on_target = found & ~wrong
        detected = found | fp
        x_box = jnp.where(on_target, on_body, elsewhere)
        return Detection(detected, x_box, on_target), state._replace(detected=detected, z=z)

    def sample_crowd(self, u: jnp.ndarray, targets: Target, state: TrackState) -> tuple[Candidates, TrackState]:
        """The others' boxes (docs/noise_model.md, Crowds): each visible one is found by its own
        two-state chain of its range and crowd bin, given whether the followed person's box was
        reported this step (`crowd_others_stay`, `crowd_others_recover`; without them: with its
        bin's long-run detection rate of the followed person's tables, p_recover / (1 - p_stay +
        p_recover), times its crowd bin's factor, without memory), its box off by bias + scale x
        N(0, 1) of the followed person's tables, delayed by the latency, merged with its
        neighbour's as the followed person's.

        Args: u (N,) iid U(0, 1); targets: (N,) fields; state: the model's after this step's
        `sample` of the followed person; its `others` of another length than N (the initial
        state's: none) starts each chain as boxed.
        """
        b, c = jax.vmap(self.bin_of)(targets), jax.vmap(self.crowd_bin_of)(targets)
        n = targets.x_box.shape[0]
        boxed = state.others if state.others is not None and state.others.shape == (n,) else jnp.ones(n, bool)
        if self.crowd_others_stay is None:
            rate = self.p_recover[b] / jnp.maximum(1.0 - self.p_stay[b] + self.p_recover[b], 1e-6)
            rate = jnp.minimum(self.crowd_detect[c] * rate, 1.0)
        else:
            far = jnp.sum(targets.range[:, None] >= self.crowd_others_edges, -1).astype(jnp.int32)
            given = state.detected.astype(jnp.int32) * (self.crowd_others_stay.shape[0] // 2)
            cell = given + far * self.crowd_detect.shape[0] + c
            rate = jnp.where(boxed, self.crowd_others_stay[cell], self.crowd_others_recover[cell])
        # One uniform each: found (u < rate), then u / rate, U(0, 1) given found, splits into the
        # merge (below crowd_merge) and, rescaled, the error's normal.
        found, v = u < rate, u / jnp.maximum(rate, 1e-6)
        m = self.crowd_merge[c]
        merged = v < m
        z = _normal(jnp.clip(jnp.where(merged, v / jnp.maximum(m, 1e-6), (v - m) / (1.0 - m)), 1e-7, 1.0 - 1e-7))
        seen = targets.x_box - targets.image_speed * self.latency_s
        x_box = seen + self.bias_px[b] + self.scale_px[b] * z
        x_box = jnp.where(merged, x_box + 0.5 * (targets.neighbour_x - targets.x_box), x_box)
        found = targets.visible & found
        return Candidates(found, x_box, jnp.arange(1, n + 1)), state._replace(others=found)


def _fail(path, message):
    raise NoiseModelError(f"{path}: {message}")


def _ndim(value) -> int:
    """How many axes a table of the file has (-1 where it is ragged: `_numbers` names it)."""
    try:
        return np.ndim(value)
    except ValueError:
        return -1


def _numbers(path, name: str, value, shape: tuple | None) -> np.ndarray:
    """`value` as a float32 array of finite numbers (of `shape`, if given), or a NoiseModelError."""
    try:
        table = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        _fail(path, f"{name}: expected numbers{f' of shape {shape}' if shape else ''}, got a ragged or non-numeric table")
    if shape is not None and table.shape != shape:
        _fail(path, f"{name}: expected numbers of shape {shape} (the axes' bins), got shape {table.shape}")
    if not np.all(np.isfinite(table)):
        _fail(path, f"{name}: expected finite numbers, got {table[~np.isfinite(table)].flat[0]}"
                    f"{' (a null?)' if np.isnan(table).any() else ''}")
    return table.astype(np.float32)


def load_noise_model(path: str | pathlib.Path = DEFAULT_NOISE_MODEL) -> TableDetector:
    """A `TableDetector` from a file of `python -m detector.distill`.

    Raises:
      NoiseModelError: the file is missing, not JSON, of another format or version, or a field is
        missing or of the wrong shape; the message names the file and the field.
    """
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        _fail(path, "no such noise-model file (python -m detector.distill writes one)")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        _fail(path, f"not a readable JSON noise-model file ({e})")
    return noise_model_from(data, path)


def noise_model_from(data: dict, path: str | pathlib.Path = "<fields>") -> TableDetector:
    """A `TableDetector` from the fields of a noise-model file (checked as `load_noise_model`
    checks them; `path` names the source in errors)."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        _fail(path, f"expected format {FORMAT!r}, got {data.get('format') if isinstance(data, dict) else data!r}")
    version = data.get("version")
    if version not in (1, VERSION):
        _fail(path, f"expected version 1 or {VERSION}, got {version!r} (re-run python -m detector.distill)")
    expected = AXES_V1 if version == 1 else AXES
    axes = data.get("axes")
    if not isinstance(axes, dict) or tuple(axes) != expected:
        _fail(path, f"axes: expected {', '.join(expected)} in that order (version {version}), got "
                    f"{axes if axes is None else list(axes)}")
    edges = []
    for name, inner in axes.items():
        inner = np.asarray(inner, np.float32)
        if inner.ndim != 1 or not np.all(np.diff(inner) > 0):
            _fail(path, f"axes.{name}: expected increasing inner bin edges, got {axes[name]!r}")
        edges.append(inner)
    shape = tuple(len(e) + 1 for e in edges)
    edges += [np.zeros(0, np.float32)] * (len(AXES) - len(edges))  # version 1: one bin along behind_m
    tables = {}
    for name in PER_BIN:
        if name not in data:
            _fail(path, f"missing field {name!r}")
        table = _numbers(path, name, data[name], shape)
        low, high = PER_BIN_RANGES.get(name, (-np.inf, np.inf))
        if not np.all((table >= low) & (table <= high)):
            bad = table[(table < low) | (table > high)].flat[0]
            _fail(path, f"{name}: expected values in [{low:g}, {high:g}], got {bad:g}")
        tables[name] = jnp.asarray(table.reshape(-1))
    scalars = {}
    for name in SCALARS:
        value = data.get(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            _fail(path, f"{name}: expected a finite number, got {value!r}")
        scalars[name] = float(value)
    if not 0 <= scalars["rho"] < 1:
        _fail(path, f"rho: expected a number in [0, 1), got {scalars['rho']}")
    for name in ("fp_start", "fp_stay"):
        if not 0 <= scalars[name] <= 1:
            _fail(path, f"{name}: expected a probability in [0, 1], got {scalars[name]}")
    for name in ("wide", "latency_s"):
        if scalars[name] < 0:
            _fail(path, f"{name}: expected a number >= 0, got {scalars[name]}")
    columns = _numbers(path, "fp_columns", data.get("fp_columns", []), None)
    if columns.ndim != 1 or len(columns) < 2 or not np.all(np.diff(columns) >= 0):
        _fail(path, "fp_columns: expected at least two increasing quantiles [px]")
    if columns[0] < 0 or columns[-1] > IMAGE_WIDTH_PX:
        _fail(path, f"fp_columns: expected columns within the image, [0, {IMAGE_WIDTH_PX:g}] px, got "
                    f"{columns[0]:g} .. {columns[-1]:g}")
    return TableDetector(edges=tuple(jnp.asarray(e) for e in edges), fp_columns=jnp.asarray(columns),
                         **tables, **scalars, **_crowd_tables(path, data.get("crowd")))


def _crowd_tables(path, crowd) -> dict:
    """The TableDetector fields of a file's optional `crowd` section (`jaxnav.noise.crowd_fit`):
    {"axes": {covered: edges, apart: edges}, "detect": table, "merge": table, "others_range_m": edges,
    "others_stay": table, "others_recover": table (each: the followed person's box none / one, range
    bins, covered, apart; or without the first axis: the same either way)}; none: one neutral bin."""
    if crowd is None:
        return {}
    if not isinstance(crowd, dict) or not isinstance(crowd.get("axes"), dict) or tuple(crowd["axes"]) != CROWD_AXES:
        _fail(path, f"crowd.axes: expected {', '.join(CROWD_AXES)} in that order, got "
                    f"{list(crowd['axes']) if isinstance(crowd, dict) and isinstance(crowd.get('axes'), dict) else crowd!r}")
    edges = []
    for name, inner in crowd["axes"].items():
        inner = _numbers(path, f"crowd.axes.{name}", inner, None)
        if inner.ndim != 1 or not np.all(np.diff(inner) > 0):
            _fail(path, f"crowd.axes.{name}: expected increasing inner bin edges, got {crowd['axes'][name]!r}")
        edges.append(inner)
    shape = tuple(len(e) + 1 for e in edges)
    tables = {}
    for name, (low, high) in zip(CROWD_TABLES, ((0.0, np.inf), (0.0, 1.0))):
        if name not in crowd:
            _fail(path, f"missing field crowd.{name!r}")
        table = _numbers(path, f"crowd.{name}", crowd[name], shape)
        if not np.all((table >= low) & (table <= high)):
            _fail(path, f"crowd.{name}: expected values in [{low:g}, {high:g}], got "
                        f"{table[(table < low) | (table > high)].flat[0]:g}")
        tables[f"crowd_{name}"] = jnp.asarray(table.reshape(-1))
    if any(name in crowd for name in ("others_range_m", "others_stay", "others_recover")):
        far = _numbers(path, "crowd.others_range_m", crowd.get("others_range_m"), None)
        if far.ndim != 1 or not np.all(np.diff(far) > 0):
            _fail(path, f"crowd.others_range_m: expected increasing inner bin edges [m], got {crowd.get('others_range_m')!r}")
        tables["crowd_others_edges"] = jnp.asarray(far)
        for name in ("others_stay", "others_recover"):
            plain = _ndim(crowd.get(name)) == 3  # a file of before 2026-12-24: the same chain either way
            table = _numbers(path, f"crowd.{name}", crowd.get(name), (len(far) + 1, *shape) if plain else
                             (2, len(far) + 1, *shape))
            table = np.stack([table, table]) if plain else table
            if not np.all((table >= 0) & (table <= 1)):
                _fail(path, f"crowd.{name}: expected probabilities in [0, 1], got {table[(table < 0) | (table > 1)].flat[0]:g}")
            tables[f"crowd_{name}"] = jnp.asarray(table.reshape(-1))
    return {"crowd_edges": tuple(jnp.asarray(e) for e in edges), **tables}
