"""The detection-noise model among others: `python -m jaxnav.noise.crowd_fit --records LOOP.npz`.

Closed-loop records with a crowd (`python -m eval.record --crowd N`: the shipped detector in
the loop, every person's ideal view and every box it gave, each matched to whom it is on by the
loop, IoU >= 0.3) fit the model's crowd table (`jaxnav.detection.CROWD_AXES`), per bin of a
person's place among the others in the image (`jaxnav.camera.crowding`: the share of its box
that a nearer person's covers; how far the nearest other person's box centre is, in box widths,
or nobody else in view):

- `detect`: the factor on the followed person's chance of a box from the one-person tables (its
  chain, given a box on them the step before), (boxes on them + k) / (the tables' chances + k)
  over the steps they are visible in the bin, k = `noise_fit.PSEUDO_COUNT`: a bin with few
  samples stays near 1;
- `others_stay`, `others_recover`: the others' two-state chain, P(a box on them | one the step
  before) and P(a box | none), given whether the followed person has a box the same step, per
  bin of their range (`OTHERS_RANGE_M`) and the crowd bins, each (boxes + k x the range's pooled
  chance) / (visible steps + k) over the steps into the bin with (without) a box on them before:
  a box on someone else lasts as the detector's did. The YOLOv5s boxes the one or the other of
  two people near each other more often than both (in the 2026-12-24 records, 0.63 of the others
  within 0.75 box widths of the followed person when it missed the followed person, 0.24 when it
  boxed them); a chain that ignores the followed person's box sends the robot's box to someone
  else about half as often as the loop does. The
  others walk anywhere along the route, most of them farther away (a median of 5.8 m in the
  first records, a tenth beyond 11 m) and smaller in the image than the one-person tables were
  fitted for (the followed person at 1.5-3 m): the YOLOv5s boxes a fifth of them where the
  tables would say three quarters;
- `merge`: the share of the boxes on a person that span their neighbour's centre too (two people
  in one box), shrunk toward the pooled share with the same k.

The bin of a person alone (nobody covering them, the nearest other at least the last edge away)
keeps the one-person tables unchanged (factor 1, no merges), so a run without others samples
exactly what it did before. The one-person tables come from the model file given (`--model`) as
they are; the crowd section is added to them (`--out`).

Validation on the records' held-out episodes: per crowd bin the detector's and the model's chance
of a box on a visible person, and the merge share; then the association itself
(`jaxnav.env.associate`, from each sequence's recorded state) run over the detector's boxes (which
gives back the loop's own association, checked) and over the model's sampled on the same
conditions: the share of steps on the right person, on someone else and on no one, and how long
a run on someone else lasts. The file's card is written beside it (`NAME_crowd.md`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import detection, flags, stats
from jaxnav.noise import fit as noise_fit
from jaxnav.camera import Target
from jaxnav.env import associate, make_env

# Inner edges per jaxnav.detection.CROWD_AXES. apart is inf when nobody else is in view: past
# NOBODY is the bin of a person alone in the image, and below it, 1.5 box widths or more apart,
# others are in view (in the 2026-12-24 records the followed person was boxed 10 % less often
# then than the one-person tables say, and as often as they say with nobody in view).
NOBODY = 1e6
EDGES = {"covered": (0.25, 0.5), "apart": (0.75, 1.5, NOBODY)}
OTHERS_RANGE_M = (3.0, 5.0, 7.0, 9.0)  # inner edges of the others' range bins


class CrowdRecords(NamedTuple):
    """The crowd's part of closed-loop records (`eval.record --crowd`): S sequences of T steps, P
    people (the followed person first), M boxes per step."""

    visible: np.ndarray  # (S, T, P) bool, in view with a clear line of sight
    x_true: np.ndarray  # (S, T, P) px, box centre column where the body was when the read window ended
    offset: np.ndarray  # (S, T, P)
    range_m: np.ndarray  # (S, T, P)
    image_speed: np.ndarray  # (S, T, P) px/s
    walk_speed: np.ndarray  # (S, T, P) m/s
    behind: np.ndarray  # (S, T, P) m
    covered: np.ndarray  # (S, T, P), jaxnav.camera.crowding
    apart: np.ndarray  # (S, T, P), box widths (inf: nobody else visible)
    neighbour_x: np.ndarray  # (S, T, P) px
    boxes: np.ndarray  # (S, T, M, 4) the detector's boxes given to the step (nan rows: none)
    boxes_on: np.ndarray  # (S, T, M) int, whom each is on: p, or -1 (none, or no one)
    start_x: np.ndarray  # (S,) px, the robot's box column before the sequence's first step
    start_unassociated: np.ndarray  # (S,) steps without a box then
    box_on: np.ndarray  # (S, T) int, whom the loop's robot box was on (0 followed, k other k, -1 none)


def load(paths: list[str]) -> tuple[CrowdRecords, np.ndarray, list[str]]:
    """The union of records files (the same crowd and sequence length each): the records, the
    held-out mask (S,) and each file's command. A file without crowd records or of another shape
    is reported by path."""
    parts, held, commands = [], [], []
    for path in paths:
        why = flags.not_npz(path)
        if why:
            raise detection.NoiseModelError(f"{path}: not a readable records file ({why})")
        try:
            with np.load(path, allow_pickle=False) as f:
                missing = [k for k in CrowdRecords._fields if f"crowd_{k}" not in f]
                if missing:
                    raise detection.NoiseModelError(f"{path}: no crowd records (crowd_{missing[0]} missing): record "
                                                    "them with python -m eval.record --crowd N")
                part = CrowdRecords(*(np.asarray(f[f"crowd_{k}"]) for k in CrowdRecords._fields))
                held.append(np.asarray(f["held_out"], bool))
                _check_shapes(path, part, held[-1])
                parts.append(part)
                commands.append(str(f["command"]))
        except (OSError, ValueError) as e:
            if isinstance(e, detection.NoiseModelError):
                raise
            raise detection.NoiseModelError(f"{path}: not a readable records file ({e})") from e
    shapes = {p.boxes.shape[1:] + p.visible.shape[2:] for p in parts}
    if len(shapes) > 1:
        raise detection.NoiseModelError(f"records: {', '.join(paths)} differ in steps, boxes or people "
                                        f"({sorted(shapes)}); record them with the same --chunk and --crowd")
    return CrowdRecords(*(np.concatenate(x) for x in zip(*parts))), np.concatenate(held), commands


def _check_shapes(path, records: CrowdRecords, held: np.ndarray) -> None:
    """NoiseModelError naming the file and the array unless every array of one file's records
    has the shape crowd_visible's (S, T, P) and crowd_boxes' M say (a file cut short or edited)."""
    if records.visible.ndim != 3 or records.boxes.ndim != 4 or records.boxes.shape[-1] != 4:
        raise detection.NoiseModelError(f"{path}: crowd_visible and crowd_boxes: expected shapes (S, T, P) and "
                                        f"(S, T, M, 4), got {records.visible.shape} and {records.boxes.shape}")
    (s, t, p), m = records.visible.shape, records.boxes.shape[2]
    want = {"boxes": (s, t, m, 4), "boxes_on": (s, t, m), "start_x": (s,), "start_unassociated": (s,), "box_on": (s, t)}
    for name, x in [*records._asdict().items(), ("held_out", held)]:
        shape = want.get(name, (s,) if name == "held_out" else (s, t, p))
        if x.shape != shape:
            prefix = "" if name == "held_out" else "crowd_"
            raise detection.NoiseModelError(f"{path}: {prefix}{name}: expected shape {shape} (S, T, P = {s}, {t}, {p} "
                                            f"as crowd_visible's, M = {m} boxes), got {x.shape}")


def select(records: CrowdRecords, rows: np.ndarray) -> CrowdRecords:
    return CrowdRecords(*(x[rows] for x in records))


def _whose(records: CrowdRecords) -> np.ndarray:
    """(S, T, P, M) bool: the detector's box m is on person p."""
    return records.boxes_on[..., None, :] == np.arange(records.visible.shape[-1])[:, None]


