"""The YOLOv5 training loss, as upstream computes it (utils/loss.py of ultralytics/yolov5).

Targets go to every anchor whose width and height are within `anchor_t` times the box's (either
way), in the box centre's cell and in the two neighbouring cells nearest the centre. Per
assignment the box loss is 1 - CIoU of the decoded prediction; the objectness target is that
IoU (detached, clamped at 0), with binary cross-entropy over every cell of a level, weighted per
level by `balance` (P3 4.0, P4 1.0, P5 0.4). With more than one class a BCE class loss is added.
The sum is scaled by the batch size, as upstream's is.
"""

from __future__ import annotations

import dataclasses
import math

from jaxnav import extras

try:
    import torch
    import torch.nn.functional as F
except ImportError as e:
    raise extras.missing(e, __name__) from None

# Cell offsets tried for each target: its own cell, then left, up, right, down (x, y).
_OFFSETS = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], dtype=torch.float32) * 0.5


@dataclasses.dataclass(frozen=True)
class LossGains:
    """hyp.scratch-low's loss settings; `obj` is for 640 px images (upstream scales it by
    (image size / 640)^2, see `for_image`)."""

    box: float = 0.05
    obj: float = 1.0
    cls: float = 0.5
    anchor_t: float = 4.0
    balance: tuple[float, ...] = (4.0, 1.0, 0.4)

    def for_image(self, size: int, num_classes: int) -> LossGains:
        """The gains upstream's train.py uses for `size` px images, 3 levels, `num_classes`."""
        return dataclasses.replace(self, obj=self.obj * (size / 640) ** 2, cls=self.cls * num_classes / 80)


def bbox_ciou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-7) -> torch.Tensor:
    """Complete IoU (Zheng et al. 2020) of boxes (N, 4) centre x, y, width, height: IoU minus the
    normalised centre distance minus the aspect-ratio term. (N,)"""
    (ax, ay, aw, ah), (bx, by, bw, bh) = a.unbind(-1), b.unbind(-1)
    ax0, ax1, ay0, ay1 = ax - aw / 2, ax + aw / 2, ay - ah / 2, ay + ah / 2
    bx0, bx1, by0, by1 = bx - bw / 2, bx + bw / 2, by - bh / 2, by + bh / 2
    inter = (torch.min(ax1, bx1) - torch.max(ax0, bx0)).clamp(0) * (torch.min(ay1, by1) - torch.max(ay0, by0)).clamp(0)
    union = aw * ah + bw * bh - inter + eps
    iou = inter / union
    cw = torch.max(ax1, bx1) - torch.min(ax0, bx0)  # enclosing box
    ch = torch.max(ay1, by1) - torch.min(ay0, by0)
    diagonal2 = cw**2 + ch**2 + eps
    centre2 = (bx - ax) ** 2 + (by - ay) ** 2
    v = (4 / math.pi**2) * (torch.atan(bw / (bh + eps)) - torch.atan(aw / (ah + eps))) ** 2
    with torch.no_grad():
        alpha = v / (v - iou + (1 + eps))
    return iou - (centre2 / diagonal2 + v * alpha)


def assign(shapes: list[tuple[int, int]], targets: torch.Tensor, anchors: torch.Tensor, anchor_t: float):
    """Targets per level: for each, (image, anchor, grid y, grid x) indices, the box (N, 4) in the
    cell's frame (x, y offset from the cell's corner, w, h in cells), its anchor (N, 2) and class.

    Args:
      shapes: (ny, nx) of each level's grid.
      targets: (T, 6) image index, class, centre x, y, width, height (normalised to [0, 1]).
      anchors: (levels, A, 2) anchor sizes in each level's grid cells.
    """
    na = anchors.shape[1]
    out = []
    for level, (ny, nx) in enumerate(shapes):
        gain = torch.tensor([1, 1, nx, ny, nx, ny], dtype=targets.dtype)
        t = (targets * gain)[None].expand(na, -1, -1)  # (A, T, 6)
        a = torch.arange(na)[:, None].expand(-1, targets.shape[0])
        ratio = t[..., 4:6] / anchors[level][:, None]
        keep = torch.max(ratio, 1 / ratio).max(-1).values < anchor_t
        t, a = t[keep], a[keep]  # (M, 6), (M,)
        xy = t[:, 2:4]
        inverse = torch.tensor([nx, ny], dtype=t.dtype) - xy
        left, up = ((xy % 1 < 0.5) & (xy > 1)).T
        right, down = ((inverse % 1 < 0.5) & (inverse > 1)).T
        use = torch.stack((torch.ones_like(left), left, up, right, down))  # (5, M)
        t5, a5 = t[None].expand(5, -1, -1)[use], a[None].expand(5, -1)[use]
        offsets = _OFFSETS.to(t.dtype)[:, None].expand(-1, t.shape[0], -1)[use]
        cell = (t5[:, 2:4] - offsets).long()
        gx, gy = cell[:, 0].clamp(0, nx - 1), cell[:, 1].clamp(0, ny - 1)
        box = torch.cat((t5[:, 2:4] - cell, t5[:, 4:6]), 1)
        out.append(((t5[:, 0].long(), a5, gy, gx), box, anchors[level][a5], t5[:, 1].long()))
    return out


def yolo_loss(raw: list[torch.Tensor], targets: torch.Tensor, anchors: torch.Tensor,
              gains: LossGains = LossGains()) -> tuple[torch.Tensor, torch.Tensor]:
    """(total loss scaled by the batch size, (box, obj, cls) detached) for the raw outputs
    (B, A, ny, nx, 5 + C) of each level and `targets` (T, 6) (see `assign`)."""
    device = raw[0].device
    box_loss = torch.zeros((), device=device)
    obj_loss = torch.zeros((), device=device)
    cls_loss = torch.zeros((), device=device)
    assigned = assign([tuple(p.shape[2:4]) for p in raw], targets.cpu(), anchors.cpu(), gains.anchor_t)
    for level, (p, ((b, a, gy, gx), tbox, anchor, cls)) in enumerate(zip(raw, assigned)):
        tobj = torch.zeros(p.shape[:4], dtype=p.dtype, device=device)
        if len(b):
            picked = p[b, a, gy, gx]
            xy = picked[:, :2].sigmoid() * 2 - 0.5
            wh = (picked[:, 2:4].sigmoid() * 2) ** 2 * anchor.to(device)
            iou = bbox_ciou(torch.cat((xy, wh), 1), tbox.to(device))
            box_loss = box_loss + (1.0 - iou).mean()
            tobj[b, a, gy, gx] = iou.detach().clamp(0).to(tobj.dtype)
            if p.shape[-1] > 6:  # several classes
                target = torch.zeros_like(picked[:, 5:])
                target[torch.arange(len(cls)), cls.to(device)] = 1.0
                cls_loss = cls_loss + F.binary_cross_entropy_with_logits(picked[:, 5:], target)
        obj_loss = obj_loss + gains.balance[level] * F.binary_cross_entropy_with_logits(p[..., 4], tobj)
    parts = torch.stack((gains.box * box_loss, gains.obj * obj_loss, gains.cls * cls_loss))
    return parts.sum() * raw[0].shape[0], parts.detach()
