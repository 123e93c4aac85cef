"""SAE (paper Eq. 1) against a slow reference, and the PEDRo reader on files written here."""

import numpy as np
import pytest

from jaxnav.eventcam import recordings, sae

W, H = 40, 30  # small frames: the reference loops over every event


def _random_events(rng, n, t_max=30_000):
    t = np.sort(rng.integers(0, t_max, n))
    return t, rng.integers(0, W, n), rng.integers(0, H, n), rng.integers(0, 2, n)


def _reference(t, x, y, p, keep, t_init, dt):
    image = np.zeros((2, H, W))
    for i in np.flatnonzero(keep):  # in time order: the last event of a pixel wins
        image[p[i], y[i], x[i]] = 255.0 * (t[i] - t_init) / dt if dt > 0 else 255.0
    return image


@pytest.mark.parametrize("seed", [0, 1])
def test_fixed_time_window_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    t, x, y, p = _random_events(rng, 3000)
    events = sae.pad(t, x, y, p, length=4096)
    for t_now, dt in ((20_000, 10_000), (29_999, 10_000), (5_000, 2_500)):
        keep = (t > t_now - dt) & (t <= t_now)
        got = np.asarray(sae.fixed_time_jit(events, t_now, dt, width=W, height=H))
        np.testing.assert_allclose(got, _reference(t, x, y, p, keep, t_now - dt, dt), atol=1e-3)
        assert got.max() <= 255.0 and (got[:, :, :] > 0).sum() == (_reference(t, x, y, p, keep, t_now - dt, dt) > 0).sum()


@pytest.mark.parametrize("count", [1, 50, 700, 5000])
def test_fixed_count_window_matches_the_reference(count):
    rng = np.random.default_rng(count)
    t, x, y, p = _random_events(rng, 3000)
    events = sae.pad(t, x, y, p, length=3500)
    t_now = 25_000
    eligible = np.flatnonzero(t <= t_now)
    chosen = eligible[-count:]
    keep = np.zeros(len(t), bool)
    keep[chosen] = True
    t_init, dt = t[chosen[0]], t[chosen[-1]] - t[chosen[0]]
    got = np.asarray(sae.fixed_count_jit(events, t_now, count, width=W, height=H))
    np.testing.assert_allclose(got, _reference(t, x, y, p, keep, t_init, dt), atol=1e-3)


def test_composite_and_detector_input():
    image = np.zeros((2, H, W), np.float32)
    image[1, 3, 4], image[0, 3, 4], image[0, 5, 6] = 200.0, 100.0, 255.0
    gray = np.asarray(sae.composite(image))
    assert gray[3, 4] == 150.0 and gray[5, 6] == 127.5 and gray.sum() == 277.5
    tensor = np.asarray(sae.detector_input(image))
    assert tensor.shape == (3, H, W) and np.allclose(tensor[2], gray / 255.0)


def test_pad_rejects_absolute_times():
    with pytest.raises(ValueError, match="relative|origin"):
        sae.pad(np.array([1_600_000_000_000_000]), [0], [0], [1])


VOC = """<annotation>
\t<folder>train</folder>
\t<filename>{stem}.png</filename>
\t<source>
\t\t<database>Unknown</database>
\t</source>
\t<size>
\t\t<width>346</width>
\t\t<height>260</height>
\t\t<depth>3</depth>
\t</size>
\t<segmented>0</segmented>
\t<object>
\t\t<name>person</name>
\t\t<pose>Unspecified</pose>
\t\t<truncated>0</truncated>
\t\t<difficult>0</difficult>
\t\t<bndbox>
\t\t\t<xmin>{x0}</xmin>
\t\t\t<ymin>{y0}</ymin>
\t\t\t<xmax>{x1}</xmax>
\t\t\t<ymax>{y1}</ymax>
\t\t</bndbox>
\t</object>
</annotation>
"""


def _write_pedro(root, split, stem, events, box):
    """A sample as the PEDRo release lays it out: numpy/<split>/<stem>.npy (int64 t [us, absolute],
    x, y, p), xml/<split>/<stem>.xml (VOC, as labelImg writes it) and yolo/<split>/<stem>.txt."""
    for folder in ("numpy", "xml", "yolo"):
        (root / folder / split).mkdir(parents=True, exist_ok=True)
    np.save(root / "numpy" / split / f"{stem}.npy", events)
    x0, y0, x1, y1 = box
    (root / "xml" / split / f"{stem}.xml").write_text(VOC.format(stem=stem, x0=x0, y0=y0, x1=x1, y1=y1))
    cx, cy, w, h = (x0 + x1) / 2 / 346, (y0 + y1) / 2 / 260, (x1 - x0) / 346, (y1 - y0) / 260
    (root / "yolo" / split / f"{stem}.txt").write_text(f"0 {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}\n")


