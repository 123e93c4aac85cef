"""The YOLOv5s distilled into the training env's noise model: `python -m detector.distill`.

Sequences of `--steps` control steps (10 Hz) are drawn as the detector's data set draws its clips
(`detector.dataset.draw_clip`: scene, person, distance 0.8-6 m, bearings past the image's edges,
walking 0-1.5 m/s or standing, robot still, driving or turning), from seeds that the data set
never uses, with one DVS preset (`--preset`). At each step the SAE of the 10 ms window ending at
that instant goes through the shipped detector; the pixels power on `dataset.WARMUP` windows
before it (what the SAE of one window needs; the data set's frames were made the same way). Each
step records the conditions the env knows (`jaxnav.camera.Target`), whether the person is
labelled, and the detector's best box. One sequence in five (by seed) is held out.
`jaxnav.noise.fit` fits the tables on the rest and validates them on the held-out ones; the
file (`--out`, by default the one the env loads), its card (`README.md` beside it) and the plot
(`--plot`) are written. The model's latency is a stated parameter (`--latency-ms`, by default the
shipped model's 22.9 ms, the detector's batch-1 median measured when it was distilled), never the
wall time of a call in this process: a busy machine must not change the model. That time is
still measured and written in the card.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from detector import RUNTIMES, WeightsError, dataset, metrics
from jaxnav import camera, detection, flags, lidar
from jaxnav.detection import GaussianDetector
from jaxnav.env import make_env
from jaxnav.eventcam import dvs
from jaxnav.noise import fit as noise_fit

SEED_BASE = 10**9  # sequence seeds start here: the data set's clip seeds are below 10**8
WEIGHTS = pathlib.Path(__file__).parent / "weights" / "yolov5s_sae.pt"
SHIPPED_PLOT = pathlib.Path(__file__).parents[1] / "docs" / "noise_model.png"  # the shipped model's validation plot


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Settings of `python -m detector.distill` (each is a flag of the same name, `_` written `-`)."""

    sequences: int = 600
    """Sequences to render (one in five held out for validation)."""
    steps: int = 20
    """Control steps per sequence (10 Hz)."""
    preset: str = "clean"
    """DVS pixel preset (jaxnav.eventcam.dvs.PRESETS: clean, noisy) the sequences are rendered with."""
    weights: str = str(WEIGHTS)
    """Detector weights."""
    image_size: int = 256
    """Detector input's longest side [px] (the shipped weights were trained at 256)."""
    score: float = 0.25
    """Score threshold of a detection."""
    out: str = str(detection.DEFAULT_NOISE_MODEL)
    """Noise-model file to write (its card goes beside it as README.md)."""
    plot: str = ""
    """Validation plot; '' beside OUT as NAME.png (docs/noise_model.png for the shipped model)."""
    seed: int = 0
    """Seeds the sequences and the model's validation draws."""
    threads: int = 2
    """The detector runtime's CPU threads (JAX renders, then the detector runs: they take turns)."""
    runtime: str = "onnxruntime"
    """The detector's runtime: onnxruntime or torch (the same boxes; onnxruntime the faster)."""
    records: str = "runs/distill/records.npz"
    """Where the detector's per-step records are saved (read back with --refit); with --refit a
    comma-separated list fits their union (e.g. these open-loop records and python -m eval.record's
    closed-loop ones)."""
    refit: bool = False
    """Fit and validate the records saved in RECORDS again instead of rendering."""
    latency_ms: float = 22.9
    """The detector's latency [ms] the model delays its boxes by (the shipped model's, the batch-1 median measured when it was distilled)."""
    conditions: str = "range_m,offset,image_speed_pxps,walk_speed_mps"
    """Comma-separated conditions to bin (jaxnav.detection.AXES, edges in jaxnav.noise.fit.EDGES); the others get one bin. Add behind_m for the background's distance (docs/noise_model.md measures both)."""
    overwrite: bool = False
    """Replace the noise-model file OUT if it exists (the shipped one by default); without it an existing OUT is refused."""

    def __post_init__(self):
        flags.choices("conditions", self.conditions, detection.AXES)
        for name in ("sequences", "steps", "image_size", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if self.sequences < 5:
            raise ValueError(f"sequences: expected at least 5 (one in five is held out), got {self.sequences}")
        if self.steps < 2:
            raise ValueError(f"steps: expected at least 2 (transitions need two), got {self.steps}")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"runtime: expected one of {', '.join(RUNTIMES)}, got {self.runtime!r}")
        if self.preset not in dvs.PRESETS:
            raise ValueError(f"preset: expected one of {', '.join(sorted(dvs.PRESETS))}, got {self.preset!r}")
        if isinstance(self.latency_ms, bool) or not isinstance(self.latency_ms, (int, float)) \
                or not 0 <= self.latency_ms < 1000:
            raise ValueError(f"latency_ms: expected a number in [0, 1000) ms, got {self.latency_ms!r}")
        if not 0 < self.score < 1:
            raise ValueError(f"score: expected a number in (0, 1), got {self.score!r}")
        if not pathlib.Path(self.weights).is_file():
            raise ValueError(f"weights: no such file {self.weights}")
        paths = self.record_paths
        if self.refit:
            for path in paths:
                if not path.is_file():
                    raise ValueError(f"records: no such file {path} to refit (run without --refit first)")
        elif len(paths) != 1:
            raise ValueError(f"records: expected one file to render into (a list only with --refit), got {self.records!r}")
        flags.output_file("out", self.out, (".json",), self.overwrite)
        card = pathlib.Path(self.out).parent / "README.md"
        flags.require("out", self.out, self.overwrite or not card.exists() or pathlib.Path(self.out).exists(),
                      f"a directory without a README.md (the card written beside OUT would replace {card}; "
                      f"pass --overwrite to replace it)")
        flags.output_file("plot", self.plot_path, (".png",), self.overwrite)
        if not self.refit:
            flags.output_file("records", self.records, (".npz",))

    @property
    def plot_path(self) -> str:
        """`plot`, or where '' puts it."""
        if self.plot:
            return self.plot
        if pathlib.Path(self.out).resolve() == pathlib.Path(detection.DEFAULT_NOISE_MODEL).resolve():
            return str(SHIPPED_PLOT)
        return str(pathlib.Path(self.out).with_suffix(".png"))

    @property
    def record_paths(self) -> list[pathlib.Path]:
        return [pathlib.Path(p) for p in flags.items(self.records)]

    @property
    def edges(self) -> dict:
        """Inner bin edges per axis: noise_fit.EDGES for the binned conditions, none for the others."""
        binned = flags.items(self.conditions)
        return {name: noise_fit.EDGES[name] if name in binned else () for name in detection.AXES}


