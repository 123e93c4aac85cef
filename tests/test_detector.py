"""The detector's data set command, its training run (resume, bad labels), weights files and the
`Detector` API."""

import json

import numpy as np
import pytest
import torch

from detector import dataset, yolo
from detector import train as detector_train
from detector.detector import Detector


ON_DATA = pytest.mark.xdist_group("sae-data")  # the tests that read `data`: one worker makes it once (13 s)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "sae"
    dataset.main(["--out", str(out), "--images", "24", "--seed", "3"])
    return out


@ON_DATA
def test_the_dataset_command_writes_the_ultralytics_layout(data):
    manifest = json.loads((data / "manifest.json").read_text())
    frames = manifest["frames"]
    assert len(frames) == 24 and sum(manifest["splits"].values()) == 24
    for f in frames:
        image = data / "images" / f["split"] / f"{f['name']}.png"
        label = (data / "labels" / f["split"] / f"{f['name']}.txt").read_text().split()
        assert image.is_file()
        if f["box"] is None:
            assert label == []
        else:
            cls, cx, cy, w, h = (float(v) for v in label)
            assert cls == 0 and 0 < w <= 1 and 0 < h <= 1
            eps = 1e-6  # the label lies inside the image
            assert -eps <= cx - w / 2 and cx + w / 2 <= 1 + eps and -eps <= cy - h / 2 and cy + h / 2 <= 1 + eps
            x0, y0, x1, y1 = f["box"]
            assert abs(cx * 346 - (x0 + x1) / 2) < 0.01 and abs(w * 346 - (x1 - x0)) < 0.01
    by_clip = {}
    for f in frames:
        by_clip.setdefault(f["clip_seed"], set()).add(f["split"])
    assert all(len(splits) == 1 for splits in by_clip.values())  # no clip in two splits
    assert all(dataset.split_of(seed) == splits.pop() for seed, splits in by_clip.items())
    assert (data / "data.yaml").read_text().splitlines()[-1].strip() == "0: person"


@ON_DATA
def test_the_dataset_command_refuses_to_overwrite(data, capsys):
    with pytest.raises(SystemExit):
        dataset.main(["--out", str(data), "--images", "2"])
    assert "holds a data set already" in capsys.readouterr().err


def test_a_clip_with_the_person_ahead_is_labelled_with_the_renderers_box():
    for seed in range(40):
        clip = dataset.draw_clip(seed, 1)
        if abs(clip.conditions["bearing_rad"]) < 0.3 and clip.conditions["distance_m"] < 4:
            break
    from jaxnav.env import make_env

    run = dataset.make_clip_renderer(make_env().params, 1)[clip.preset]
    import jax

    images, boxes, body, in_box = (np.asarray(x) for x in run(
        clip.segments, clip.circles, clip.view, clip.look, clip.pose, clip.robot_vel, clip.person_xy,
        clip.person_heading, clip.person_speed, jax.random.key(seed)))
    assert images.shape == (1, 2, 260, 346)
    x0, y0, x1, y1 = boxes[0]
    assert 0 <= x0 < x1 <= 346 and 0 <= y0 < y1 <= 260
    assert 0.5 * body[0] <= x1 - x0 <= 1.6 * body[0]  # the figure is about as wide as the jaxnav body
    assert dataset.label_of(boxes[0], body[0]) is not None
    assert dataset.label_of(np.array([-1.0, -1, -1, -1]), body[0]) is None
    assert dataset.label_of(np.array([0.0, 10, 0.3 * body[0], 100]), body[0]) is None  # less than half seen