def people_detected(records: CrowdRecords) -> np.ndarray:
    """(S, T, P) bool: a box of the detector's is on the person."""
    return _whose(records).any(-1)


def crowd_bins(records: CrowdRecords, edges: dict = EDGES) -> np.ndarray:
    return noise_fit.bin_index(edges, (records.covered, records.apart))


def alone_bin(edges: dict = EDGES) -> int:
    """The flat bin of a person alone: nobody covering, the nearest other past the last edge."""
    return len(edges["apart"])


def merged(records: CrowdRecords) -> tuple[np.ndarray, np.ndarray]:
    """(S, T, P) for each visible person with someone else in view: a box on them, and one of
    those boxes spanning their neighbour's centre too."""
    mine = _whose(records)
    lo = np.minimum(records.x_true, records.neighbour_x)[..., None]
    hi = np.maximum(records.x_true, records.neighbour_x)[..., None]
    spans = mine & (records.boxes[..., None, :, 0] <= lo) & (records.boxes[..., None, :, 2] >= hi)
    near = records.visible & np.isfinite(records.apart)
    return near & mine.any(-1), near & spans.any(-1)


def expected(model: detection.TableDetector, fields: dict, records: CrowdRecords, detected: np.ndarray):
    """(S, T) the one-person tables' chance of a box on the followed person, from its chain given
    a box on them the step before (nan on a sequence's first step), as the model samples it
    before its crowd factor."""
    me = jax.tree.map(lambda x: x[..., 0], records)
    b = noise_fit.bin_index(fields["axes"], (me.range_m, me.offset, np.abs(me.image_speed), me.walk_speed, me.behind))
    stay, recover = np.asarray(model.p_stay), np.asarray(model.p_recover)
    chain = np.full(b.shape, np.nan)
    chain[:, 1:] = np.where(detected[:, :-1, 0], stay[b[:, 1:]], recover[b[:, 1:]])
    return chain


