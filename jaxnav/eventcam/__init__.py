"""The event camera, a sensor of the world like the LIDAR: the DAVIS346 view rendered in JAX
(`render`), ESIM / v2e pixels that turn it into events (`dvs`), the SAE of a window (paper Eq. 1,
`sae`), and one pipeline from a scene-at-time function to SAE frames (`camera`). Real recordings
(PEDRo, AEDAT4) go through the same SAE code (`recordings`). `python -m jaxnav.eventcam` renders
a demo, converts recordings and times the camera.
"""

from jaxnav.eventcam.camera import (HISTORIES, SUBFRAMES, WARMUP, WINDOW_US, WINDOWS, Camera, Person, Scene, SceneAt,
                                    Shot, batched, count_window, make_camera, one_after_another, scene_of)

__all__ = ["Camera", "HISTORIES", "Person", "SUBFRAMES", "Scene", "SceneAt", "Shot", "WARMUP", "WINDOWS", "WINDOW_US",
           "batched", "count_window", "make_camera", "one_after_another", "scene_of"]
