"""Fitting and validating the detection-noise model (`jaxnav.detection.TableDetector`).

`fit(records)` turns per-step records of a detector run on sequences of frames (`Records`) into
the model's tables; `validate(model, records)` samples the model in jit on the same conditions
and compares it with the detector, with bootstrap intervals over sequences (`jaxnav.stats`).
`read_records(path)` reads a records file (`detector.distill`'s or `eval.record`'s). None of it
needs torch: a records file is refitted without the `detector` extra.

How each table is estimated, per bin of the current step's conditions (`jaxnav.detection.AXES`):
- `p_stay`, `p_recover`: transitions into steps with the person visible, split by whether a box
  was reported the step before (as the env's model conditions them);
- `bias_px`, `scale_px`: median and 1.4826 x MAD of the box-centre error of on-target boxes (the
  best box overlaps the person's label with IoU >= `WRONG_IOU`); then a two-Gaussian mixture
  (EM, both centred) on all bins' standardised errors gives the core's and the heavy tail's
  spreads (`wide`: their ratio), each bin's share of the tail (`p_wide`: the mean of its errors'
  tail responsibilities), and `rho`, the lag-1 correlation of consecutive core errors;
- `p_wrong`: the fraction of detections whose best box misses the person;
- false positives: a two-state chain into steps with nobody visible (conditioned, like the
  detections, on whether a box was reported the step before), at columns given by the quantiles
  of those boxes' centres.
A bin with few samples borrows from its neighbours (the bins one step away along one axis): its
estimate is (its own sum + k x the neighbours' pooled estimate) / (its count + k), with k =
`PSEUDO_COUNT` pseudo-samples; bins with no populated neighbour borrow from all bins pooled.
"""

from __future__ import annotations

import itertools
import json
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import detection, flags, stats
from jaxnav.camera import Target

EDGES = {  # inner bin edges per axis of jaxnav.detection.AXES
    "range_m": (1.5, 2.5, 3.5),
    "offset": (0.4, 0.8),
    "image_speed_pxps": (30.0, 100.0),
    "walk_speed_mps": (0.15,),
    "behind_m": (3.0,),  # a wall or obstacle within 3 m behind the person: fewer and wilder boxes in the loop
}
PSEUDO_COUNT = 20.0
WRONG_IOU = 0.1  # the best box overlaps the person's label less than this: a box on something else
QUANTILES = 17  # of the false positives' columns


class Records(NamedTuple):
    """A detector's run on S sequences of T control steps each; arrays are (S, T) unless noted."""

    visible: np.ndarray  # bool: the person is labelled (at least half the body's width in view)
    x_true: np.ndarray  # px, the env's box centre column (jaxnav.camera.project_body)
    offset: np.ndarray  # |x_true - cx| / cx
    range_m: np.ndarray  # m
    image_speed: np.ndarray  # px/s, signed
    walk_speed: np.ndarray  # m/s
    behind: np.ndarray  # m from the person to the background behind them (jaxnav.camera.behind)
    detected: np.ndarray  # bool: any box with score >= the threshold
    x_top: np.ndarray  # px, the best box's centre column (nan: none)
    iou_top: np.ndarray  # the best box's IoU with the person's label (0 where none)


def union(parts: list[Records]) -> Records:
    """Records of several runs as one (their sequences concatenated; the same length each)."""
    steps = {p.visible.shape[1] for p in parts}
    if len(steps) > 1:
        raise detection.NoiseModelError(f"records: sequences of different lengths {sorted(steps)}; "
                                        "record them with the same --steps / --chunk")
    return Records(*(np.concatenate(x) for x in zip(*parts)))


def conditions(records: Records) -> tuple[np.ndarray, ...]:
    return records.range_m, records.offset, np.abs(records.image_speed), records.walk_speed, records.behind


def bin_index(edges: dict, values) -> np.ndarray:
    """Flat bin indices (C order over the axes), as `TableDetector.bin_of` computes them."""
    index = np.zeros(np.shape(values[0]), np.int64)
    for value, inner in zip(values, edges.values()):
        index = index * (len(inner) + 1) + np.sum(np.asarray(value)[..., None] >= np.asarray(inner), -1)
    return index


def _shape(edges: dict) -> tuple[int, ...]:
    return tuple(len(e) + 1 for e in edges.values())