def fit(records: CrowdRecords, model: detection.TableDetector, fields: dict, edges: dict = EDGES,
        others_range: tuple = OTHERS_RANGE_M) -> dict:
    """The file's `crowd` section from `records`, relative to the one-person tables of `model`."""
    shape = tuple(len(e) + 1 for e in edges.values())
    nb, k = int(np.prod(shape)), noise_fit.PSEUDO_COUNT
    c = crowd_bins(records, edges)
    det = people_detected(records)
    chance = expected(model, fields, records, det)
    use = records.visible[..., 0] & np.isfinite(chance)
    mine = c[..., 0][use]
    hits = np.bincount(mine, weights=det[..., 0][use].astype(float), minlength=nb)
    factor = (hits + k) / (np.bincount(mine, weights=chance[use], minlength=nb) + k)
    far = np.sum(records.range_m[:, 1:, 1:][..., None] >= np.asarray(others_range), -1)
    cell = far * nb + c[:, 1:, 1:]
    cells = (len(others_range) + 1) * nb
    now, before = det[:, 1:, 1:], det[:, :-1, 1:]
    followed = np.broadcast_to(det[:, 1:, :1], now.shape)
    chains = []
    for mask in (records.visible[:, 1:, 1:] & before, records.visible[:, 1:, 1:] & ~before):
        given = []
        for with_box in (False, True):
            m = mask & (followed == with_box)
            boxed = np.bincount(cell[m], weights=now[m].astype(float), minlength=cells).reshape(-1, nb)
            steps = np.bincount(cell[m], minlength=cells).astype(float).reshape(-1, nb)
            pooled_all = boxed.sum() / max(steps.sum(), 1.0)
            row = np.where(steps.sum(1) > 0, boxed.sum(1) / np.maximum(steps.sum(1), 1.0), pooled_all)[:, None]
            given.append(((boxed + k * row) / (steps + k), steps))
        chains.append(tuple(np.stack(x) for x in zip(*given)))
    (stay, stay_n), (recover, recover_n) = chains
    on, spans = merged(records)
    boxed = np.bincount(c[on], minlength=nb).astype(float)
    merges = np.bincount(c[on], weights=spans[on].astype(float), minlength=nb)
    pooled = merges.sum() / max(boxed.sum(), 1.0)
    merge = (merges + k * pooled) / (boxed + k)
    alone = alone_bin(edges)
    factor[alone], merge[alone] = 1.0, 0.0

    def table(x):
        return np.round(np.asarray(x).reshape(shape), 5).tolist()

    return {"axes": {name: list(edges[name]) for name in detection.CROWD_AXES}, "detect": table(factor),
            "merge": table(merge), "others_range_m": list(others_range),
            "others_stay": np.round(stay.reshape(2, -1, *shape), 5).tolist(),
            "others_recover": np.round(recover.reshape(2, -1, *shape), 5).tolist(),
            "samples_per_bin": table(np.bincount(c[records.visible], minlength=nb)),
            "others_samples": (stay_n + recover_n).reshape(2, -1, *shape).astype(int).tolist()}