def held_out(seed: int) -> bool:
    return seed % 5 == 0


def make_sequence_renderer(params, steps: int, preset: str):
    """A jitted function of a clip's arrays -> per step (T, ...): the SAE (2, H, W) of the window
    ending at the step, the renderer's box (4,), the body's unclipped width [px] and the env's
    conditions (x_true, offset, range, image speed, walk speed, behind) at that instant."""
    clip = dataset.make_clip_renderer(params, 1, {preset: dvs.PRESETS[preset]}, jit=False)[preset]
    lead = (dataset.WARMUP + 1) * dataset.WINDOW_US * 1e-6  # s from power-on to the window's end
    ends = jnp.asarray(params.robot.dt * np.arange(1, steps + 1), jnp.float32)
    scene_at = dataset.line_scene(params)

    def run(segments, circles, view, look, pose0, vel, xy0, heading, speed, key):
        keys = jax.random.split(key, steps)
        images, boxes, body, _ = jax.vmap(
            lambda k, t0: clip(segments, circles, view, look, pose0, vel, xy0, heading, speed, k, t0))(keys, ends - lead)
        pose, person = jax.vmap(lambda t: scene_at(dataset.Line(pose0, vel, xy0, heading, speed, 0.0), t))(ends)
        c, s = jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])
        dx, dy = person.xy[:, 0] - pose[:, 0], person.xy[:, 1] - pose[:, 1]
        x, y = c * dx + s * dy, c * dy - s * dx
        direction = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        ped_vel = speed * jnp.stack([c * direction[0] + s * direction[1], c * direction[1] - s * direction[0]], 1)
        box, _ = jax.vmap(lambda a, b: camera.project_body(params, a, b))(x, y)
        x_true = 0.5 * (box[:, 0] + box[:, 2])
        speed_px = jax.vmap(lambda a, b, pv: camera.image_speed(params, a, b, vel, pv))(x, y, ped_vel)
        behind = jax.vmap(lambda p, xy: camera.behind(params, lidar.to_local(segments, circles, p, xy,
                                                                             params.person.ped_radius)))(pose, person.xy)
        cx = params.camera.davis.cx
        return (images[:, 0], boxes[:, 0], body[:, 0], x_true, jnp.abs(x_true - cx) / cx,
                jnp.sqrt(x * x + y * y), speed_px, jnp.full(steps, speed), behind)

    return jax.jit(run)