def _neighbours(shape: tuple[int, ...]) -> list[list[int]]:
    flat = []
    for idx in itertools.product(*(range(n) for n in shape)):
        near = []
        for axis in range(len(shape)):
            for step in (-1, 1):
                j = list(idx)
                j[axis] += step
                if 0 <= j[axis] < shape[axis]:
                    near.append(int(np.ravel_multi_index(j, shape)))
        flat.append(near)
    return flat


def _shrunk(sums: np.ndarray, counts: np.ndarray, shape, k: float = PSEUDO_COUNT) -> np.ndarray:
    """(sum_b + k prior_b) / (n_b + k) with prior_b the neighbours' pooled sum / count."""
    pooled = sums.sum() / max(counts.sum(), 1e-9)
    out = np.empty(len(sums))
    for b, near in enumerate(_neighbours(shape)):
        n = counts[near].sum()
        prior = sums[near].sum() / n if n > 0 else pooled
        out[b] = (sums[b] + k * prior) / (counts[b] + k)
    return out


def _shrunk_robust(values: list[np.ndarray], shape, k: float = PSEUDO_COUNT) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin median and 1.4826 MAD, each shrunk toward the neighbours' pooled figure."""
    def robust(v):
        med = np.median(v)
        return med, 1.4826 * np.median(np.abs(v - med))

    every = np.concatenate(values) if any(len(v) for v in values) else np.zeros(1)
    pooled = robust(every)
    loc, scale = np.empty(len(values)), np.empty(len(values))
    for b, near in enumerate(_neighbours(shape)):
        around = np.concatenate([values[j] for j in near])
        prior = robust(around) if len(around) >= 5 else pooled
        own = robust(values[b]) if len(values[b]) else prior
        n = len(values[b])
        loc[b] = (n * own[0] + k * prior[0]) / (n + k)
        scale[b] = (n * own[1] + k * prior[1]) / (n + k)
    return loc, np.maximum(scale, 0.1)


def _responsibilities(r, p, s1, s2):
    """Densities' shares: (core, tail) responsibilities of each r under the two-Gaussian mixture."""
    a = (1 - p) * np.exp(-0.5 * (r / s1) ** 2) / s1
    b = p * np.exp(-0.5 * (r / s2) ** 2) / s2
    w = b / np.maximum(a + b, 1e-300)
    return 1 - w, w


def _mixture(r: np.ndarray, steps: int = 300) -> tuple[float, float, float]:
    """EM for r ~ (1 - p) N(0, s1^2) + p N(0, s2^2); returns (p, s1, s2) with s1 <= s2."""
    p, s1, s2 = 0.1, 1.0, 5.0
    for _ in range(steps):
        _, w = _responsibilities(r, p, s1, s2)
        p = float(np.clip(w.mean(), 1e-4, 0.5))
        s1 = float(np.sqrt(((1 - w) * r * r).sum() / max((1 - w).sum(), 1e-9)))
        s2 = float(np.sqrt((w * r * r).sum() / max(w.sum(), 1e-9)))
        s2 = max(s2, 1.5 * s1)
    return p, s1, s2


def on_target(records: Records) -> np.ndarray:
    return records.visible & records.detected & (records.iou_top >= WRONG_IOU)


