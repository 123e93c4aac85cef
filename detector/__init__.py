"""detector: the torch side of the event camera. YOLOv5s on SAE frames (`yolo`, `loss`,
`metrics`, `boxes`, `detector.Detector`), its synthetic data set (`dataset`), training, card,
inference and benchmark, and its distillation into the training env's noise model (`distill`,
`noise_fit`). The JAX event camera it is trained on is `jaxnav.eventcam`."""