def test_pedro_reader_on_samples_in_the_release_layout(tmp_path):
    from jaxnav.eventcam.recordings import last_window

    t0 = 1_650_000_000_000_000  # absolute microseconds
    # The last event is at t0 + 30 ms; the last 10 ms window starts at t0 + 20 ms.
    events = np.array([[t0, 5, 5, 1], [t0 + 21_000, 10, 20, 1], [t0 + 25_000, 10, 20, 0],
                       [t0 + 27_500, 40, 30, 1], [t0 + 30_000, 100, 200, 0]], np.int64)
    _write_pedro(tmp_path, "train", "frame_0001", events, (10, 20, 110, 220))
    _write_pedro(tmp_path, "val", "frame_0001", events, (200, 40, 260, 250))  # the same name in another split

    samples = recordings.pedro_samples(tmp_path)
    assert [(s.relative_to(tmp_path).as_posix(), lab.relative_to(tmp_path).as_posix()) for s, lab in samples] == [
        ("numpy/train/frame_0001.npy", "yolo/train/frame_0001.txt"),
        ("numpy/val/frame_0001.npy", "yolo/val/frame_0001.txt")]
    read = recordings.read_pedro_events(samples[0][0])
    np.testing.assert_array_equal(read, events)
    (box,) = recordings.read_labels(samples[0][1])
    assert box.label == "0" and np.allclose(box[1:], (10, 20, 110, 220), atol=1e-3)
    assert recordings.read_voc_labels(tmp_path / "xml" / "val" / "frame_0001.xml") == [
        recordings.Box("person", 200, 40, 260, 250)]
    (box,) = recordings.read_labels(samples[1][1])
    assert np.allclose(box[1:], (200, 40, 260, 250), atol=1e-3)
    image = last_window(read, 346, 260)  # (2, H, W): OFF, ON; 255 (t - t_init) / 10 ms
    assert image[1, 20, 10] == pytest.approx(255 * 0.1) and image[0, 20, 10] == pytest.approx(255 * 0.5)
    assert image[1, 30, 40] == pytest.approx(255 * 0.75) and image[0, 200, 100] == pytest.approx(255.0)
    assert image[1, 5, 5] == 0.0 and np.count_nonzero(image) == 4  # the first event is 30 ms old


@pytest.mark.parametrize("events, match", [
    (np.zeros((5, 3), np.int64), r"expected an \(N, 4\) array"),
    (np.zeros((5, 4), np.float64), "expected integer events"),
    (np.array([[0, 346, 0, 1]]), r"x must lie in \[0, 346\); event 0"),
    (np.array([[0, 0, 0, 1], [1, 0, -1, 1]]), r"y must lie in \[0, 260\); event 1"),
    (np.array([[0, 0, 0, 2]]), "p must be 0 or 1"),
    (np.array([[5, 0, 0, 1], [4, 0, 0, 1]]), "events must be sorted by time; event 1"),
])
def test_malformed_event_files_are_reported_by_name(tmp_path, events, match):
    path = tmp_path / "bad.npy"
    np.save(path, events)
    with pytest.raises(recordings.EventFileError, match=f"bad.npy: {match}"):
        recordings.read_pedro_events(path)


def test_unreadable_files_are_reported_by_name(tmp_path):
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(recordings.EventFileError, match="junk.npy: not a readable"):
        recordings.read_pedro_events(tmp_path / "junk.npy")
    (tmp_path / "bad.txt").write_text("0 0.5 0.5 wide 0.1\n")
    with pytest.raises(recordings.EventFileError, match=r"bad.txt:1: expected 'class cx cy w h'"):
        recordings.read_yolo_labels(tmp_path / "bad.txt")
    (tmp_path / "bad.xml").write_text("<annotation><object><name>p</name></object></annotation>")
    with pytest.raises(recordings.EventFileError, match="bad.xml: not a VOC annotation"):
        recordings.read_voc_labels(tmp_path / "bad.xml")
