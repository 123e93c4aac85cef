"""Detector latency: `python -m detector.bench [--weights W] [--sizes 256 352] [--threads 2]`.

Batch-1 latency of one 346 x 260 SAE frame through the network, letterboxed to each input size:
torch with BatchNorm folded into the convs, and the same network exported to ONNX (opset 17,
torch's TorchScript exporter) run by onnxruntime and by OpenCV's dnn module, where each is
installed. Median over `--repeats` runs after warm-up; pre- and post-processing apart (they are
numpy and take well under a millisecond). Without `--weights` a randomly initialised YOLOv5s is
timed: latency does not depend on the weights.
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time

import numpy as np
from jaxnav import extras

try:
    import torch
except ImportError as e:
    raise extras.missing(e, __name__) from None

from detector import boxes as box_ops
from detector import yolo
from detector.detector import onnx_bytes
from jaxnav import flags
from jaxnav.flags import integer, require


def _median_ms(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def bench(model: yolo.Yolo, sizes=(256, 352), threads: int = 2, repeats: int = 30, log=print) -> list[dict]:
    torch.set_num_threads(threads)
    model = yolo.fuse(model)
    rows = []
    for longest in sizes:
        h, w = box_ops.input_size(260, 346, longest)
        x = torch.rand(1, 3, h, w)
        with torch.inference_mode():
            rows.append({"runtime": "torch (BN fused)", "input": f"{w} x {h}",
                         "ms": _median_ms(lambda: model(x), repeats)})
        try:
            onnx = onnx_bytes(model, (h, w))
        except (ImportError, torch.onnx.OnnxExporterError) as e:
            log(f"ONNX export: {e} (pip install onnx onnxruntime)")
            continue
        try:
            import onnxruntime

            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = threads
            session = onnxruntime.InferenceSession(onnx, options, providers=["CPUExecutionProvider"])
            feed = {"images": x.numpy()}
            rows.append({"runtime": "onnxruntime", "input": f"{w} x {h}",
                         "ms": _median_ms(lambda: session.run(None, feed), repeats)})
        except ImportError:
            log("onnxruntime: not installed (pip install onnxruntime)")
        import cv2

        cv2.setNumThreads(threads)
        net = cv2.dnn.readNetFromONNX(np.frombuffer(onnx, np.uint8))
        blob = x.numpy()

        def run_cv2():
            net.setInput(blob)
            return net.forward()

        rows.append({"runtime": "cv2.dnn", "input": f"{w} x {h}", "ms": _median_ms(run_cv2, repeats)})
    for r in rows:
        log(f"{r['runtime']:<18} {r['input']:>10}  {r['ms']:7.1f} ms")
    return rows


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Settings of `python -m detector.bench` (each is a flag of the same name, `_` written `-`)."""

    weights: str = ""
    """A weights file; empty: a randomly initialised YOLOv5s (the same speed)."""
    sizes: tuple[int, ...] = (256, 352)
    """Network inputs' longest sides [px], multiples of 32."""
    threads: int = 2
    """CPU threads of torch, onnxruntime and OpenCV."""
    repeats: int = 30
    """Timed calls per runtime and size; the median is reported [ms]."""

    def __post_init__(self):
        for s in self.sizes:
            require("sizes", s, isinstance(s, int) and s >= 32 and s % 32 == 0, "multiples of 32")
        integer("threads", self.threads, 1)
        integer("repeats", self.repeats, 1)


def main(argv=None) -> None:
    args = flags.parse(BenchConfig, argv, "python -m detector.bench", __doc__.splitlines()[0])
    try:
        model = yolo.load_weights(args.weights) if args.weights else yolo.Yolo()
    except yolo.WeightsError as e:
        sys.exit(f"error: --weights: {e}")
    print(f"detector.bench: batch 1, one 346 x 260 frame, {args.threads} threads, median of {args.repeats}")
    bench(model.eval(), args.sizes, args.threads, args.repeats)


if __name__ == "__main__":
    main()
