"""Training the YOLOv5 detector on SAE frames: `python -m detector.train --data DIR --out DIR`.

Upstream's recipe (hyp.scratch-low): SGD with Nesterov momentum 0.937, lr0 0.01 falling
linearly to lr0 * 0.01, weight decay 5e-4 on the conv and linear weights only, 3 warm-up epochs
(bias lr from 0.1, momentum from 0.8), an EMA of the weights (decay 0.9999, ramped), the loss of
`detector.loss` with its gains for the image size. Augmentations that make sense for SAE frames:
horizontal flip (p 0.5), translation (+-10 %) and scale (+-50 %); no colour. Each epoch ends with
the EMA model on the validation split (precision, recall, mAP@0.5, mAP@0.5:0.95, COCO-style:
`detector.metrics`); `last.pt` (everything needed to resume) and the best EMA weights
(`best.pt`, fp16, `detector.yolo.save_weights`) go to `--out`. `--resume` continues from
`last.pt`. A data directory with a missing or malformed label is reported by file before any
training.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time

import numpy as np

from jaxnav import extras

try:
    import cv2
    import torch
except ImportError as e:
    raise extras.missing(e, __name__) from None

from detector import boxes as box_ops
from detector import loss as yolo_loss
from detector import metrics, yolo


class DataError(ValueError):
    """A data set that cannot be trained on as it is; the message names the file."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Settings of `python -m detector.train` (each is a flag of the same name, `_` written `-`)."""

    data: str = ""
    """Data set directory in the ultralytics layout (python -m detector.dataset); comma-separated: their union (e.g. one-person and crowd frames)."""
    out: str = "runs/detector"
    """Run directory: last.pt (resumable), best.pt (fp16 EMA weights), metrics.jsonl."""
    variant: str = "yolov5s"
    """Network: yolov5s (depth 0.33, width 0.50) or yolov5n (width 0.25)."""
    image_size: int = 256
    """Network input's longest side [px], a multiple of 32 (346 x 260 frames -> 256 x 192)."""
    epochs: int = 30
    """Passes over the training split."""
    batch_size: int = 16
    """Images per SGD step."""
    lr0: float = 0.01
    """Initial learning rate (hyp.scratch-low)."""
    lrf: float = 0.01
    """Final learning rate as a fraction of lr0 (linear schedule)."""
    momentum: float = 0.937
    """SGD Nesterov momentum."""
    weight_decay: float = 5e-4
    """On conv weights only."""
    warmup_epochs: float = 3.0
    """Epochs of linear warm-up of the learning rate and momentum (at least 100 steps; 0: none)."""
    seed: int = 0
    """Seeds the initial weights, the batches and the augmentations."""
    init: str = ""
    """Start from these weights (fine-tuning, e.g. detector/weights/yolov5s_sae.pt); empty: random."""
    threads: int = 2
    """torch's CPU threads."""
    resume: bool = False
    """Continue the run in OUT from last.pt (the config must match)."""

    def __post_init__(self):
        if self.variant not in yolo.VARIANTS:
            raise ValueError(f"variant: expected one of {', '.join(yolo.VARIANTS)}, got {self.variant!r}")
        for name in ("image_size", "epochs", "batch_size", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if self.image_size % 32:
            raise ValueError(f"image_size: expected a multiple of 32, got {self.image_size}")
        for name in ("lr0", "lrf", "momentum"):
            if not 0 < getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a number in (0, 1), got {getattr(self, name)!r}")
        if self.warmup_epochs < 0:
            raise ValueError(f"warmup_epochs: expected a number >= 0, got {self.warmup_epochs!r}")
        if not self.data:
            raise ValueError("data: expected a data set directory (python -m detector.dataset --out DIR)")


def read_split(root: pathlib.Path, split: str) -> tuple[list[pathlib.Path], list[np.ndarray]]:
    """Image paths and their labels (M, 5) class, cx, cy, w, h (normalised) of one split; a missing
    or malformed label file raises DataError naming it."""
    images = sorted((root / "images" / split).glob("*.png"))
    if not images:
        raise DataError(f"{root / 'images' / split}: no .png images")
    labels = []
    for path in images:
        label = root / "labels" / split / f"{path.stem}.txt"
        if not label.is_file():
            raise DataError(f"{label}: missing (every image needs a label file; empty for no person)")
        rows = []
        for number, line in enumerate(label.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                values = [float(v) for v in line.split()]
            except ValueError:
                values = []
            if len(values) != 5 or values[0] != 0 or not all(0 <= v <= 1 for v in values[1:]) or min(values[3:]) <= 0:
                raise DataError(f"{label}:{number}: expected '0 cx cy w h' with values in (0, 1], got {line!r}")
            rows.append(values)
        labels.append(np.asarray(rows, np.float32).reshape(-1, 5))
    return images, labels


def _load(paths: list[pathlib.Path]) -> np.ndarray:
    frames = []
    for path in paths:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DataError(f"{path}: not a readable PNG image")
        if frames and image.shape != frames[0].shape:
            raise DataError(f"{path}: {image.shape[1]} x {image.shape[0]} px, expected {frames[0].shape[1]} x "
                            f"{frames[0].shape[0]} as {paths[0]}")
        frames.append(image)
    return np.stack(frames)


def augment(image: np.ndarray, labels: np.ndarray, rng: np.random.Generator, size: tuple[int, int]):
    """A random flip, scale and translation of a grey frame (H, W) uint8 and its labels (M, 5),
    into the network's (size) input; returns (3, h, w) float32 in [0, 1] and (M', 5) labels."""
    h, w = image.shape
    scale = min(size[0] / h, size[1] / w) * rng.uniform(0.5, 1.5)
    flip = rng.uniform() < 0.5
    centre_x = size[1] / 2 + rng.uniform(-0.1, 0.1) * size[1]
    centre_y = size[0] / 2 + rng.uniform(-0.1, 0.1) * size[0]
    sx = -scale if flip else scale
    matrix = np.array([[sx, 0, centre_x - sx * w / 2], [0, scale, centre_y - scale * h / 2]], np.float32)
    out = cv2.warpAffine(image, matrix, (size[1], size[0]), flags=cv2.INTER_LINEAR, borderValue=0)
    if len(labels):
        cx, cy, bw, bh = labels[:, 1] * w, labels[:, 2] * h, labels[:, 3] * w, labels[:, 4] * h
        x0 = matrix[0, 0] * (cx - bw / 2) + matrix[0, 2]
        x1 = matrix[0, 0] * (cx + bw / 2) + matrix[0, 2]
        x0, x1 = np.minimum(x0, x1), np.maximum(x0, x1)
        y0, y1 = scale * (cy - bh / 2) + matrix[1, 2], scale * (cy + bh / 2) + matrix[1, 2]
        area = (x1 - x0) * (y1 - y0)
        x0, x1 = np.clip(x0, 0, size[1]), np.clip(x1, 0, size[1])
        y0, y1 = np.clip(y0, 0, size[0]), np.clip(y1, 0, size[0])
        # upstream's box candidates: at least 2 px each way and 10 % of the area left in view
        keep = (x1 - x0 > 2) & (y1 - y0 > 2) & ((x1 - x0) * (y1 - y0) > 0.1 * area)
        labels = np.stack([labels[:, 0], (x0 + x1) / 2 / size[1], (y0 + y1) / 2 / size[0],
                           (x1 - x0) / size[1], (y1 - y0) / size[0]], 1)[keep]
    gray = out.astype(np.float32) / 255.0
    return np.repeat(gray[None], 3, 0), labels.astype(np.float32)


def _param_groups(model: torch.nn.Module, weight_decay: float):
    decay, no_decay, biases = [], [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if name == "bias":
                biases.append(p)
            elif isinstance(module, torch.nn.BatchNorm2d):
                no_decay.append(p)
            else:
                decay.append(p)
    return [{"params": no_decay, "weight_decay": 0.0}, {"params": decay, "weight_decay": weight_decay},
            {"params": biases, "weight_decay": 0.0}]


class EMA:
    """Exponential moving average of the weights; decay ramps up as 0.9999 (1 - exp(-updates / 2000))."""

    def __init__(self, model: yolo.Yolo, updates: int = 0):
        self.model = _copy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.updates = updates

    def update(self, model: yolo.Yolo) -> None:
        self.updates += 1
        d = 0.9999 * (1 - math.exp(-self.updates / 2000))
        with torch.no_grad():
            source = model.state_dict()
            for k, v in self.model.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(source[k].detach(), alpha=1 - d)


def validate(model: yolo.Yolo, frames: np.ndarray, labels: list[np.ndarray], image_size: int,
             batch_size: int = 32) -> dict:
    """COCO metrics of `model` on frames (N, H, W) uint8 with their labels (upstream's validation
    thresholds: score 0.001, NMS IoU 0.6)."""
    from detector.detector import Detector

    detector = Detector(_copy(model), image_size, score_threshold=0.001, iou_threshold=0.6)
    h, w = frames.shape[1:]
    predictions, truths = [], []
    for i in range(0, len(frames), batch_size):
        chunk = frames[i:i + batch_size].astype(np.float32) / 255.0
        for found in detector.detect(np.repeat(chunk[:, None], 3, 1)):
            predictions.append((found.xyxy, found.score))
    for lab in labels:
        cx, cy, bw, bh = lab[:, 1] * w, lab[:, 2] * h, lab[:, 3] * w, lab[:, 4] * h
        truths.append(np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1))
    return metrics.evaluate(predictions, truths)


def _copy(model: yolo.Yolo) -> yolo.Yolo:
    copy = yolo.Yolo(model.config)
    copy.load_state_dict(model.state_dict())
    return copy


def train(config: TrainConfig, log=print) -> dict:
    """The whole of `python -m detector.train`; returns the best epoch's validation metrics."""
    torch.set_num_threads(config.threads)
    roots, out = [pathlib.Path(p) for p in config.data.split(",")], pathlib.Path(config.out)
    train_paths, train_labels, val_paths, val_labels = [], [], [], []
    for root in roots:  # every directory checked before any training
        for paths, labels, split in ((train_paths, train_labels, "train"), (val_paths, val_labels, "val")):
            more_paths, more_labels = read_split(root, split)
            paths += more_paths
            labels += more_labels
    last = out / "last.pt"
    if config.resume and not last.is_file():
        raise DataError(f"resume: {last} does not exist")
    if not config.resume and last.is_file():
        raise DataError(f"out: {out} holds a run already; pass --resume to continue it, or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    train_frames, val_frames = _load(train_paths), _load(val_paths)
    h, w = train_frames.shape[1:]
    size = box_ops.input_size(h, w, config.image_size)
    log(f"detector.train: {len(train_paths)} training and {len(val_paths)} validation frames from {config.data}, "
        f"{config.variant} at {size[1]} x {size[0]}, batch {config.batch_size}, {config.epochs} epochs")

    torch.manual_seed(config.seed)
    model = yolo.Yolo(yolo.VARIANTS[config.variant])
    if config.init:
        start_from = yolo.load_weights(config.init, expect_classes=model.config.classes)
        shapes = {k: v.shape for k, v in start_from.state_dict().items()}
        if shapes != {k: v.shape for k, v in model.state_dict().items()}:
            raise DataError(f"init: {config.init} holds a network of width {start_from.config.width:g} and depth "
                            f"{start_from.config.depth:.2f}, expected --variant {config.variant}")
        model.load_state_dict(start_from.state_dict())
        log(f"starting from the weights in {config.init}")
    optimiser = torch.optim.SGD(_param_groups(model, config.weight_decay), lr=config.lr0, momentum=config.momentum,
                                nesterov=True)
    ema = EMA(model)
    start, best, history = 0, -1.0, []
    if config.resume:
        state = torch.load(last, map_location="cpu", weights_only=True)
        defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
        saved = {**defaults, **state["config"]}  # a setting newer than the run had its default
        for name, value in dataclasses.asdict(config).items():
            if name != "resume" and saved[name] != value:
                raise DataError(f"resume: {name} is {value!r} here but {saved[name]!r} in {last}")
        model.load_state_dict(state["model"])
        ema = EMA(model, state["ema_updates"])
        ema.model.load_state_dict(state["ema"])
        optimiser.load_state_dict(state["optimiser"])
        start, best, history = state["epoch"], state["best"], state["history"]
        log(f"resumed {out} after epoch {start}")
    gains = yolo_loss.LossGains().for_image(max(size), len(model.config.classes))
    steps_per_epoch = len(train_frames) // config.batch_size
    warmup_steps = max(round(config.warmup_epochs * steps_per_epoch), 100) if config.warmup_epochs else 0

    def lr_factor(epoch_fraction: float) -> float:
        return (1 - epoch_fraction / config.epochs) * (1.0 - config.lrf) + config.lrf

    for epoch in range(start, config.epochs):
        model.train()
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(len(train_frames))[: steps_per_epoch * config.batch_size].reshape(steps_per_epoch, -1)
        t0, running = time.perf_counter(), np.zeros(3)
        for step, rows in enumerate(order):
            done = epoch * steps_per_epoch + step
            for j, group in enumerate(optimiser.param_groups):  # warm-up, then the linear schedule
                target = config.lr0 * lr_factor(epoch + step / steps_per_epoch)
                if done < warmup_steps:
                    f = done / warmup_steps
                    group["lr"] = (0.1 if j == 2 else 0.0) * (1 - f) + target * f
                    group["momentum"] = 0.8 + (config.momentum - 0.8) * f
                else:
                    group["lr"], group["momentum"] = target, config.momentum
            images, targets = [], []
            for i, r in enumerate(rows):
                image, lab = augment(train_frames[r], train_labels[r], rng, size)
                images.append(image)
                targets += [[i, *row] for row in lab]
            targets = torch.tensor(targets, dtype=torch.float32).reshape(-1, 6)
            total, parts = yolo_loss.yolo_loss(model(torch.from_numpy(np.stack(images))), targets,
                                               model.detect.anchors, gains)
            optimiser.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            optimiser.step()
            ema.update(model)
            running += parts.numpy()
            if not torch.isfinite(total):
                raise FloatingPointError(f"detector.train: the loss became {float(total)} in epoch {epoch + 1}, step "
                                         f"{step + 1}; the last good state is {last}")
            if step % 10 == 0 or step == steps_per_epoch - 1:
                bar = "#" * int(24 * (step + 1) / steps_per_epoch)
                mean = running / (step + 1)
                rate = (step + 1) * config.batch_size / (time.perf_counter() - t0)
                print(f"\repoch {epoch + 1:3d}/{config.epochs} [{bar:<24}] box {mean[0]:.4f} obj {mean[1]:.4f} "
                      f"{rate:5.1f} img/s", end="", file=sys.stderr, flush=True)
        print(file=sys.stderr)
        m = validate(ema.model, val_frames, val_labels, config.image_size)
        fitness = float(0.1 * m["map50"] + 0.9 * m["map"])  # upstream's choice of the best epoch
        row = {"epoch": epoch + 1, "box_loss": float(running[0] / steps_per_epoch),
               "obj_loss": float(running[1] / steps_per_epoch),
               "precision": m["precision"], "recall": m["recall"], "map50": m["map50"], "map": m["map"],
               "seconds": round(time.perf_counter() - t0, 1)}
        history.append(row)
        kept = fitness > best
        if kept:
            best = fitness
            yolo.save_weights(ema.model, out / "best.pt")
        log(f"epoch {epoch + 1:3d}/{config.epochs}  P {m['precision']:.3f}  R {m['recall']:.3f}  "
            f"mAP@0.5 {m['map50']:.3f}  mAP@0.5:0.95 {m['map']:.3f}  ({row['seconds']:.0f} s)"
            f"{'  (best)' if kept else ''}")
        with (out / "metrics.jsonl").open("a") as f:
            f.write(json.dumps(row) + "\n")
        torch.save({"config": dataclasses.asdict(config), "model": model.state_dict(), "ema": ema.model.state_dict(),
                    "ema_updates": ema.updates, "optimiser": optimiser.state_dict(), "epoch": epoch + 1,
                    "best": best, "history": history}, out / "last.tmp")
        (out / "last.tmp").replace(last)  # atomic: an interrupted save leaves the previous last.pt
    return max(history, key=lambda r: 0.1 * r["map50"] + 0.9 * r["map"]) if history else {}


def parse_config(argv=None) -> TrainConfig:
    from jaxnav import flags

    return flags.parse(TrainConfig, argv, "python -m detector.train", __doc__.splitlines()[0])


def main(argv=None) -> None:
    config = parse_config(argv)
    try:
        best = train(config)
    except (DataError, yolo.WeightsError, FloatingPointError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted: {config.out}/last.pt keeps the last finished epoch; continue with the same flags "
                 f"and --resume")
    print(f"best epoch {best.get('epoch')}: mAP@0.5 {best.get('map50', 0):.3f}, mAP@0.5:0.95 {best.get('map', 0):.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
