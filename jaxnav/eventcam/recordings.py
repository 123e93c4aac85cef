"""Real event data: PEDRo samples and their labels, and AEDAT4 recordings, checked on reading and
turned into SAE frames by the same SAE code as the simulated events (`windows_of`, `last_window`).

A PEDRo sample is a `.npy` file holding an int64 (N, 4) array with columns t [us, absolute], x,
y, p (p in {0, 1}), and a label file of the same stem: YOLO text (class cx cy w h, normalised by
346 x 260) or VOC XML. A file that breaks that layout raises `EventFileError` naming the file.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ElementTree
from typing import NamedTuple

import numpy as np

from jaxnav import extras
from jaxnav.eventcam import sae
from jaxnav.eventcam.sae import HEIGHT, WIDTH


class EventFileError(ValueError):
    """An event or label file that cannot be read as the layout says; the message names it."""


class Box(NamedTuple):
    """A labelled box in pixels (x0, y0) top-left, (x1, y1) bottom-right."""

    label: str
    x0: float
    y0: float
    x1: float
    y1: float


def check_events(events: np.ndarray, source: str, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """`events` as an int64 (N, 4) t, x, y, p array, or EventFileError naming `source`."""
    if not isinstance(events, np.ndarray) or events.ndim != 2 or events.shape[1] != 4:
        shape = getattr(events, "shape", type(events).__name__)
        raise EventFileError(f"{source}: expected an (N, 4) array of t, x, y, p; got shape {shape}")
    if not np.issubdtype(events.dtype, np.integer):
        raise EventFileError(f"{source}: expected integer events (int64), got dtype {events.dtype}")
    events = events.astype(np.int64)
    t, x, y, p = events.T
    for name, values, high in (("x", x, width), ("y", y, height)):
        bad = (values < 0) | (values >= high)
        if bad.any():
            i = int(np.argmax(bad))
            raise EventFileError(f"{source}: {name} must lie in [0, {high}); event {i} has {name} = {values[i]}")
    bad = (p != 0) & (p != 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise EventFileError(f"{source}: p must be 0 or 1; event {i} has p = {p[i]}")
    if len(t) > 1 and (np.diff(t) < 0).any():
        i = int(np.argmax(np.diff(t) < 0)) + 1
        raise EventFileError(f"{source}: events must be sorted by time; event {i} is earlier than event {i - 1}")
    return events


def read_pedro_events(path: str | pathlib.Path) -> np.ndarray:
    """The int64 (N, 4) events of a PEDRo `.npy` sample (t absolute us, x, y, p)."""
    path = pathlib.Path(path)
    try:
        events = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise EventFileError(f"{path}: not a readable .npy array ({e})") from e
    return check_events(events, str(path))


def read_yolo_labels(path: str | pathlib.Path, width: int = WIDTH, height: int = HEIGHT) -> list[Box]:
    """Boxes of a YOLO label file: one `class cx cy w h` line per box, normalised by the image."""
    path = pathlib.Path(path)
    boxes = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        fields = line.split()
        try:
            label, (cx, cy, w, h) = fields[0], (float(v) for v in fields[1:])
        except ValueError as e:
            raise EventFileError(f"{path}:{number}: expected 'class cx cy w h', got {line!r}") from e
        if not all(0.0 <= v <= 1.0 for v in (cx, cy, w, h)):
            raise EventFileError(f"{path}:{number}: expected values normalised to [0, 1], got {line!r}")
        boxes.append(Box(label, (cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width, (cy + h / 2) * height))
    return boxes


def read_voc_labels(path: str | pathlib.Path) -> list[Box]:
    """Boxes of a VOC XML annotation (`object/name`, `object/bndbox/xmin..ymax`, in pixels)."""
    path = pathlib.Path(path)
    try:
        root = ElementTree.parse(path).getroot()
        return [Box(obj.findtext("name", "object"), *(float(obj.find("bndbox").findtext(k))
                                                       for k in ("xmin", "ymin", "xmax", "ymax")))
                for obj in root.iter("object")]
    except (ElementTree.ParseError, AttributeError, TypeError, ValueError) as e:
        raise EventFileError(f"{path}: not a VOC annotation with object/bndbox xmin, ymin, xmax, ymax ({e})") from e


def pedro_samples(root: str | pathlib.Path) -> list[tuple[pathlib.Path, pathlib.Path | None]]:
    """(events .npy, label file or None) for every sample under `root`, sorted by path.

    The label of `numpy/<split>/<stem>.npy` is, first found: `yolo/<split>/<stem>.txt`,
    `xml/<split>/<stem>.xml` (the PEDRo release's layout), a .txt or .xml of the same stem beside
    the .npy, or one of the same stem anywhere under `root` (YOLO text before VOC XML).
    """
    root = pathlib.Path(root)
    if not root.is_dir():
        raise EventFileError(f"{root}: not a directory")
    anywhere = {}
    for suffix in (".xml", ".txt"):  # YOLO text wins when both exist
        anywhere.update({p.stem: p for p in root.rglob(f"*{suffix}")})

    def label(path: pathlib.Path) -> pathlib.Path | None:
        parts = path.relative_to(root).parts
        candidates = []
        if "numpy" in parts:
            i = parts.index("numpy")
            split = pathlib.Path(*parts[i + 1:-1]) if len(parts) > i + 2 else pathlib.Path()
            base = root.joinpath(*parts[:i])
            candidates += [base / "yolo" / split / f"{path.stem}.txt", base / "xml" / split / f"{path.stem}.xml"]
        candidates += [path.with_suffix(".txt"), path.with_suffix(".xml")]
        return next((c for c in candidates if c.is_file()), anywhere.get(path.stem))

    return [(p, label(p)) for p in sorted(root.rglob("*.npy"))]


def read_labels(path: pathlib.Path) -> list[Box]:
    return read_voc_labels(path) if path.suffix == ".xml" else read_yolo_labels(path)


def read_aedat4(path: str | pathlib.Path, timeout_s: float | None = None) -> tuple[np.ndarray, tuple[int, int]]:
    """The events of an AEDAT4 recording's event stream: int64 (N, 4) t [us], x, y, p, and the
    sensor's (width, height). Read with dv-processing (iniVation's own library for its cameras'
    format: it reads and writes AEDAT4, so a round trip can be tested), in a process of its own
    that is stopped after `timeout_s` (default: 30 s + 2 s per MB): its reader can spin forever on
    a damaged file, which then ends in an `EventFileError` naming it."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise EventFileError(f"{path}: no such file")
    timeout_s = 30.0 + 2.0 * path.stat().st_size / 1e6 if timeout_s is None else timeout_s
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "events.npz"
        reader = pathlib.Path(__file__).with_name("_aedat4_reader.py")
        try:
            run = subprocess.run([sys.executable, str(reader), str(path), str(out)], capture_output=True, text=True,
                                 timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise EventFileError(f"{path}: the AEDAT4 reader did not finish within {timeout_s:.0f} s "
                                 f"(a damaged file?)") from None
        if run.returncode != 0:
            reason = (run.stderr.strip().splitlines() or [f"exit status {run.returncode}"])[-1]
            raise EventFileError(f"{path}: {reason}")
        with np.load(out) as saved:
            events, (width, height) = saved["events"], saved["size"].tolist()
    return check_events(events, str(path), width, height), (int(width), int(height))


def write_aedat4(path: str | pathlib.Path, events: np.ndarray, width: int = WIDTH, height: int = HEIGHT,
                 camera: str = "DAVIS346") -> None:
    """Writes int64 (N, 4) t [us], x, y, p events as an AEDAT4 event-only recording."""
    dv = extras.load("dv_processing", __name__)

    events = check_events(np.asarray(events), "write_aedat4: events", width, height)
    writer = dv.io.MonoCameraWriter(str(path), dv.io.MonoCameraWriter.EventOnlyConfig(camera, (width, height)))
    store = dv.EventStore()
    for t, x, y, p in events.tolist():
        store.push_back(t, x, y, bool(p))
    writer.writeEvents(store)
    del writer  # closes the file


def windows_of(events: np.ndarray, width: int, height: int, window_us: int = sae.WINDOW_US) -> np.ndarray:
    """Fixed-time SAE frames (F, 2, H, W) of consecutive windows over a recording's events."""
    if len(events) == 0:
        return np.zeros((0, 2, height, width), np.float32)
    t = events[:, 0] - events[0, 0]
    ends = np.arange(window_us, t[-1] + window_us, window_us)
    starts = np.searchsorted(t, ends - window_us, side="right")
    stops = np.searchsorted(t, ends, side="right")
    frames = []
    for end, a, b in zip(ends, starts, stops):
        chunk = events[a:b]
        capacity = 1 << max(10, int(np.ceil(np.log2(max(len(chunk), 1)))))  # few shapes, few compiles
        padded = sae.pad(t[a:b] - (end - window_us), chunk[:, 1], chunk[:, 2], chunk[:, 3], capacity)
        frames.append(np.asarray(sae.fixed_time_jit(padded, window_us, window_us, width=width, height=height)))
    return np.stack(frames)


def last_window(events: np.ndarray, width: int, height: int, window_us: int = sae.WINDOW_US) -> np.ndarray:
    """The SAE (2, H, W) of a sample's last `window_us` of events."""
    t = events[:, 0] - events[0, 0]
    return np.asarray(sae.fixed_time_jit(sae.pad(t, *events[:, 1:].T), int(t[-1]), window_us,
                                         width=width, height=height))