def fit(records: Records, edges: dict = EDGES, latency_s: float = 0.0, width: float = 346.0) -> dict:
    """The model's fields (JSON-ready, `jaxnav.detection.load_noise_model`'s format) from `records`."""
    shape = _shape(edges)
    nb = int(np.prod(shape))
    b = bin_index(edges, conditions(records))
    vis, det = records.visible, records.detected

    into_visible = vis[:, 1:]
    prev_det, now_det, now_bin = det[:, :-1], det[:, 1:], b[:, 1:]

    def counts(mask, success):
        n = np.bincount(now_bin[mask], minlength=nb).astype(float)
        s = np.bincount(now_bin[mask], weights=success[mask].astype(float), minlength=nb)
        return s, n

    p_stay = _shrunk(*counts(into_visible & prev_det, now_det), shape)
    p_recover = _shrunk(*counts(into_visible & ~prev_det, now_det), shape)

    hits = vis & det
    wrong = hits & (records.iou_top < WRONG_IOU)
    p_wrong = _shrunk(np.bincount(b[hits], weights=wrong[hits].astype(float), minlength=nb),
                      np.bincount(b[hits], minlength=nb).astype(float), shape)

    good = on_target(records)
    error = np.where(good, records.x_top - records.x_true, 0.0)
    bias, scale = _shrunk_robust([error[good & (b == i)] for i in range(nb)], shape)
    r = np.where(good, (error - bias[b]) / scale[b], 0.0)
    p_all, s1, s2 = _mixture(r[good]) if good.sum() >= 10 else (0.0, 1.0, 1.5)
    _, tail = _responsibilities(r, p_all, s1, s2)  # one E-step per bin from the pooled fit
    p_wide = _shrunk(np.bincount(b[good], weights=tail[good], minlength=nb),
                     np.bincount(b[good], minlength=nb).astype(float), shape)
    scale = scale * s1
    r = r / s1
    pair = good[:, 1:] & good[:, :-1] & (np.abs(r[:, 1:]) < 3) & (np.abs(r[:, :-1]) < 3)
    x0, x1 = r[:, :-1][pair], r[:, 1:][pair]
    rho = float(np.clip((x0 * x1).sum() / np.sqrt(max((x0 * x0).sum() * (x1 * x1).sum(), 1e-12)), 0.0, 0.99)) \
        if pair.sum() >= 10 else 0.0

    empty = ~vis[:, 1:]
    fp_prev, fp_now = det[:, :-1][empty], det[:, 1:][empty]
    fp_stay = float((fp_now & fp_prev).sum() + 1) / float(fp_prev.sum() + 2)  # Laplace: never 0 or 1
    fp_start = float((fp_now & ~fp_prev).sum() + 1) / float((~fp_prev).sum() + 2)
    columns = records.x_top[(~vis & det) | wrong]
    fp_columns = np.quantile(columns, np.linspace(0, 1, QUANTILES)) if len(columns) >= 2 else \
        np.linspace(0.0, width, QUANTILES)

    def table(x):
        return np.round(np.asarray(x).reshape(shape), 5).tolist()

    return {
        "format": detection.FORMAT, "version": detection.VERSION,
        "axes": {name: list(edges[name]) for name in detection.AXES},
        "p_stay": table(p_stay), "p_recover": table(p_recover), "bias_px": table(bias),
        "scale_px": table(scale), "p_wrong": table(p_wrong), "p_wide": table(p_wide),
        "rho": round(rho, 4), "wide": round(s2 / s1, 3),
        "fp_start": round(fp_start, 5), "fp_stay": round(fp_stay, 5),
        "fp_columns": np.round(fp_columns, 2).tolist(), "latency_s": round(float(latency_s), 4),
        "samples_per_bin": table(np.bincount(b[vis], minlength=nb)),
    }


def sample_model(model: detection.TableDetector, records: Records, key: jax.Array, replicates: int = 20,
                 start_detected: np.ndarray | None = None):
    """The model run on the records' conditions: (R, S, T) detected, x_box, on_target (jit). Each
    sequence's chain starts in `start_detected` (S,) (default: the model's `initial()`)."""
    zeros = jnp.zeros(records.visible.shape, jnp.float32)
    targets = Target(visible=jnp.asarray(records.visible), x_box=jnp.asarray(records.x_true, jnp.float32),
                     offset=jnp.asarray(records.offset, jnp.float32), box=jnp.zeros((*zeros.shape, 4)),
                     depth=zeros, range=jnp.asarray(records.range_m, jnp.float32), bearing=zeros,
                     image_speed=jnp.asarray(records.image_speed, jnp.float32),
                     walk_speed=jnp.asarray(records.walk_speed, jnp.float32), row=zeros,
                     behind=jnp.asarray(records.behind, jnp.float32), covered=zeros, apart=jnp.full(zeros.shape, jnp.inf),
                     neighbour_x=jnp.asarray(records.x_true, jnp.float32))  # alone

    start = np.ones(records.visible.shape[0], bool) if start_detected is None else start_detected

    def sequence(target_seq, first, key):
        def one(state, xs):
            target, k = xs
            u = jax.random.uniform(k, (model.num_uniforms,), minval=1e-7, maxval=1 - 1e-7)
            det, state = model.sample(u, target, state)
            return state, det

        keys = jax.random.split(key, target_seq.visible.shape[0])
        return jax.lax.scan(one, model.initial()._replace(detected=first), (target_seq, keys))[1]

    run = jax.jit(jax.vmap(jax.vmap(sequence), in_axes=(None, None, 0)))
    keys = jax.vmap(lambda k: jax.random.split(k, records.visible.shape[0]))(jax.random.split(key, replicates))
    out = run(targets, jnp.asarray(start), keys)
    return np.asarray(out.detected), np.asarray(out.x_box), np.asarray(out.on_target)