def sample(config: DistillConfig, log=print) -> tuple[noise_fit.Records, np.ndarray, dict, dict]:
    """Renders the sequences and runs the detector: the records, which sequences are held out,
    timing figures and what else each step had (the robot's turn rate, (S, T))."""
    from detector import yolo  # the one step that runs torch: --refit does not
    from detector.detector import Detector

    params = make_env("paper", detector=GaussianDetector()).params  # the camera's geometry; no noise model
    render = make_sequence_renderer(params, config.steps, config.preset)
    model = yolo.load_weights(config.weights, expect_classes=("person",))
    detector = Detector(model, config.image_size, score_threshold=config.score, threads=config.threads,
                        runtime=config.runtime)
    fields = {name: [] for name in noise_fit.Records._fields}
    held, turn, t_render, t_detect = [], [], 0.0, 0.0
    t0 = time.perf_counter()
    for i in range(config.sequences):
        seed = SEED_BASE + config.seed * 1_000_003 + i
        clip = dataset.draw_clip(seed, 1)
        t1 = time.perf_counter()
        out = jax.block_until_ready(render(clip.segments, clip.circles, clip.view, clip.look, clip.pose,
                                           clip.robot_vel, clip.person_xy, clip.person_heading, clip.person_speed,
                                           jax.random.key(seed)))
        images, boxes, body, x_true, offset, range_m, speed_px, walk, behind = (np.asarray(a) for a in out)
        t2 = time.perf_counter()
        found = detector(images)
        t3 = time.perf_counter()
        t_render, t_detect = t_render + t2 - t1, t_detect + t3 - t2
        labels = [dataset.label_of(box, float(w)) for box, w in zip(boxes, body)]
        fields["visible"].append([lab is not None for lab in labels])
        fields["detected"].append([len(f.score) > 0 for f in found])
        fields["x_top"].append([0.5 * (f.xyxy[0, 0] + f.xyxy[0, 2]) if len(f.score) else np.nan for f in found])
        fields["iou_top"].append([float(metrics.box_iou(f.xyxy[:1], lab[None]).max()) if len(f.score) and
                                  lab is not None else 0.0 for f, lab in zip(found, labels)])
        for name, value in (("x_true", x_true), ("offset", offset), ("range_m", range_m),
                            ("image_speed", speed_px), ("walk_speed", walk), ("behind", behind)):
            fields[name].append(value)
        held.append(held_out(seed))
        turn.append(np.full(config.steps, clip.robot_vel[1], np.float32))
        if (i + 1) % 25 == 0 or i + 1 == config.sequences:
            rate = (i + 1) * config.steps / (time.perf_counter() - t0)
            print(f"\r{i + 1:5d}/{config.sequences} sequences  {rate:5.1f} steps/s", end="", file=sys.stderr,
                  flush=True)
    print(file=sys.stderr)
    records = noise_fit.Records(**{k: np.asarray(v) for k, v in fields.items()})
    steps = config.sequences * config.steps
    one = images[:1]  # the last sequence's first frame
    detector(one)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        detector(one)
        times.append(time.perf_counter() - t)
    timing = {"render_events_ms_per_step": round(1e3 * t_render / steps, 2),
              "detector_ms_per_step_batched": round(1e3 * t_detect / steps, 2),
              "detector_ms_batch1_median": round(1e3 * float(np.median(times)), 2),
              "seconds": round(time.perf_counter() - t0, 1)}
    log(f"rendered and detected {steps} steps in {timing['seconds']:.0f} s; detector batch 1: "
        f"{timing['detector_ms_batch1_median']:.1f} ms")
    return records, np.asarray(held), timing, {"turn_rate": np.asarray(turn)}


