"""Reads an AEDAT4 recording's event stream in a process of its own (run as a script by
`jaxnav.eventcam.recordings.read_aedat4`, which kills it when it runs past its time: dv-processing
can spin forever on a damaged file). Usage: python _aedat4_reader.py IN.aedat4 OUT.npz"""

import sys

from jaxnav import extras

try:
    import dv_processing as dv
except ImportError as e:
    raise extras.missing(e, __name__) from None
import numpy as np


def main(path: str, out: str) -> None:
    try:
        recording = dv.io.MonoCameraRecording(path)
        if not recording.isEventStreamAvailable():
            sys.exit("the recording has no event stream")
        width, height = recording.getEventResolution()
        batches = []
        while (batch := recording.getNextEventBatch()) is not None:
            batches.append(batch.numpy())
    except RuntimeError as e:
        sys.exit(f"not a readable AEDAT4 file ({str(e).splitlines()[0]})")
    table = np.concatenate(batches) if batches else np.zeros(0, [("timestamp", "<i8"), ("x", "<i2"), ("y", "<i2"),
                                                                    ("polarity", "i1")])
    events = np.stack([table["timestamp"], table["x"], table["y"], table["polarity"]], 1).astype(np.int64)
    np.savez(out, events=events.reshape(-1, 4), size=np.array([width, height]))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
