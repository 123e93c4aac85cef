"""detector: the torch side of the event camera. YOLOv5s on SAE frames (`yolo`, `loss`,
`metrics`, `boxes`, `detector.Detector`), its synthetic data set (`dataset`), training, card,
inference and benchmark, and the records of its distillation into the training env's noise model
(`distill`; the fit itself, which needs no torch, is `jaxnav.noise.fit`). The JAX event camera it
is trained on is `jaxnav.eventcam`. The modules that run torch or OpenCV need the `detector`
extra and say so in one line without it."""

RUNTIMES = ("torch", "onnxruntime")  # what runs the network (detector.detector.Detector)


class WeightsError(ValueError):
    """A weights file that is missing, unreadable or not for this network; the message names it."""
