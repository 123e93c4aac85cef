"""The detection-noise model's data and its fitting, which needs no torch: the shipped tables
(`yolov5s_sae.json`, loaded by `jaxnav.detection`) and their cards, `fit` (the one-person tables
from records: the records' schema, the fit, the validation) and `crowd_fit` (the crowd table,
`python -m jaxnav.noise.crowd_fit`). Making the records runs the YOLOv5s: `detector.distill`,
`eval.record`."""
