"""Detection quality as COCO computes it (pycocotools' COCOeval, one class, area 'all').

Per image the detections (at most `max_dets`, best first) are matched greedily to the unmatched
ground-truth box of highest IoU at or above each threshold; over the whole set, precision is made
monotone and read at 101 recall points; AP is their mean; mAP@0.5:0.95 averages AP over the IoU
thresholds 0.50, 0.55, ..., 0.95. Precision and recall are also given at the score that maximises
F1 at IoU 0.5 (what upstream YOLOv5's validation prints).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of boxes (N, 4) and (M, 4), each x0, y0, x1, y1 [px]."""
    a, b = np.asarray(a, np.float64).reshape(-1, 4), np.asarray(b, np.float64).reshape(-1, 4)
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _match(boxes, scores, truths, max_dets: int):
    """Per detection (best first): its score and whether it is a true positive at each threshold."""
    order = np.argsort(-np.asarray(scores), kind="mergesort")[:max_dets]
    boxes, scores = np.asarray(boxes).reshape(-1, 4)[order], np.asarray(scores)[order]
    iou = box_iou(boxes, truths)
    hits = np.zeros((len(IOU_THRESHOLDS), len(boxes)), bool)
    for t, threshold in enumerate(IOU_THRESHOLDS):
        taken = np.zeros(len(truths), bool)
        for d in range(len(boxes)):
            candidates = np.where(taken, -1.0, iou[d]) if len(truths) else np.zeros(0)
            if len(candidates) and candidates.max() >= threshold:
                g = int(np.argmax(candidates))
                taken[g] = hits[t, d] = True
    return scores, hits


def evaluate(predictions: Sequence[tuple[np.ndarray, np.ndarray]], truths: Sequence[np.ndarray],
             max_dets: int = 100) -> dict:
    """COCO mAP of one class.

    Args:
      predictions: per image, (boxes (N, 4) x0, y0, x1, y1 [px], scores (N,)).
      truths: per image, ground-truth boxes (M, 4), same layout.
    Returns:
      dict: map50, map (0.5:0.95), precision and recall at the best-F1 score (IoU 0.5), and the
      number of ground-truth boxes (`truths`) and images. With no ground truth the APs are -1 (COCO's
      convention for an absent class).
    """
    if len(predictions) != len(truths):
        raise ValueError(f"predictions: expected one entry per image ({len(truths)}), got {len(predictions)}")
    all_scores, all_hits = [np.zeros(0)], [np.zeros((len(IOU_THRESHOLDS), 0), bool)]
    num_truths = 0
    for (boxes, scores), gt in zip(predictions, truths):
        gt = np.asarray(gt, np.float64).reshape(-1, 4)
        num_truths += len(gt)
        s, h = _match(boxes, scores, gt, max_dets)
        all_scores.append(s)
        all_hits.append(h)
    scores = np.concatenate(all_scores)
    order = np.argsort(-scores, kind="mergesort")
    hits = np.concatenate(all_hits, 1)[:, order]
    result = {"images": len(truths), "truths": num_truths}
    if num_truths == 0:
        return {**result, "map50": -1.0, "map": -1.0, "precision": 0.0, "recall": 0.0}
    tp = np.cumsum(hits, 1)
    fp = np.cumsum(~hits, 1)
    recall = tp / num_truths
    precision = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
    aps = []
    for t in range(len(IOU_THRESHOLDS)):
        envelope = np.maximum.accumulate(precision[t][::-1])[::-1] if len(precision[t]) else precision[t]
        index = np.searchsorted(recall[t], RECALL_POINTS, side="left")
        q = np.where(index < len(envelope), envelope[np.minimum(index, len(envelope) - 1)], 0.0) if len(envelope) \
            else np.zeros(len(RECALL_POINTS))
        aps.append(q.mean())
    if len(scores):
        f1 = 2 * precision[0] * recall[0] / np.maximum(precision[0] + recall[0], 1e-16)
        best = int(np.argmax(f1))
        p_best, r_best = float(precision[0][best]), float(recall[0][best])
    else:
        p_best = r_best = 0.0
    return {**result, "map50": float(aps[0]), "map": float(np.mean(aps)), "precision": p_best, "recall": r_best}
