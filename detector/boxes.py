"""Letterboxing to the network's input and back, and non-maximum suppression (OpenCV's).

`letterbox` scales an image (C, H, W) to fit `size` = (height, width), both multiples of 32,
keeping its aspect ratio (to the rounding of whole pixels), and pads it evenly with `fill`;
`Letterbox` remembers the scale of each axis and the padding, so `to_image` maps boxes back
exactly (x = (x' - pad_x) / scale_x).
"""

from __future__ import annotations

from typing import NamedTuple

from jaxnav import extras

try:
    import cv2
except ImportError as e:
    raise extras.missing(e, __name__) from None
import numpy as np


class Letterbox(NamedTuple):
    scale_x: float  # network px per image px, across
    scale_y: float  # down
    pad_x: float  # px of padding left of the scaled image
    pad_y: float  # px above it

    def to_input(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (N, 4) x0, y0, x1, y1 in image px -> network input px."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        return boxes * self._scale + self._pad

    def to_image(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (N, 4) x0, y0, x1, y1 in network input px -> image px."""
        boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
        return (boxes - self._pad) / self._scale

    @property
    def _scale(self) -> np.ndarray:
        return np.array([self.scale_x, self.scale_y, self.scale_x, self.scale_y])

    @property
    def _pad(self) -> np.ndarray:
        return np.array([self.pad_x, self.pad_y, self.pad_x, self.pad_y])


def input_size(height: int, width: int, longest: int) -> tuple[int, int]:
    """The network input (height, width) for an image: its longest side `longest`, each side
    rounded up to a multiple of 32 (346 x 260 at 352 -> 352 x 288)."""
    if longest % 32:
        raise ValueError(f"longest: expected a multiple of 32, got {longest}")
    scale = longest / max(height, width)
    return tuple(int(np.ceil(round(s * scale) / 32) * 32) for s in (height, width))


def letterbox(image: np.ndarray, size: tuple[int, int], fill: float = 0.0) -> tuple[np.ndarray, Letterbox]:
    """`image` (C, H, W) float scaled into (C, size[0], size[1]) with even padding of `fill`."""
    c, h, w = image.shape
    out_h, out_w = size
    if out_h % 32 or out_w % 32:
        raise ValueError(f"size: expected multiples of 32, got {size}")
    scale = min(out_h / h, out_w / w)
    new_h, new_w = int(round(h * scale)), int(round(w * scale))
    top, left = (out_h - new_h) // 2, (out_w - new_w) // 2
    out = np.full((c, out_h, out_w), fill, np.float32)
    resized = image if (new_h, new_w) == (h, w) else np.stack(
        [cv2.resize(np.asarray(ch, np.float32), (new_w, new_h), interpolation=cv2.INTER_LINEAR) for ch in image])
    out[:, top:top + new_h, left:left + new_w] = resized
    return out, Letterbox(new_w / w, new_h / h, float(left), float(top))


def nms(boxes: np.ndarray, scores: np.ndarray, score_threshold: float = 0.25, iou_threshold: float = 0.45,
        max_boxes: int = 100) -> np.ndarray:
    """Indices of the boxes (N, 4) x0, y0, x1, y1 kept by OpenCV's NMS, best first."""
    boxes, scores = np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(scores, np.float32).reshape(-1)
    if len(boxes) == 0:
        return np.zeros(0, np.int64)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], 1)
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), score_threshold, iou_threshold, top_k=max_boxes)
    keep = np.asarray(keep, np.int64).reshape(-1)
    return keep[np.argsort(-scores[keep], kind="stable")][:max_boxes]
