"""SAE (paper Eq. 1) against a slow reference, and the PEDRo reader on files written here."""

import numpy as np
import pytest

from detector import recordings, sae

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


def _write_sample(directory, stem, events):
    directory.mkdir(parents=True, exist_ok=True)
    np.save(directory / f"{stem}.npy", events)


def test_pedro_reader_on_a_sample_in_that_layout(tmp_path):
    rng = np.random.default_rng(0)
    t0 = 1_650_000_000_000_000  # absolute microseconds, as PEDRo stores them
    t, x, y, p = np.sort(rng.integers(0, 10_000, 500)) + t0, rng.integers(0, 346, 500), rng.integers(0, 260, 500), rng.integers(0, 2, 500)
    _write_sample(tmp_path / "numpy" / "train", "frame_0001", np.stack([t, x, y, p], 1).astype(np.int64))
    (tmp_path / "yolo" / "train").mkdir(parents=True)
    (tmp_path / "yolo" / "train" / "frame_0001.txt").write_text("0 0.5 0.5 0.2 0.4\n")
    _write_sample(tmp_path / "numpy" / "train", "frame_0002", np.stack([t, x, y, p], 1).astype(np.int64))
    (tmp_path / "xml").mkdir()
    (tmp_path / "xml" / "frame_0002.xml").write_text(
        "<annotation><object><name>person</name><bndbox><xmin>10</xmin><ymin>20</ymin>"
        "<xmax>110</xmax><ymax>220</ymax></bndbox></object></annotation>")

    samples = recordings.pedro_samples(tmp_path)
    assert [(s.name, lab.name) for s, lab in samples] == [("frame_0001.npy", "frame_0001.txt"),
                                                          ("frame_0002.npy", "frame_0002.xml")]
    events = recordings.read_pedro_events(samples[0][0])
    assert events.dtype == np.int64 and events.shape == (500, 4)
    (box,) = recordings.read_labels(samples[0][1])
    assert box == recordings.Box("0", 0.4 * 346, 0.3 * 260, 0.6 * 346, 0.7 * 260)
    assert recordings.read_labels(samples[1][1]) == [recordings.Box("person", 10, 20, 110, 220)]
    rel = events[:, 0] - events[0, 0]
    image = np.asarray(sae.fixed_time_jit(sae.pad(rel, *events[:, 1:].T), int(rel[-1])))
    assert image.shape == (2, 260, 346) and image.max() <= 255.0 and (image > 0).any()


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