def test_a_crowd_data_set_labels_every_person_and_leaves_the_clips_otherwise_alone(tmp_path):
    for seed in range(5):  # the crowd is drawn after everything else: the clip is the same otherwise
        alone, crowded = dataset.draw_clip(seed, 2), dataset.draw_clip(seed, 2, crowd=3)
        assert alone.others is None and crowded.others[0].shape == (3, 2)
        assert {k: v for k, v in crowded.conditions.items() if k != "others"} == alone.conditions
        np.testing.assert_array_equal(alone.person_xy, crowded.person_xy)
        assert 1 <= crowded.conditions["others"] <= 3
    manifest = dataset.write(tmp_path / "crowd", 8, 2, 0, log=lambda line: None, crowd=3)
    assert manifest["command"].endswith("--crowd 3")
    for f in manifest["frames"]:
        lines = (tmp_path / "crowd" / "labels" / f["split"] / f"{f['name']}.txt").read_text().splitlines()
        assert len(lines) == (f["box"] is not None) + len(f["others"])
    assert sum(len(f["others"]) for f in manifest["frames"]) >= 2  # others seen and labelled


def _tiny(data, out, **changes):
    settings = dict(data=str(data), out=str(out), variant="yolov5n", image_size=64, epochs=2, batch_size=4,
                    warmup_epochs=0.5)
    return detector_train.TrainConfig(**{**settings, **changes})


@ON_DATA
def test_training_resumes_where_it_stopped_and_writes_loadable_weights(data, tmp_path):
    config = _tiny(data, tmp_path / "run", epochs=1)
    detector_train.train(config, log=lambda line: None)
    with pytest.raises(detector_train.DataError, match="holds a run already"):
        detector_train.train(config, log=lambda line: None)
    with pytest.raises(detector_train.DataError, match="epochs is 2 here but 1"):
        detector_train.train(_tiny(data, tmp_path / "run", resume=True), log=lambda line: None)
    said = []
    detector_train.train(_tiny(data, tmp_path / "run", epochs=1, resume=True), log=said.append)
    assert said[-1].startswith("resumed") and "after epoch 1" in said[-1]  # nothing left to do
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1] and np.isfinite(rows[0]["box_loss"])
    model = yolo.load_weights(tmp_path / "run" / "best.pt", expect_classes=("person",))
    assert model.config.width == 0.25 and not model.training


@ON_DATA
def test_training_can_start_from_weights(data, tmp_path):
    detector_train.train(_tiny(data, tmp_path / "first", epochs=1), log=lambda line: None)
    weights = tmp_path / "first" / "best.pt"
    with pytest.raises(detector_train.DataError, match="init: .* width 0.25 .* expected --variant yolov5s"):
        detector_train.train(_tiny(data, tmp_path / "wrong", variant="yolov5s", init=str(weights)),
                             log=lambda line: None)
    said = []
    detector_train.train(_tiny(data, tmp_path / "again", epochs=1, warmup_epochs=0, lr0=1e-9, init=str(weights)),
                         log=said.append)
    assert f"starting from the weights in {weights}" in said
    trained = torch.load(tmp_path / "again" / "last.pt", weights_only=True)["model"]
    start = yolo.load_weights(weights).state_dict()
    convs = [k for k in start if k.endswith("conv.weight")]
    assert len(convs) > 50  # with a learning rate of 1e-9 the weights stay where they started
    assert all(torch.allclose(trained[k], start[k], atol=1e-6) for k in convs)


@ON_DATA
def test_training_on_several_data_sets_takes_their_union(data, tmp_path):
    counts = json.loads((data / "manifest.json").read_text())["splits"]
    missing = tmp_path / "nowhere"
    with pytest.raises(detector_train.DataError, match=f"{missing / 'images' / 'train'}: no .png images"):
        detector_train.train(_tiny(f"{data},{missing}", tmp_path / "none", epochs=1), log=lambda line: None)
    assert not (tmp_path / "none").exists()  # refused before any work
    said = []

    def first_line_only(line):  # the union is counted before training starts
        said.append(line)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        detector_train.train(_tiny(f"{data},{data}", tmp_path / "both", epochs=1, warmup_epochs=0), log=first_line_only)
    assert said[0].startswith(f"detector.train: {2 * counts['train']} training and {2 * counts['val']} validation "
                              f"frames from {data},{data}")