def _targets(records: CrowdRecords) -> Target:
    """Every person's `Target` (S, T, P) from the records (the fields the model reads)."""
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    zeros = jnp.zeros(records.visible.shape, jnp.float32)
    return Target(visible=jnp.asarray(records.visible), x_box=f(records.x_true), offset=f(records.offset),
                  box=jnp.zeros((*zeros.shape, 4)), depth=zeros, range=f(records.range_m), bearing=zeros,
                  image_speed=f(records.image_speed), walk_speed=f(records.walk_speed), row=zeros,
                  behind=f(records.behind), covered=f(records.covered), apart=f(records.apart),
                  neighbour_x=f(records.neighbour_x))


def _associated(params, width: float, start_x, start_waited, detected, x_box, on):
    """The env's association over a sequence of candidates (T, C) from its start state: whom the
    robot's box is on (T,)."""
    def one(carry, xs):
        held, waited = carry
        taken, x, whom = associate(params, held, waited, *xs)
        return (jnp.where(taken, jnp.clip(x, 0.0, width), held), jnp.where(taken, 0, waited + 1)), whom

    return jax.lax.scan(one, (start_x, start_waited), (detected, x_box, on))[1]


def replay_detector(params, records: CrowdRecords) -> np.ndarray:
    """(S, T) whom the robot's box is on with the detector's recorded boxes, as the loop gave them."""
    detected = np.isfinite(records.boxes[..., 0])
    x_box = np.where(detected, 0.5 * (records.boxes[..., 0] + records.boxes[..., 2]), 0.0)
    on = np.where(detected, records.boxes_on, -1)
    run = jax.jit(jax.vmap(lambda *a: _associated(params, params.camera.davis.width, *a)))
    return np.asarray(run(jnp.asarray(records.start_x), jnp.asarray(records.start_unassociated, jnp.int32),
                          jnp.asarray(detected), jnp.asarray(x_box, jnp.float32), jnp.asarray(on, jnp.int32)))


