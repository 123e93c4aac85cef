"""Detections drawn on SAE frames: `python -m detector.infer FILE [--weights W] [--out DIR]`.

FILE is an SAE picture (a PNG of the composite, as `detector.dataset` and `python -m jaxnav.eventcam`
write), a PEDRo `.npy` sample (its last 10 ms window) or an AEDAT4 recording (every 10 ms
window). The frames with the detected boxes (green, with scores) go to `--out` as PNGs, and as an
MP4 for a recording. Without `--weights` the shipped weights are used.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys

from jaxnav import extras

try:
    import cv2
except ImportError as e:
    raise extras.missing(e, __name__) from None
import numpy as np

from detector import yolo
from detector.detector import Boxes, Detector, network_input
from jaxnav import flags
from jaxnav.eventcam import recordings, sae
from jaxnav.flags import require

WEIGHTS = pathlib.Path(__file__).parent / "weights" / "yolov5s_sae.pt"


def frames_of(path: pathlib.Path) -> np.ndarray:
    """Network-ready grey frames (F, H, W) in [0, 1] of an SAE PNG, a PEDRo sample or a recording."""
    if path.suffix.lower() == ".png":
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise recordings.EventFileError(f"{path}: not a readable PNG image")
        return image[None].astype(np.float32) / 255.0
    if path.suffix.lower() == ".npy":
        sae_frames = recordings.last_window(recordings.read_pedro_events(path), sae.WIDTH, sae.HEIGHT)[None]
    elif path.suffix.lower() == ".aedat4":
        events, (width, height) = recordings.read_aedat4(path)
        sae_frames = recordings.windows_of(events, width, height)
    else:
        raise recordings.EventFileError(f"{path}: expected a .png, .npy (PEDRo) or .aedat4 file")
    return network_input(sae_frames)[:, 0]


def draw(frame: np.ndarray, found: Boxes) -> np.ndarray:
    """An 8-bit BGR picture of a grey frame (H, W) in [0, 1] with its boxes."""
    picture = cv2.cvtColor((frame * 255).round().clip(0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for (x0, y0, x1, y1), s in zip(found.xyxy, found.score):
        cv2.rectangle(picture, (int(x0), int(y0)), (int(x1), int(y1)), (0, 255, 0), 1)
        cv2.putText(picture, f"{s:.2f}", (int(x0), max(int(y0) - 2, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 255, 0))
    return picture


@dataclasses.dataclass(frozen=True)
class InferConfig:
    """Settings of `python -m detector.infer` (FILE is given without its flag)."""

    file: str
    """An SAE .png, a PEDRo .npy sample or an .aedat4 recording."""
    weights: str = str(WEIGHTS)
    """Weights file (the shipped weights by default)."""
    out: str = "runs/infer"
    """Output directory: FILE_00000.png ..., and FILE.mp4 for a recording."""
    image_size: int = 256
    """Network input's longest side [px], a multiple of 32."""
    score: float = 0.25
    """Score threshold of a drawn box, in (0, 1)."""

    def __post_init__(self):
        require("image_size", self.image_size, isinstance(self.image_size, int) and self.image_size >= 32
                and self.image_size % 32 == 0, "a multiple of 32")
        require("score", self.score, flags.finite(self.score) and 0 < self.score < 1, "a number in (0, 1)")
        flags.output_dir("out", self.out)


def main(argv=None) -> None:
    args = flags.parse(InferConfig, argv, "python -m detector.infer", __doc__.splitlines()[0], positional=("file",))
    path, out = pathlib.Path(args.file), pathlib.Path(args.out)
    try:
        model = yolo.load_weights(args.weights, expect_classes=("person",))
        frames = frames_of(path)
    except (yolo.WeightsError, recordings.EventFileError) as e:
        sys.exit(f"error: {e}")
    detector = Detector(model, args.image_size, score_threshold=args.score)
    out.mkdir(parents=True, exist_ok=True)
    found = []
    for i in range(0, len(frames), 32):
        found += detector.detect(np.repeat(frames[i:i + 32, None], 3, 1))
    pictures = [draw(f, d) for f, d in zip(frames, found)]
    for i, picture in enumerate(pictures):
        cv2.imwrite(str(out / f"{path.stem}_{i:05d}.png"), picture)
    if len(pictures) > 1:
        h, w = pictures[0].shape[:2]
        writer = cv2.VideoWriter(str(out / f"{path.stem}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 100.0, (w, h))
        for picture in pictures:
            writer.write(picture)
        writer.release()
    boxes = sum(len(d.xyxy) for d in found)
    print(f"{path}: {len(frames)} frame(s), {boxes} box(es) at score >= {args.score} -> {out}")


if __name__ == "__main__":
    main()
