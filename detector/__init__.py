"""detector: event simulation, SAE frames and the YOLOv5s detector (issues to come; nothing here yet)."""