def replay_model(model: detection.TableDetector, params, records: CrowdRecords, start_detected: np.ndarray,
                 key: jax.Array, replicates: int) -> tuple[np.ndarray, np.ndarray]:
    """The model on the records' conditions (latency 0: the records' columns are already where
    the bodies were when the windows ended), `replicates` times: (R, S, T, P) a box on each
    person, and (R, S, T) whom the associated box is on. Each sequence's chains start in
    `start_detected` (S, P)."""
    targets = _targets(records)
    width = params.camera.davis.width

    def sequence(people: Target, first, start_x, start_waited, key):
        def one(tracker, xs):
            person, k = xs
            u = jax.random.uniform(k, (model.num_uniforms + person.x_box.shape[0] - 1,), minval=1e-7, maxval=1 - 1e-7)
            me = jax.tree.map(lambda x: x[0], person)
            more = jax.tree.map(lambda x: x[1:], person)
            det, tracker = model.sample(u[:model.num_uniforms], me, tracker)
            crowd, tracker = model.sample_crowd(u[model.num_uniforms:], more, tracker)
            detected = jnp.concatenate([det.detected[None], crowd.detected])
            x_box = jnp.concatenate([det.x_box[None], crowd.x_box])
            on = jnp.concatenate([jnp.where(det.on_target, 0, -1)[None], crowd.on])
            return tracker, (jnp.concatenate([det.on_target[None], crowd.detected]), detected, x_box, on)

        keys = jax.random.split(key, people.visible.shape[0])
        start = model.initial()._replace(detected=first[0], others=first[1:])
        boxed, detected, x_box, on = jax.lax.scan(one, start, (people, keys))[1]
        return boxed, _associated(params, width, start_x, start_waited, detected, x_box, on)

    run = jax.jit(jax.vmap(jax.vmap(sequence), in_axes=(None, None, None, None, 0)))
    keys = jax.vmap(lambda k: jax.random.split(k, records.visible.shape[0]))(jax.random.split(key, replicates))
    boxed, whom = run(targets, jnp.asarray(start_detected), jnp.asarray(records.start_x, jnp.float32),
                      jnp.asarray(records.start_unassociated, jnp.int32), keys)
    return np.asarray(boxed), np.asarray(whom)