def runs_of(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive True along the last axis of `mask` (..., T), row by row."""
    rows = np.asarray(mask, bool).reshape(-1, np.shape(mask)[-1])
    edges = np.diff(np.pad(rows, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    return (np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).astype(np.int64)


def miss_runs(visible: np.ndarray, detected: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive misses while the person is visible, over (..., T) arrays."""
    return runs_of(np.asarray(visible, bool) & ~np.asarray(detected, bool))


def validate(fields: dict, records: Records, key: jax.Array, min_samples: int = 30, replicates: int = 20,
             seed: int = 0) -> dict:
    """Per bin: the detector's detection rate, error mean and error spread (with bootstrap 95%
    intervals over sequences) beside the model's sampled in jit (latency 0: open loop, the
    records' windows end at the step), for bins with at least `min_samples` visible steps; miss
    run lengths; false positives per frame with nobody visible. The model is conditional on the
    step before, as the fit is: each of its chains starts where the detector's first step is
    (detected or not), and both are compared from the second step on."""
    model = detection.noise_model_from({**fields, "latency_s": 0.0})
    edges = fields["axes"]
    nb = int(np.prod(_shape(edges)))
    m_det, m_x, m_on = sample_model(model, records, key, replicates, records.detected[:, 0])
    records = Records(*(np.asarray(a)[:, 1:] for a in records))
    m_det, m_x, m_on = m_det[..., 1:], m_x[..., 1:], m_on[..., 1:]
    b = bin_index(edges, conditions(records))
    rng = np.random.default_rng(seed)
    vis, good = records.visible, on_target(records)
    err = np.where(good, records.x_top - records.x_true, 0.0)
    m_err = np.where(m_on, m_x - records.x_true[None], 0.0)

    def per_seq(mask, value):
        out = np.zeros((mask.shape[0], nb))
        for s in range(mask.shape[0]):
            np.add.at(out[s], b[s][mask[s]], value[s][mask[s]])
        return out

    det_num, det_den = per_seq(vis, records.detected.astype(float)), per_seq(vis, np.ones(vis.shape))
    e_num, e_den = per_seq(good, err), per_seq(good, np.ones(vis.shape))
    e2_num = per_seq(good, err * err)
    with np.errstate(invalid="ignore", divide="ignore"):
        weights = stats.resample_weights(rng, vis.shape[0], 400)  # (draws, S): sequences resampled
        d_num, d_den, r_num, r_den, r2 = (weights @ x for x in (det_num, det_den, e_num, e_den, e2_num))
        rate_ci = stats.interval(d_num / d_den)
        boot_mean = r_num / r_den
        mean_ci = stats.interval(boot_mean)
        std_ci = stats.interval(np.sqrt(np.maximum(r2 / r_den - boot_mean**2, 0.0)))
    rows = []
    for i in range(nb):
        n_vis = int(det_den[:, i].sum())
        if n_vis < min_samples:
            continue
        in_bin = (b == i)[None] & vis[None]
        model_rate = float(m_det[np.broadcast_to(in_bin, m_det.shape)].mean())
        rate = float(det_num[:, i].sum() / n_vis)
        row = {"bin": i, "index": list(np.unravel_index(i, _shape(edges))), "visible_steps": n_vis,
               "detector_rate": rate, "rate_ci": rate_ci[:, i].tolist(), "model_rate": model_rate,
               "rate_inside": bool(rate_ci[0, i] - 1e-9 <= model_rate <= rate_ci[1, i] + 1e-9)}
        n_good = int(e_den[:, i].sum())
        m_good = np.broadcast_to((b == i)[None], m_on.shape) & m_on
        if n_good >= min_samples and m_good.sum() >= min_samples:
            mean = float(e_num[:, i].sum() / n_good)
            std = float(np.sqrt(max(e2_num[:, i].sum() / n_good - mean**2, 0.0)))
            m_mean, m_std = float(m_err[m_good].mean()), float(m_err[m_good].std())
            row.update({"on_target": n_good, "detector_error_mean": mean, "error_mean_ci": mean_ci[:, i].tolist(),
                        "model_error_mean": m_mean, "detector_error_std": std, "error_std_ci": std_ci[:, i].tolist(),
                        "model_error_std": m_std,
                        "mean_inside": bool(mean_ci[0, i] <= m_mean <= mean_ci[1, i]),
                        "std_inside": bool(std_ci[0, i] <= m_std <= std_ci[1, i])})
        rows.append(row)
    nobody = ~vis
    fp_detector = float(records.detected[nobody].mean()) if nobody.any() else 0.0
    fp_model = float(m_det[np.broadcast_to(nobody[None], m_det.shape)].mean()) if nobody.any() else 0.0
    return {"bins": rows, "runs_detector": miss_runs(vis, records.detected).tolist(),
            "runs_model": miss_runs(np.broadcast_to(vis[None], m_det.shape), m_det).tolist(),
            "fp_per_empty_frame": {"detector": fp_detector, "model": fp_model, "frames": int(nobody.sum())},
            "replicates": replicates}


def read_records(path: pathlib.Path) -> tuple[Records, np.ndarray, dict, str]:
    """A records file (this command's or `python -m eval.record`'s): the records, which sequences
    are held out, its timing or run figures, and the command that made it.

    Raises:
      NoiseModelError: a file that is not such records, named with what is wrong.
    """
    why = flags.not_npz(path)
    if why:
        raise detection.NoiseModelError(f"{path}: not a readable records file ({why})")
    try:
        with np.load(path, allow_pickle=False) as stored:
            saved = dict(stored)
    except (OSError, ValueError, EOFError) as e:
        raise detection.NoiseModelError(f"{path}: not a readable records file ({e})") from None
    missing = [k for k in (*Records._fields, "held_out", "timing", "command") if k not in saved]
    if missing == ["behind"]:
        raise detection.NoiseModelError(f"{path}: records without the behind condition (made before it existed); "
                                        "record them again")
    if missing:
        raise detection.NoiseModelError(f"{path}: not a records file (no {', '.join(missing)})")
    try:
        info = json.loads(str(saved["timing"]))
    except ValueError as e:
        raise detection.NoiseModelError(f"{path}: not a readable records file ({e})") from None
    records = Records(*(saved[name] for name in Records._fields))
    held, command = saved["held_out"], str(saved["command"])
    shape = records.visible.shape
    if len(shape) != 2 or any(np.shape(a) != shape for a in records) or held.shape != shape[:1]:
        raise detection.NoiseModelError(f"{path}: records of mismatched shapes (expected (S, T) arrays and (S,) held_out)")
    for name in FINITE:
        values = np.asarray(getattr(records, name), np.float64)
        bad = np.isnan(values) if name == "behind" else ~np.isfinite(values)  # behind: inf where nothing is
        if bad.any():
            s, t = np.argwhere(bad)[0]
            raise detection.NoiseModelError(f"{path}: {name}: expected finite numbers, got {values[s, t]} at "
                                            f"sequence {s}, step {t} ({int(bad.sum())} such)")
    return records, held.astype(bool), info, command


FINITE = ("x_true", "offset", "range_m", "image_speed", "walk_speed", "behind")  # the conditions: no NaN


def check_enough(records: Records, held_out: int, where: str) -> None:
    """NoiseModelError unless `records` (the sequences to fit) can be fitted and `held_out`
    sequences validate them: at least one of each, and in the fitted ones at least one step with
    the person in view after another step (what the chains are counted on). A bin needs no
    samples of its own: it borrows PSEUDO_COUNT from its neighbours or from all bins pooled, but
    the pool must hold something."""
    sequences = records.visible.shape[0]
    transitions = int(records.visible[:, 1:].sum()) if sequences else 0
    if sequences == 0 or held_out == 0 or transitions == 0:
        raise detection.NoiseModelError(
            f"records: too few to fit in {where}: {sequences} sequences to fit, {held_out} held out, {transitions} "
            f"steps in view after another step; expected at least one sequence of each (one in five is held out) and "
            f"one such step (every bin borrows from all bins pooled where it and its neighbours have none); record "
            f"more sequences")


def subset(records: Records, rows: np.ndarray) -> Records:
    return Records(*(np.asarray(a)[rows] for a in records))
