"""`Detector`: SAE frames in, person boxes with scores out (the Python API of the YOLOv5 detector).

An SAE (2, H, W) (paper Eq. 1, 0..255; `jaxnav.eventcam.sae`) becomes the network's 3-channel input as
PEDRo's frames are (`sae.detector_input`: the composite in [0, 1], grey as RGB), letterboxed to
the input size; the network's boxes go through OpenCV's NMS and back to image pixels.

Two runtimes run the same fused network: torch, and onnxruntime on its ONNX export (opset 17,
batch axis dynamic; exported in memory on the first call at an input size). On this 2-core CPU
onnxruntime takes about half torch's time per frame (`python -m detector.bench`); the boxes agree
to float rounding (tests/test_detector.py).
"""

from __future__ import annotations

from typing import NamedTuple

import io
import warnings

import numpy as np
from jaxnav import extras

try:
    import torch
except ImportError as e:
    raise extras.missing(e, __name__) from None

from detector import RUNTIMES
from detector import boxes as box_ops
from detector import yolo




class Boxes(NamedTuple):
    """One frame's detections, best first."""

    xyxy: np.ndarray  # (N, 4) x0, y0, x1, y1 [image px]
    score: np.ndarray  # (N,) objectness x class probability
    label: np.ndarray  # (N,) class index


def network_input(sae_frames: np.ndarray) -> np.ndarray:
    """(B, 3, H, W) float32 in [0, 1] from SAE frames (B, 2, H, W) in [0, 255]: 0.5 ON + 0.5 OFF,
    as grey in three channels (numpy twin of `jaxnav.eventcam.sae.detector_input`)."""
    gray = (0.5 * sae_frames[:, 1] + 0.5 * sae_frames[:, 0]) / 255.0
    return np.repeat(gray[:, None].astype(np.float32), 3, 1)


def onnx_bytes(model: yolo.Yolo, hw: tuple[int, int]) -> bytes:
    """The network as ONNX (opset 17, TorchScript exporter; input "images" (B, 3, h, w) with a
    dynamic batch axis, output "boxes")."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter needs no onnxscript
        torch.onnx.export(model, (torch.zeros(1, 3, *hw),), buffer, input_names=["images"], output_names=["boxes"],
                          opset_version=17, dynamo=False, dynamic_axes={"images": {0: "batch"}, "boxes": {0: "batch"}})
    return buffer.getvalue()


class Detector:
    """A YOLOv5 network with its pre- and post-processing, in eval mode with BatchNorm fused.

    Args:
      model: a `yolo.Yolo` (e.g. `yolo.load_weights(path)`).
      image_size: the input's longest side [px], a multiple of 32 (346 x 260 at 352 -> 352 x 288).
      score_threshold, iou_threshold: NMS settings (upstream's defaults 0.25, 0.45).
      threads: the runtime's intra-op threads (torch's are process-wide: set on construction).
      runtime: "torch" or "onnxruntime" (RUNTIMES).
    """

    def __init__(self, model: yolo.Yolo, image_size: int = 352, score_threshold: float = 0.25,
                 iou_threshold: float = 0.45, threads: int | None = None, runtime: str = "torch"):
        if runtime not in RUNTIMES:
            raise ValueError(f"runtime: expected one of {', '.join(RUNTIMES)}, got {runtime!r}")
        if threads is not None and runtime == "torch":
            torch.set_num_threads(threads)
        self.model = yolo.fuse(model)
        self.image_size = image_size
        self.score_threshold, self.iou_threshold = score_threshold, iou_threshold
        self.runtime, self.threads = runtime, threads
        self._sessions = {}  # onnxruntime sessions by input (h, w)
        box_ops.input_size(260, 346, image_size)  # fails early on a size that is not a multiple of 32

    def __call__(self, sae_frames: np.ndarray) -> list[Boxes] | Boxes:
        """Detections of SAE frames (B, 2, H, W), or of one frame (2, H, W)."""
        frames = np.asarray(sae_frames, np.float32)
        single = frames.ndim == 3
        if single:
            frames = frames[None]
        if frames.ndim != 4 or frames.shape[1] != 2:
            raise ValueError(f"sae_frames: expected (2, H, W) or (B, 2, H, W) SAE frames, got shape {frames.shape}")
        results = self.detect(network_input(frames))
        return results[0] if single else results

    def detect(self, images: np.ndarray) -> list[Boxes]:
        """Detections of network-ready images (B, 3, H, W) in [0, 1], at their own size."""
        h, w = images.shape[2:]
        size = box_ops.input_size(h, w, self.image_size)
        batch, lbs = zip(*(box_ops.letterbox(image, size, fill=0.0) for image in images))
        x = np.stack(batch)
        if self.runtime == "onnxruntime":
            out = self._session(x.shape[2:]).run(None, {"images": x})[0]
        else:
            with torch.inference_mode():
                out = self.model(torch.from_numpy(x)).numpy()
        return [self._boxes(o, lb) for o, lb in zip(out, lbs)]

    def _session(self, hw: tuple[int, int]):
        if hw not in self._sessions:
            onnxruntime = extras.load("onnxruntime", __name__)
            options = onnxruntime.SessionOptions()
            if self.threads is not None:
                options.intra_op_num_threads = self.threads
            options.inter_op_num_threads = 1
            # Idle threads sleep instead of spinning: JAX runs between calls, and another process may.
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
            self._sessions[hw] = onnxruntime.InferenceSession(onnx_bytes(self.model, hw), options,
                                                              providers=["CPUExecutionProvider"])
        return self._sessions[hw]

    def _boxes(self, out: np.ndarray, lb: box_ops.Letterbox) -> Boxes:
        scores_all = out[:, 4:5] * out[:, 5:]
        label = scores_all.argmax(1)
        score = scores_all[np.arange(len(out)), label]
        cx, cy, w, h = out[:, 0], out[:, 1], out[:, 2], out[:, 3]
        xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
        candidates = np.flatnonzero(score >= self.score_threshold)
        keep = candidates[box_ops.nms(xyxy[candidates], score[candidates], self.score_threshold,
                                      self.iou_threshold)]
        return Boxes(lb.to_image(xyxy[keep]), score[keep], label[keep])