@ON_DATA
def test_a_bad_label_is_reported_by_file_before_training(data, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    label = sorted((copy / "labels" / "train").glob("*.txt"))[0]
    label.write_text("0 0.5 0.5 1.4 0.2\n")
    with pytest.raises(detector_train.DataError, match=f"{label.name}:1: expected '0 cx cy w h'"):
        detector_train.train(_tiny(copy, tmp_path / "out"), log=lambda line: None)
    label.unlink()
    with pytest.raises(detector_train.DataError, match=f"{label.name}: missing"):
        detector_train.train(_tiny(copy, tmp_path / "out"), log=lambda line: None)
    assert not (tmp_path / "out").exists()  # nothing was started


def test_weights_files_round_trip_and_bad_ones_are_named(tmp_path):
    torch.manual_seed(0)
    model = yolo.Yolo(yolo.VARIANTS["yolov5n"]).eval()
    yolo.save_weights(model, tmp_path / "w.pt")
    back = yolo.load_weights(tmp_path / "w.pt")
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(back(x), model(x), rtol=2e-2, atol=2e-2)  # fp16 on disk
    torch.save(model.state_dict(), tmp_path / "upstream.pt")  # a plain state_dict, as upstream's
    assert yolo.load_weights(tmp_path / "upstream.pt").config.width == 0.25
    with pytest.raises(yolo.WeightsError, match="nowhere.pt: no such weights file"):
        yolo.load_weights(tmp_path / "nowhere.pt")
    (tmp_path / "cut.pt").write_bytes((tmp_path / "w.pt").read_bytes()[:1000])
    with pytest.raises(yolo.WeightsError, match="cut.pt: not a readable torch weights file"):
        yolo.load_weights(tmp_path / "cut.pt")
    torch.save({"fc.weight": torch.zeros(2, 2)}, tmp_path / "foreign.pt")
    with pytest.raises(yolo.WeightsError, match="foreign.pt: expected YOLOv5 weights"):
        yolo.load_weights(tmp_path / "foreign.pt")
    with pytest.raises(yolo.WeightsError, match=r"classes \['person'\], expected \['car', 'person'\]"):
        yolo.load_weights(tmp_path / "w.pt", expect_classes=("car", "person"))


def test_detector_takes_one_frame_or_a_batch():
    torch.manual_seed(0)
    detector = Detector(yolo.Yolo(yolo.VARIANTS["yolov5n"]), image_size=128, score_threshold=0.0)
    frames = np.random.default_rng(0).uniform(0, 255, (2, 2, 260, 346)).astype(np.float32)
    batch = detector(frames)
    one = detector(frames[0])
    assert len(batch) == 2 and one.xyxy.shape[1] == 4 and len(one.xyxy) == len(one.score) == len(one.label)
    np.testing.assert_allclose(one.xyxy, batch[0].xyxy, rtol=1e-4, atol=1e-3)
    assert (np.diff(one.score) <= 0).all()  # best first
    with pytest.raises(ValueError, match=r"sae_frames: expected \(2, H, W\)"):
        detector(frames[:, :1])  # one polarity only


def test_onnxruntime_gives_the_same_boxes_as_torch():
    pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    model = yolo.Yolo(yolo.VARIANTS["yolov5n"])
    frames = np.random.default_rng(0).uniform(0, 255, (3, 2, 260, 346)).astype(np.float32)
    torch_boxes = Detector(model, image_size=128, score_threshold=0.0)(frames)
    onnx = Detector(model, image_size=128, score_threshold=0.0, threads=1, runtime="onnxruntime")
    for a, b in zip(torch_boxes, onnx(frames)):
        assert len(a.score) > 10 and len(a.score) == len(b.score)
        np.testing.assert_allclose(b.xyxy, a.xyxy, atol=1e-2)
        np.testing.assert_allclose(b.score, a.score, atol=1e-4)
    assert len(onnx(frames[:1])) == 1  # the batch axis is dynamic
    with pytest.raises(ValueError, match="runtime: expected one of torch, onnxruntime"):
        Detector(model, runtime="tensorrt")


@ON_DATA
def test_the_card_counts_every_test_frame_once(data, tmp_path):
    from detector import card

    torch.manual_seed(0)
    detector = Detector(yolo.Yolo(yolo.VARIANTS["yolov5n"]), image_size=128, score_threshold=0.001)
    c = card.card(detector, data, "train")
    assert c["frames"] == c["with_person"] + c["empty"] == 16
    for table in ("recall_by_distance_m", "recall_by_bearing", "recall_by_events_in_box"):
        assert sum(b["frames"] for b in c[table]) == c["with_person"], table
    assert c["all_labelled"]["truths"] == c["with_person"]
    assert "false positives per empty frame" in card.format_card(c)


@ON_DATA
def test_infer_draws_boxes_on_an_sae_png_and_a_pedro_sample(data, tmp_path, capsys):
    from detector import infer

    weights = tmp_path / "w.pt"
    torch.manual_seed(0)
    yolo.save_weights(yolo.Yolo(yolo.VARIANTS["yolov5n"]), weights)
    png = sorted((data / "images" / "train").glob("*.png"))[0]
    infer.main([str(png), "--weights", str(weights), "--out", str(tmp_path / "a"), "--image-size", "128"])
    assert "1 frame(s)" in capsys.readouterr().out and len(list((tmp_path / "a").glob("*.png"))) == 1
    events = np.array([[1_000_000 + 100 * i, 10 + i % 300, 20 + i % 200, i % 2] for i in range(3000)], np.int64)
    np.save(tmp_path / "sample.npy", events)
    infer.main([str(tmp_path / "sample.npy"), "--weights", str(weights), "--out", str(tmp_path / "b"),
                "--image-size", "128"])
    assert len(list((tmp_path / "b").glob("sample_*.png"))) == 1
    with pytest.raises(SystemExit, match="nowhere.pt: no such weights file"):
        infer.main([str(png), "--weights", str(tmp_path / "nowhere.pt")])


def test_bench_times_torch_onnxruntime_and_cv2(capsys):
    pytest.importorskip("onnxruntime")
    from detector import bench

    torch.manual_seed(0)
    rows = bench.bench(yolo.Yolo(yolo.VARIANTS["yolov5n"]).eval(), sizes=(64,), repeats=2, log=lambda line: None)
    assert [r["runtime"] for r in rows] == ["torch (BN fused)", "onnxruntime", "cv2.dnn"]
    assert all(r["ms"] > 0 and r["input"] == "64 x 64" for r in rows)


def test_the_shipped_weights_find_a_person_2_m_ahead():
    """A freshly rendered clip (the paper map, clean preset, the person 2 m ahead crossing the
    view at 1 m/s): the shipped detector's best box overlaps the renderer's with IoU >= 0.5."""
    import jax

    from detector import infer, metrics
    from jaxnav.env import make_env

    if not infer.WEIGHTS.is_file():
        pytest.skip("no shipped weights yet")
    paper = next(c for c in map(lambda s: dataset.draw_clip(s, 1), range(100)) if c.conditions["scene"] == "paper")
    clip = paper._replace(  # in the top corridor, facing +x; the person walks across the view
        pose=np.array([10.5, 10.5, 0.0], np.float32), robot_vel=np.zeros(2, np.float32),
        person_xy=np.array([12.5, 10.6], np.float32), person_heading=float(np.pi / 2), person_speed=1.0,
        preset="clean", look=dataset.render.Look(), view=dataset.render.View())
    run = dataset.make_clip_renderer(make_env().params, 1)["clean"]
    images, boxes, body, _ = (np.asarray(x) for x in run(
        clip.segments, clip.circles, clip.view, clip.look, clip.pose, clip.robot_vel, clip.person_xy,
        clip.person_heading, clip.person_speed, jax.random.key(0)))
    assert dataset.label_of(boxes[0], body[0]) is not None
    for runtime in ("torch", "onnxruntime"):
        found = Detector(yolo.load_weights(infer.WEIGHTS), image_size=256, runtime=runtime)(images[0])
        assert len(found.xyxy) >= 1
        assert metrics.box_iou(found.xyxy[:1], boxes[:1]).max() >= 0.5, (runtime, found.xyxy[:3], boxes[0])

