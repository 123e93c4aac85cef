"""detector: the event camera (rendering, DVS pixels, SAE), real recordings (PEDRo, AEDAT4); the
YOLOv5s detector and its distillation are the next issues."""
