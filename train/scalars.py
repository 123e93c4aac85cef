"""TensorBoard event files beside metrics.jsonl (tensorboardX): the same scalars, nested dicts as
"a/b". `tensorboard --logdir runs/` shows every run."""

from __future__ import annotations

import math
import pathlib


def flatten(row: dict, prefix: str = "") -> dict[str, float]:
    """The finite numbers of a (nested) metrics row, keyed "a/b"; booleans and text left out."""
    out = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "/"))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out[name] = float(value)
    return out


class Scalars:
    """Writes rows as TensorBoard scalars into `logdir` (nothing when `enabled` is False).

    Args:
      purge_step: on a resumed run, the step it resumes from: TensorBoard then drops the events
        the interrupted run wrote after it, so the curves join without a doubled stretch.
    """

    def __init__(self, logdir: str | pathlib.Path, enabled: bool = True, purge_step: int | None = None):
        self.writer = None
        if enabled:
            from tensorboardX import SummaryWriter

            self.writer = SummaryWriter(str(logdir), purge_step=purge_step)

    def add(self, row: dict, step: int, skip: tuple[str, ...] = ()) -> None:
        if self.writer is None:
            return
        for name, value in flatten(row).items():
            if name not in skip:
                self.writer.add_scalar(name, value, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
