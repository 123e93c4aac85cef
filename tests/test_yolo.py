"""detector.yolo, detector.loss and detector.metrics: the network's shape and upstream names, the
loss on hand-made cases and falling while it overfits, mAP against pycocotools."""

import numpy as np
import pytest
import torch

from detector import loss, metrics, yolo


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return yolo.Yolo()


def test_yolov5s_for_one_class_has_upstreams_parameter_count_and_names(model):
    assert yolo.num_parameters(model) == 7_022_326
    keys = list(model.state_dict())
    assert keys[0] == "model.0.conv.weight" and "model.0.bn.running_var" in keys
    assert "model.2.m.0.cv1.conv.weight" in keys and "model.9.cv2.conv.weight" in keys  # C3, SPPF
    assert "model.24.anchors" in keys and keys[-1] == "model.24.m.2.bias"
    assert model.state_dict()["model.24.m.0.weight"].shape == (18, 128, 1, 1)  # 3 anchors x (5 + 1), P3 width
    np.testing.assert_allclose(model.detect.stride, [8, 16, 32])
    np.testing.assert_allclose(model.detect.anchors[0] * 8, [[10, 13], [16, 30], [33, 23]])
    assert yolo.num_parameters(yolo.Yolo(yolo.VARIANTS["yolov5n"])) < 2_000_000


def test_output_shapes_in_training_and_eval(model):
    x = torch.rand(2, 3, 256, 352)
    model.train()
    raw = model(x)
    assert [tuple(r.shape) for r in raw] == [(2, 3, 32, 44, 6), (2, 3, 16, 22, 6), (2, 3, 8, 11, 6)]
    model.eval()
    with torch.no_grad():
        out = model(x)
    assert out.shape == (2, 3 * (32 * 44 + 16 * 22 + 8 * 11), 6)
    assert float(out[..., 4:].min()) >= 0 and float(out[..., 4:].max()) <= 1


