"""eval: the controllers with the real YOLOv5s in the loop (`python -m eval`): the camera's motion
adapter for 10 Hz steps, the closed loop, the paper's Table 2, trajectories, time series, videos,
the noise model's fidelity, and `python -m eval.history` (the SAE's history shortcut against the
full DVS simulation)."""