def wrong_runs(whom: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive steps with the robot's box on someone else, over (..., T)."""
    return noise_fit.runs_of(whom >= 1)


def _shares(whom: np.ndarray) -> dict:
    return {"right": float(np.mean(whom == 0)), "wrong": float(np.mean(whom >= 1)), "none": float(np.mean(whom < 0))}


def _run_figures(whom: np.ndarray) -> dict:
    runs = wrong_runs(whom)
    return {"runs_per_1000_steps": 1000.0 * len(runs) / max(whom.size, 1),
            "mean_run_steps": float(runs.mean()) if len(runs) else 0.0,
            "longest_run_steps": int(runs.max()) if len(runs) else 0}


def validate(model: detection.TableDetector, fields: dict, params, records: CrowdRecords, key: jax.Array,
             edges: dict = EDGES, replicates: int = 20, draws: int = 400, seed: int = 0) -> dict:
    """The detector against the model on `records` (module docstring), from each sequence's
    second step on (the model's chain starts where the detector's first step is)."""
    det = people_detected(records)
    boxed, m_whom = replay_model(model, params, records, det[:, 0], key, replicates)
    whom = replay_detector(params, records)
    loop_agrees = float(np.mean(whom == records.box_on))
    c = crowd_bins(records, edges)
    shape = tuple(len(e) + 1 for e in edges.values())
    nb = int(np.prod(shape))
    vis = records.visible[:, 1:]
    c, det, boxed = c[:, 1:], det[:, 1:], boxed[:, :, 1:]
    on, spans = (x[:, 1:] for x in merged(records))
    rng = np.random.default_rng(seed)
    weights = stats.resample_weights(rng, len(vis), draws)  # (draws, S): sequences resampled

    def per_seq(mask, value):
        out = np.zeros((mask.shape[0], nb))
        for s in range(mask.shape[0]):
            np.add.at(out[s], c[s][mask[s]], value[s][mask[s]])
        return out

    rows, people = [], np.arange(vis.shape[-1])
    for role, keep in (("followed", people == 0), ("others", people >= 1)):
        v, o = vis & keep, on & keep
        d_num, d_den = per_seq(v, det.astype(float)), per_seq(v, np.ones(v.shape))
        g_num, g_den = per_seq(o, spans.astype(float)), per_seq(o, np.ones(o.shape))
        with np.errstate(invalid="ignore", divide="ignore"):
            rate_ci = stats.interval((weights @ d_num) / (weights @ d_den))
            merge_ci = stats.interval((weights @ g_num) / (weights @ g_den))
        for i in range(nb):
            n = int(d_den[:, i].sum())
            if not n:
                continue
            in_bin = np.broadcast_to(((c == i) & v)[None], boxed.shape)
            rows.append({"role": role, "bin": i, "index": [int(j) for j in np.unravel_index(i, shape)], "visible": n,
                         "detector_rate": float(d_num[:, i].sum() / n), "rate_ci": rate_ci[:, i].tolist(),
                         "model_rate": float(boxed[in_bin].mean()), "with_neighbour_boxed": int(g_den[:, i].sum()),
                         "detector_merge": float(g_num[:, i].sum() / max(g_den[:, i].sum(), 1)),
                         "merge_ci": merge_ci[:, i].tolist(),
                         "model_merge": float(np.asarray(fields["merge"]).reshape(-1)[i])})
    whom, m_whom = whom[:, 1:], m_whom[:, :, 1:]
    per = np.stack([(whom == 0).sum(1), (whom >= 1).sum(1), (whom < 0).sum(1)], 1).astype(float)  # (S, 3)
    boot = (weights @ per) / (weights @ per).sum(1, keepdims=True)
    share_ci = stats.interval(boot)
    run_ci = []
    for w in weights[:100]:  # runs on someone else, sequences resampled
        picked = np.repeat(np.arange(len(whom)), w.astype(int))
        run_ci.append(_run_figures(whom[picked])["mean_run_steps"])
    return {"bins": rows, "loop_agrees": loop_agrees, "steps": int(whom.size), "replicates": replicates,
            "detector": {**_shares(whom), **_run_figures(whom)}, "model": {**_shares(m_whom), **_run_figures(m_whom)},
            "share_ci": {name: share_ci[:, j].tolist() for j, name in enumerate(("right", "wrong", "none"))},
            "mean_run_ci": stats.interval(run_ci).tolist()}


@dataclasses.dataclass(frozen=True)
class CrowdFitConfig:
    """Settings of `python -m jaxnav.noise.crowd_fit` (each is a flag of the same name, `_` written `-`)."""

    records: str = "runs/loop/crowd.npz"
    """Comma-separated records files of python -m eval.record --crowd N (their union)."""
    model: str = str(detection.DEFAULT_NOISE_MODEL)
    """The noise-model file whose one-person tables the crowd table extends (kept as they are)."""
    out: str = str(detection.DEFAULT_NOISE_MODEL)
    """The noise-model file to write (the model's fields with the crowd section); its card goes beside it as NAME_crowd.md."""
    replicates: int = 20
    """The model's runs over the held-out records in the validation."""
    seed: int = 0
    """Seeds the validation's draws."""
    overwrite: bool = False
    """Replace OUT if it exists (the shipped file by default); without it an existing OUT is refused."""

    def __post_init__(self):
        flags.require("records", self.records, bool(self.record_paths), "one or more records files, comma-separated")
        for path in self.record_paths:
            flags.require("records", self.records, pathlib.Path(path).is_file(), f"existing files (no {path})")
        flags.require("model", self.model, pathlib.Path(self.model).is_file(), "an existing noise-model file")
        flags.integer("replicates", self.replicates, 1)
        flags.integer("seed", self.seed, 0)
        flags.output_file("out", self.out, (".json",), self.overwrite)

    @property
    def record_paths(self) -> list[str]:
        return [p for p in self.records.split(",") if p]


def card(fields: dict, report: dict, config: CrowdFitConfig, commands: list[str], counts: dict, seconds: float,
         command: str) -> str:
    """The crowd table's card (markdown)."""
    lines = [f"# {pathlib.Path(config.out).name}: the crowd table", "",
             "The part of the noise model that samples people among others (`jaxnav.detection.CROWD_AXES`; "
             "docs/noise_model.md, Crowds). Made by this project's own command on its 2-core CPU:", "", "```bash",
             *commands, command, "```", "",
             f"- One-person tables: those of `{_shown(config.model)}`, unchanged.",
             f"- Data: {counts['fitted']} sequences fitted, {counts['held']} held out (by episode), "
             f"{counts['people']} people per step, {counts['visible']} fitted person-steps in view "
             f"({seconds:.0f} s to fit and validate).",
             f"- Bins: covered {fields['axes']['covered']}, apart {fields['axes']['apart']} box widths (inner edges; "
             f"apart is inf with nobody else in view, past {NOBODY:g}); the bin of a person alone (the first covered "
             "bin, the last apart bin) keeps factor 1 and no merges.", "",
             "The followed person's factor and everyone's merge share, by crowd bin:", "",
             "| covered | apart | person-steps | detect factor | merge |", "|---|---|---|---|---|"]
    shape = (len(fields["axes"]["covered"]) + 1, len(fields["axes"]["apart"]) + 1)
    for i in range(shape[0]):
        for j in range(shape[1]):
            lines.append(f"| {_range(fields['axes']['covered'], i)} | {_range(fields['axes']['apart'], j)} | "
                         f"{fields['samples_per_bin'][i][j]} | {fields['detect'][i][j]:.3f} | {fields['merge'][i][j]:.3f} |")
    lines += ["", "The others' chain, P(a box | one before) and P(a box | none before), given the followed "
              "person's box the same step, where at least 30 steps fitted it:", "",
              "| followed | range m | covered | apart | steps | stay | recover |", "|---|---|---|---|---|---|---|"]
    edges = fields["others_range_m"]
    for g, blocks in enumerate(fields["others_samples"]):
        for r, block in enumerate(blocks):
            for i in range(shape[0]):
                for j in range(shape[1]):
                    if block[i][j] >= 30:
                        lines.append(f"| {'a box' if g else 'no box'} | {_range(edges, r)} | "
                                     f"{_range(fields['axes']['covered'], i)} | {_range(fields['axes']['apart'], j)} | "
                                     f"{block[i][j]} | {fields['others_stay'][g][r][i][j]:.3f} | "
                                     f"{fields['others_recover'][g][r][i][j]:.3f} |")
    lines += ["", "## Validation on the held-out sequences", "", "```text", *report_lines(report), "```", ""]
    return "\n".join(lines)


def _shown(path: str) -> str:
    """`path` relative to the working directory where it lies below it."""
    try:
        return str(pathlib.Path(path).resolve().relative_to(pathlib.Path.cwd()))
    except ValueError:
        return path


def _range(edges, i) -> str:
    lo = "0" if i == 0 else f"{edges[i - 1]:g}"
    hi = "inf" if i == len(edges) else f"{edges[i]:g}"
    return f"{lo}-{hi}"


def _others_rate(rows: list[dict], key: str = "model_rate") -> float:
    """The chance of a box on another visible person, over the crowd bins."""
    mine = [r for r in rows if r["role"] == "others"]
    return sum(r[key] * r["visible"] for r in mine) / max(sum(r["visible"] for r in mine), 1)


def report_lines(report: dict) -> list[str]:
    d, m, ci = report["detector"], report["model"], report["share_ci"]
    lines = [f"association replayed on the detector's boxes gives the loop's: {report['loop_agrees']:.1%} of steps",
             f"{report['steps']} held-out steps; the robot's box (detector [95% interval], model over "
             f"{report['replicates']} replicates):"]
    for name in ("right", "wrong", "none"):
        lines.append(f"  on {'the right person' if name == 'right' else 'someone else' if name == 'wrong' else 'no one'}:"
                     f" {d[name]:.1%} [{ci[name][0]:.1%}, {ci[name][1]:.1%}]  model {m[name]:.1%}")
    lines.append(f"  runs on someone else: {d['runs_per_1000_steps']:.1f} per 1000 steps, mean {d['mean_run_steps']:.2f} "
                 f"[{report['mean_run_ci'][0]:.2f}, {report['mean_run_ci'][1]:.2f}] steps, longest {d['longest_run_steps']};"
                 f"  model {m['runs_per_1000_steps']:.1f}, mean {m['mean_run_steps']:.2f}, longest {m['longest_run_steps']}")
    if "without_crowd_table" in report:
        w, o = report["without_crowd_table"], report["others_rate"]
        lines.append(f"  without the crowd table (the one-person tables for everyone): right {w['right']:.1%}, "
                     f"wrong {w['wrong']:.1%}, none {w['none']:.1%}, {w['runs_per_1000_steps']:.1f} runs per 1000 "
                     f"steps of mean {w['mean_run_steps']:.2f}")
        lines.append(f"  a box on another visible person: detector {o['detector']:.1%}, model {o['model']:.1%}, "
                     f"without the crowd table {w['others_rate']:.1%}")
    lines.append("per crowd bin (covered, apart): person-steps, chance of a box detector [95%] model, "
                 "merge share detector [95%] model (its table)")
    for row in report["bins"]:
        lines.append(f"  {row['role']:<8} {tuple(row['index'])}: {row['visible']:6d}  {row['detector_rate']:.3f} "
                     f"[{row['rate_ci'][0]:.3f}, {row['rate_ci'][1]:.3f}] {row['model_rate']:.3f}   "
                     f"{row['detector_merge']:.3f} [{row['merge_ci'][0]:.3f}, {row['merge_ci'][1]:.3f}] "
                     f"{row['model_merge']:.3f}")
    return lines


def run(config: CrowdFitConfig, command: str = "python -m jaxnav.noise.crowd_fit", log=print) -> dict:
    """The whole of `python -m jaxnav.noise.crowd_fit`; returns the validation report."""
    t0 = time.perf_counter()
    records, held, commands = load(config.record_paths)
    if held.all() or not held.any():
        raise detection.NoiseModelError(
            f"records: expected sequences both to fit and to hold out (the held-out episodes validate), got "
            f"{held.size} sequences, {int(held.sum())} held out in {config.records}; record more episodes "
            f"(python -m eval.record --episodes N)")
    base = detection.load_noise_model(config.model)
    base_fields = json.loads(pathlib.Path(config.model).read_text())
    base_fields.pop("crowd", None)  # a crowd table already there is fitted again
    fitted = select(records, ~held)
    fields = fit(fitted, base, base_fields)
    model = detection.noise_model_from({**base_fields, "crowd": fields, "latency_s": 0.0}, config.model)
    params = make_env("paper").params
    held_out = select(records, held)
    report = validate(model, fields, params, held_out, jax.random.key(config.seed),
                      replicates=config.replicates, seed=config.seed)
    plain = detection.noise_model_from({**base_fields, "latency_s": 0.0}, config.model)
    before = validate(plain, fields, params, held_out, jax.random.key(config.seed), replicates=config.replicates,
                      seed=config.seed)  # the one-person tables alone, as the env sampled a crowd before
    report["without_crowd_table"] = {**before["model"], "others_rate": _others_rate(before["bins"])}
    report["others_rate"] = {"detector": _others_rate(report["bins"], "detector_rate"),
                             "model": _others_rate(report["bins"])}
    seconds = time.perf_counter() - t0
    counts = {"fitted": int((~held).sum()), "held": int(held.sum()), "people": records.visible.shape[-1],
              "visible": int(fitted.visible.sum())}
    for line in report_lines(report):
        log(line)
    out = pathlib.Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    whole = {**base_fields, "crowd": fields}
    detection.noise_model_from(whole, out)  # what is written loads
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(whole, indent=1) + "\n")
    tmp.replace(out)
    card_path = out.with_name(f"{out.stem}_crowd.md")
    card_path.write_text(card(fields, report, config, commands, counts, seconds, command))
    log(f"wrote {out} and {card_path}")
    return report


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    config = flags.parse(CrowdFitConfig, argv, "python -m jaxnav.noise.crowd_fit", __doc__.splitlines()[0])
    try:
        run(config, " ".join(["python -m jaxnav.noise.crowd_fit", *argv]))
    except detection.NoiseModelError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
