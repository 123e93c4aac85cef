import numpy as np
import pytest

from detector import boxes


def test_input_size_is_a_multiple_of_32_of_the_longest_side():
    assert boxes.input_size(260, 346, 352) == (288, 352)
    assert boxes.input_size(260, 346, 256) == (192, 256)
    with pytest.raises(ValueError, match="multiple of 32"):
        boxes.input_size(260, 346, 300)


@pytest.mark.parametrize("size", [(288, 352), (224, 256), (640, 640)])
def test_letterbox_maps_boxes_there_and_back_exactly(size):
    image = np.zeros((3, 260, 346), np.float32)
    image[:, 100:200, 50:80] = 1.0  # a bright block: where it lands tells where the box must go
    out, lb = boxes.letterbox(image, size, fill=0.5)
    assert out.shape == (3,) + size
    box = np.array([[50.0, 100.0, 80.0, 200.0]])
    there = lb.to_input(box)
    x0, y0, x1, y1 = there[0]
    bright = np.argwhere(out[0] > 0.75)
    assert abs(bright[:, 1].min() - x0) <= 1 and abs(bright[:, 1].max() + 1 - x1) <= 1
    assert abs(bright[:, 0].min() - y0) <= 1 and abs(bright[:, 0].max() + 1 - y1) <= 1
    np.testing.assert_allclose(lb.to_image(there), box, atol=1e-9)
    assert out[0, 0, 0] == 0.5 or lb.pad_x == lb.pad_y == 0  # padding fill
    with pytest.raises(ValueError, match="multiples of 32"):
        boxes.letterbox(image, (260, 346))


def test_nms_keeps_the_best_of_overlapping_boxes():
    b = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 10.5]], np.float32)
    s = np.array([0.6, 0.9, 0.8, 0.1])
    np.testing.assert_array_equal(boxes.nms(b, s), [1, 2])  # 0 overlaps 1 (IoU 0.68); 3 is below 0.25
    np.testing.assert_array_equal(boxes.nms(b, s, iou_threshold=0.7), [1, 2, 0])
    assert len(boxes.nms(np.zeros((0, 4)), np.zeros(0))) == 0