def fitted_rates_inside(fields: dict, report: dict, fitted: noise_fit.Records) -> int:
    """In how many populated bins the detector's own detection rate on the fitted sequences lies
    inside its held-out interval (how well the two halves of the data agree at all)."""
    b = noise_fit.bin_index(fields["axes"], noise_fit.conditions(fitted))
    inside = 0
    for r in report["bins"]:
        seen = fitted.visible & (b == r["bin"])
        inside += bool(seen.any() and r["rate_ci"][0] <= fitted.detected[seen].mean() <= r["rate_ci"][1])
    return inside


def summary_lines(fields: dict, report: dict, fitted: noise_fit.Records) -> list[str]:
    """The validation as text: bins inside the detector's intervals, false positives, runs."""
    bins = report["bins"]
    rate_in = sum(r["rate_inside"] for r in bins)
    with_error = [r for r in bins if "mean_inside" in r]
    mean_in = sum(r["mean_inside"] for r in with_error)
    std_in = sum(r["std_inside"] for r in with_error)
    fp = report["fp_per_empty_frame"]
    runs_d, runs_m = np.asarray(report["runs_detector"]), np.asarray(report["runs_model"])
    lines = [
        f"populated bins (>= 30 visible held-out steps): {len(bins)}",
        f"  detection rate inside the detector's 95% interval: {rate_in} of {len(bins)} (the detector's own "
        f"rate on the fitted sequences: {fitted_rates_inside(fields, report, fitted)} of {len(bins)})",
        f"  error mean inside: {mean_in} of {len(with_error)}, error spread inside: {std_in} of {len(with_error)}",
        f"false positives per frame with nobody visible: detector {fp['detector']:.3f}, model {fp['model']:.3f} "
        f"({fp['frames']} frames)",
        f"runs of misses: detector {len(runs_d)} (mean {runs_d.mean() if len(runs_d) else 0:.2f} steps), "
        f"model {len(runs_m) / report['replicates']:.0f} per replicate (mean {runs_m.mean() if len(runs_m) else 0:.2f})",
        f"rho {fields['rho']}, heavy tail at {fields['wide']} x the core, p "
        f"{np.min(fields['p_wide']):.3f}-{np.max(fields['p_wide']):.3f} by bin, "
        f"latency {1e3 * fields['latency_s']:.1f} ms",
    ]
    return lines


