"""The detector's figures on a data set's test split: `python -m detector.card --weights W --data DIR`.

Prints, and writes as JSON with `--json`:
- COCO mAP@0.5 and mAP@0.5:0.95 on every frame with a person, and on those where the person fired
  at least `min_events` events in the window (what any detector can see);
- recall at the deployment threshold (score 0.25, IoU >= 0.5 with the label) by distance, by
  bearing (image centre or border) and by event activity in the box;
- false positives per frame on frames with nobody in view.
Those tables are what the distilled noise model learns from.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from jaxnav import extras

try:
    import cv2
except ImportError as e:
    raise extras.missing(e, __name__) from None
import numpy as np

from detector import metrics, yolo
from detector.detector import Detector
from jaxnav import flags
from jaxnav.flags import require

DISTANCE_BINS = (0.8, 2.0, 3.0, 4.5, 6.0)  # m
ACTIVITY_BINS = (0, 50, 200, 1000, 10**9)  # events in the box per window
CENTRE_BEARING = 0.25  # rad: |bearing| below is the image centre, above its border


def _frames(root: pathlib.Path, split: str) -> tuple[list[dict], np.ndarray]:
    manifest = json.loads((root / "manifest.json").read_text())
    frames = [f for f in manifest["frames"] if f["split"] == split]
    images = np.stack([cv2.imread(str(root / "images" / split / f"{f['name']}.png"), cv2.IMREAD_GRAYSCALE)
                       for f in frames])
    return frames, images


def card(detector: Detector, root: pathlib.Path, split: str = "test", min_events: int = 200,
         score: float = 0.25) -> dict:
    """The figures above for `detector` (built with score_threshold 0.001, for mAP) on `split`."""
    frames, images = _frames(root, split)
    found = []
    for i in range(0, len(images), 32):
        chunk = images[i:i + 32].astype(np.float32) / 255.0
        found += detector.detect(np.repeat(chunk[:, None], 3, 1))
    # Every labelled person is a truth (a crowd data set's `others` too).
    truths = [np.asarray(([f["box"]] if f["box"] else []) + f.get("others", []), np.float64).reshape(-1, 4)
              for f in frames]
    predictions = [(d.xyxy, d.score) for d in found]
    person = [i for i, f in enumerate(frames) if f["box"]]  # the clip's person labelled (its conditions known)
    labelled = [i for i, t in enumerate(truths) if len(t)]
    seen = [i for i in person if frames[i]["events_in_box"] >= min_events]
    empty = [i for i, t in enumerate(truths) if not len(t)]

    def subset(rows):
        return metrics.evaluate([predictions[i] for i in rows], [truths[i] for i in rows])

    def hit(i):
        kept = found[i].score >= score
        main = np.asarray([frames[i]["box"]], np.float64)  # the clip's person, whose conditions the bins read
        return bool(len(found[i].xyxy[kept]) and metrics.box_iou(found[i].xyxy[kept], main).max() >= 0.5)

    def recall_by(key, edges, rows, value=lambda f, k: f[k]):
        table = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            inside = [i for i in rows if lo <= value(frames[i], key) < hi]
            table.append({"bin": [lo, hi], "frames": len(inside),
                          "recall": float(np.mean([hit(i) for i in inside])) if inside else None})
        return table

    return {
        "split": split, "frames": len(frames), "with_person": len(person), "empty": len(empty),
        "all_labelled": subset(labelled), f"events_ge_{min_events}": subset(seen),
        "recall_by_distance_m": recall_by("distance_m", DISTANCE_BINS, person),
        "recall_by_bearing": recall_by("bearing_rad", (0.0, CENTRE_BEARING, 10.0), person,
                                       lambda f, k: abs(f[k])),
        "recall_by_events_in_box": recall_by("events_in_box", ACTIVITY_BINS, person),
        "false_positives_per_empty_frame": float(np.mean([(found[i].score >= score).sum() for i in empty]))
        if empty else None,
        "score_threshold": score,
    }


def format_card(c: dict, min_events: int = 200) -> str:
    a, s = c["all_labelled"], c[f"events_ge_{min_events}"]
    lines = [f"{c['split']} split: {c['frames']} frames, {c['with_person']} with a person, {c['empty']} empty",
             f"  all labelled frames ({a['truths']}):       mAP@0.5 {a['map50']:.3f}  mAP@0.5:0.95 {a['map']:.3f}  "
             f"P {a['precision']:.3f}  R {a['recall']:.3f}",
             f"  >= {min_events} events in the box ({s['truths']}): mAP@0.5 {s['map50']:.3f}  "
             f"mAP@0.5:0.95 {s['map']:.3f}  P {s['precision']:.3f}  R {s['recall']:.3f}",
             f"  recall at score {c['score_threshold']} (IoU >= 0.5):"]
    for name in ("recall_by_distance_m", "recall_by_bearing", "recall_by_events_in_box"):
        cells = ", ".join(f"[{b['bin'][0]:g}, {b['bin'][1]:g}): "
                          + (f"{b['recall']:.3f} of {b['frames']}" if b["recall"] is not None else "-")
                          for b in c[name])
        lines.append(f"    {name[10:]:<16} {cells}")
    fp = c["false_positives_per_empty_frame"]
    lines.append(f"  false positives per empty frame: {'-' if fp is None else f'{fp:.3f}'} ({c['empty']} empty frames)")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class CardConfig:
    """Settings of `python -m detector.card` (each is a flag of the same name, `_` written `-`)."""

    weights: str
    """A weights file (detector.yolo.save_weights)."""
    data: str
    """A data set of python -m detector.dataset (its manifest.json)."""
    split: str = "test"
    """Which split to score: train, val or test."""
    image_size: int = 256
    """Network input's longest side [px], a multiple of 32."""
    json: str = ""
    """Also write the figures to this JSON file; empty: none."""

    def __post_init__(self):
        require("split", self.split, self.split in ("train", "val", "test"), "one of train, val, test")
        require("image_size", self.image_size, isinstance(self.image_size, int) and self.image_size >= 32
                and self.image_size % 32 == 0, "a multiple of 32")
        require("data", self.data, (pathlib.Path(self.data) / "manifest.json").is_file(),
                "a data set directory with a manifest.json (python -m detector.dataset writes one)")
        if self.json:
            flags.output_file("json", self.json, (".json",))


def main(argv=None) -> None:
    args = flags.parse(CardConfig, argv, "python -m detector.card", __doc__.splitlines()[0])
    try:
        model = yolo.load_weights(args.weights, expect_classes=("person",))
    except yolo.WeightsError as e:
        sys.exit(f"error: {e}")
    c = card(Detector(model, args.image_size, score_threshold=0.001, iou_threshold=0.6), pathlib.Path(args.data),
             args.split)
    print(format_card(c))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(c, indent=1) + "\n")


if __name__ == "__main__":
    main()