def test_fused_batchnorm_gives_the_same_boxes(model):
    model.eval()
    x = torch.rand(1, 3, 256, 256)
    with torch.no_grad():
        for m in model.modules():  # non-trivial statistics, so the fold is exercised
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
        before = model(x)
        import copy

        fused = yolo.fuse(copy.deepcopy(model))
        after = fused(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    torch.testing.assert_close(after, before, rtol=1e-4, atol=1e-3)


def test_ciou_on_hand_made_boxes():
    a = torch.tensor([[5.0, 5.0, 2.0, 2.0], [5.0, 5.0, 2.0, 2.0], [0.0, 0.0, 2.0, 2.0]])
    b = torch.tensor([[5.0, 5.0, 2.0, 2.0], [6.0, 5.0, 2.0, 2.0], [4.0, 0.0, 2.0, 2.0]])
    ciou = loss.bbox_ciou(a, b)
    # identical: 1; shifted by half a width: IoU 1/3 minus centre distance^2 1 over the enclosing box's
    # diagonal^2 (3^2 + 2^2); apart: 0 minus 4^2 over (6^2 + 2^2)
    expected = torch.tensor([1.0, 1 / 3 - 1 / 13, 0.0 - 16 / 40])
    torch.testing.assert_close(ciou, expected, rtol=1e-5, atol=1e-5)


def test_assignment_uses_the_centre_cell_its_two_nearest_neighbours_and_matching_anchors():
    anchors = torch.tensor([[[1.0, 1.0], [2.0, 2.0], [10.0, 10.0]]])  # one level, in cells
    target = torch.tensor([[0, 0, 0.33, 0.41, 0.15, 0.15]])  # image 0, on a 10 x 10 grid: centre (3.3, 4.1), 1.5 cells
    ((b, a, gy, gx), box, anchor, cls), = loss.assign([(10, 10)], target, anchors, anchor_t=4.0)
    cells = sorted(set(zip(a.tolist(), gy.tolist(), gx.tolist())))
    # anchors 1 and 2 cells match (ratio 1.5 and 1.33 < 4), 10 does not (6.7); cells: own (4, 3), left (4, 2), up (3, 3)
    assert cells == [(0, 3, 3), (0, 4, 2), (0, 4, 3), (1, 3, 3), (1, 4, 2), (1, 4, 3)]
    own = (gy == 4) & (gx == 3)
    torch.testing.assert_close(box[own][0], torch.tensor([0.3, 0.1, 1.5, 1.5]), rtol=1e-5, atol=1e-5)
    left = (gy == 4) & (gx == 2)
    torch.testing.assert_close(box[left][0, :2], torch.tensor([1.3, 0.1]), rtol=1e-5, atol=1e-5)


def test_the_loss_falls_when_overfitting_a_handful_of_frames():
    torch.manual_seed(0)
    net = yolo.Yolo(yolo.VARIANTS["yolov5n"])
    net.train()
    x = torch.rand(4, 3, 128, 128) * 0.1
    targets = []
    for i in range(4):  # a bright person-shaped block in each image, its label
        cx, cy, w, h = 0.3 + 0.1 * i, 0.5, 0.15, 0.5
        x[i, :, int((cy - h / 2) * 128):int((cy + h / 2) * 128), int((cx - w / 2) * 128):int((cx + w / 2) * 128)] = 0.9
        targets.append([i, 0, cx, cy, w, h])
    targets = torch.tensor(targets)
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    gains = loss.LossGains().for_image(128, 1)
    history = []
    for _ in range(30):
        total, parts = loss.yolo_loss(net(x), targets, net.detect.anchors, gains)
        optimiser.zero_grad()
        total.backward()
        optimiser.step()
        history.append(float(total.detach()))
    assert history[-1] < 0.5 * history[0], history


def test_map_agrees_with_pycocotools():
    pycocotools = pytest.importorskip("pycocotools.cocoeval")
    from pycocotools.coco import COCO

    rng = np.random.default_rng(0)
    truths, predictions = [], []
    for _ in range(40):
        gt = []
        for _ in range(rng.integers(0, 3)):
            x0, y0 = rng.uniform(0, 250, 2)
            gt.append([x0, y0, x0 + rng.uniform(10, 90), y0 + rng.uniform(20, 150)])
        gt = np.asarray(gt).reshape(-1, 4)
        boxes = [g + rng.normal(0, 6, 4) for g in gt if rng.uniform() < 0.85]  # found, with some error
        boxes += [np.sort(rng.uniform(0, 340, 4).reshape(2, 2), 0).T.reshape(-1)[[0, 2, 1, 3]]
                  for _ in range(rng.integers(0, 3))]  # false positives
        boxes = np.asarray(boxes).reshape(-1, 4)
        truths.append(gt)
        predictions.append((boxes, rng.uniform(0.05, 1.0, len(boxes))))

    ours = metrics.evaluate(predictions, truths)

    def xywh(b):
        return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]

    coco = COCO()
    coco.dataset = {"images": [{"id": i, "width": 346, "height": 260} for i in range(len(truths))],
                    "categories": [{"id": 1, "name": "person"}],
                    "annotations": [{"id": k, "image_id": i, "category_id": 1, "bbox": xywh(b), "iscrowd": 0,
                                     "area": float((b[2] - b[0]) * (b[3] - b[1]))}
                                    for k, (i, b) in enumerate((i, b) for i, g in enumerate(truths) for b in g)]}
    coco.createIndex()
    detections = [{"image_id": i, "category_id": 1, "bbox": xywh(b), "score": float(s)}
                  for i, (boxes, scores) in enumerate(predictions) for b, s in zip(boxes, scores)]
    evaluation = pycocotools.COCOeval(coco, coco.loadRes(detections), "bbox")
    evaluation.evaluate()
    evaluation.accumulate()
    evaluation.summarize()
    assert ours["map"] == pytest.approx(evaluation.stats[0], abs=1e-6)
    assert ours["map50"] == pytest.approx(evaluation.stats[1], abs=1e-6)
    assert 0.05 < ours["map"] < ours["map50"] < 1.0  # a non-trivial case: some found, some missed