def plot(report: dict, path: pathlib.Path) -> None:
    """Per populated bin: detection rate and error mean and spread, detector (95% interval) beside
    the model; the run lengths of misses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = report["bins"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7))
    x = np.arange(len(bins))
    for ax, key, ci, model, title in (
            (axes[0, 0], "detector_rate", "rate_ci", "model_rate", "P(detect | visible)"),
            (axes[0, 1], "detector_error_mean", "error_mean_ci", "model_error_mean", "box-centre error mean [px]"),
            (axes[1, 0], "detector_error_std", "error_std_ci", "model_error_std", "box-centre error spread [px]")):
        rows = [(i, r) for i, r in zip(x, bins) if key in r]
        if rows:
            xs = np.array([i for i, _ in rows])
            lo = np.array([r[ci][0] for _, r in rows])
            hi = np.array([r[ci][1] for _, r in rows])
            ax.vlines(xs, lo, hi, color="0.6", lw=3, label="YOLOv5s, 95% interval")
            ax.plot(xs, [r[key] for _, r in rows], "k_", ms=8, label="YOLOv5s")
            ax.plot(xs, [r[model] for _, r in rows], "r.", label="noise model (jit)")
            ax.legend(fontsize=8)
        ax.set_title(title)
        ax.set_xlabel("condition bin (range, offset, image speed, walking)")
    ax = axes[1, 1]
    top = 12
    for runs, label, scale, style in ((report["runs_detector"], "YOLOv5s", 1, "k-o"),
                                      (report["runs_model"], "noise model", report["replicates"], "r--.")):
        counts = np.bincount(np.minimum(np.asarray(runs, np.int64), top), minlength=top + 1)[1:] / scale
        ax.plot(np.arange(1, top + 1), counts, style, label=label)
    if len(report["runs_detector"]) or len(report["runs_model"]):
        ax.set_yscale("log")
    ax.set_title(f"runs of misses (last bin: >= {top} steps)")
    ax.set_xlabel("steps missed in a row")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def card_text(fields: dict, config: DistillConfig, lines: list[str], report: dict, command: str) -> str:
    c = fields["card"]
    return "\n".join([
        f"# {pathlib.Path(config.out).name}: the YOLOv5s as the training env sees it",
        "",
        "The distilled detection-noise model that `jaxnav.make_env()` loads by default",
        "(`jaxnav.detection.TableDetector`; `detector=jaxnav.GaussianDetector()` gives the ideal",
        "detector plus Gaussian noise instead). Made by this project's own command on its 2-core CPU:",
        "",
        "```bash",
        *[s["command"] for s in c["sources"] if s["command"] != command],
        command,
        "```",
        "",
        f"- Detector: `{c['weights']}` (sha256 `{c['weights_sha256']}`), input {config.image_size}, "
        f"score >= {config.score}.",
        f"- Data: {c['sequences']} sequences of {c['steps']} steps (10 Hz), {c['fit_sequences']} fitted, "
        f"{c['held_out_sequences']} held out; {c['steps_visible_fit']} fitted steps with the person visible:",
        *[f"  - `{s['file']}`: {s['sequences']} sequences, made by `{s['command']}` "
          f"({s['info'].get('seconds', 0):.0f} s)" for s in c["sources"]],
        f"- Latency: {1e3 * fields['latency_s']:.1f} ms, a stated parameter (`--latency-ms`: the detector's batch-1 "
        "median measured when the first model was distilled), never a wall time measured here.",
        f"- Bins: {', '.join(f'{k} {v}' for k, v in fields['axes'].items())} (inner edges); a bin with few",
        f"  samples borrows {noise_fit.PSEUDO_COUNT:g} pseudo-samples from its neighbours' pooled estimate "
        "(`jaxnav.noise.fit`).",
        "",
        "## Validation on the held-out sequences (`docs/noise_model.png`)",
        "",
        "```text",
        *lines,
        "```",
        "",
        "Per populated bin (held-out): the detector's figure [95% interval] and the model's.",
        "",
        "| range m | offset | image speed px/s | walking | steps | P(detect) | model | error mean px | model | "
        "error spread px | model |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *bin_rows(fields, report),
        "",
    ])


def bin_rows(fields: dict, report: dict) -> list[str]:
    """Markdown rows of the per-bin validation table."""
    names = list(fields["axes"].values())

    def span(axis, i):
        edges = [0.0, *names[axis], float("inf")]
        return f"{edges[i]:g}-{edges[i + 1]:g}"

    rows = []
    for r in report["bins"]:
        cells = [span(a, i) for a, i in enumerate(r["index"])]
        cells[3] = "yes" if r["index"][3] else "no"
        cells += [str(r["visible_steps"]), f"{r['detector_rate']:.2f} [{r['rate_ci'][0]:.2f}, {r['rate_ci'][1]:.2f}]",
                  f"{r['model_rate']:.2f}"]
        if "detector_error_mean" in r:
            cells += [f"{r['detector_error_mean']:+.1f} [{r['error_mean_ci'][0]:+.1f}, {r['error_mean_ci'][1]:+.1f}]",
                      f"{r['model_error_mean']:+.1f}",
                      f"{r['detector_error_std']:.1f} [{r['error_std_ci'][0]:.1f}, {r['error_std_ci'][1]:.1f}]",
                      f"{r['model_error_std']:.1f}"]
        else:
            cells += ["", "", "", ""]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


def distill(config: DistillConfig, command: str, log=print) -> dict:
    """The whole of `python -m detector.distill`; returns the written fields."""
    t0 = time.perf_counter()
    if config.refit:
        read = [noise_fit.read_records(path) for path in config.record_paths]
        for path, (r, _, _, made_by) in zip(config.record_paths, read):
            log(f"refitting {path}: {r.visible.shape[0]} sequences of {r.visible.shape[1]} steps (made by {made_by})")
        records, held = noise_fit.union([r[0] for r in read]), np.concatenate([r[1] for r in read])
        sources = [{"file": str(path), "sequences": int(r[0].visible.shape[0]), "command": r[3], "info": r[2]}
                   for path, r in zip(config.record_paths, read)]
    else:
        records, held, timing, extra = sample(config, log)
        path = config.record_paths[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, held_out=held, timing=json.dumps(timing), command=command, **extra,
                            **records._asdict())
        sources = [{"file": str(path), "sequences": config.sequences, "command": command, "info": timing}]
    fit_rows, val_rows = np.flatnonzero(~held), np.flatnonzero(held)
    noise_fit.check_enough(noise_fit.subset(records, fit_rows), len(val_rows), config.records)
    fields = noise_fit.fit(noise_fit.subset(records, fit_rows), config.edges, latency_s=config.latency_ms * 1e-3)
    report = noise_fit.validate(fields, noise_fit.subset(records, val_rows), jax.random.key(config.seed))
    lines = summary_lines(fields, report, noise_fit.subset(records, fit_rows))
    for line in lines:
        log(line)
    digest = hashlib.sha256(pathlib.Path(config.weights).read_bytes()).hexdigest()
    fields["card"] = {
        "command": command, "sources": sources, "weights": pathlib.Path(config.weights).name,
        "weights_sha256": digest, "sequences": len(held), "steps": int(records.visible.shape[1]),
        "fit_sequences": len(fit_rows), "held_out_sequences": len(val_rows),
        "steps_visible_fit": int(noise_fit.subset(records, fit_rows).visible.sum()),
        "seconds": round(time.perf_counter() - t0, 1), "validation": lines,
    }
    out = pathlib.Path(config.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(fields, indent=1) + "\n")
    detection.load_noise_model(tmp)  # what is written must load
    tmp.replace(out)
    (out.parent / "README.md").write_text(card_text(fields, config, lines, report, command))
    plot(report, pathlib.Path(config.plot_path))
    log(f"wrote {out}, its card {out.parent / 'README.md'} and {config.plot_path}")
    return fields


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    config = flags.parse(DistillConfig, argv, "python -m detector.distill", __doc__.splitlines()[0])
    try:
        distill(config, " ".join(["python -m detector.distill", *argv]))
    except (WeightsError, detection.NoiseModelError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        kept = "" if config.refit or not config.record_paths[0].is_file() else \
            f"; {config.records} holds the last complete rendering (--refit fits it again)"
        sys.exit(f"interrupted: {config.out} is unchanged (it is replaced only at the end){kept}")


if __name__ == "__main__":
    main()
