"""YOLOv5 (upstream v6/v7 `yolov5s.yaml`) in torch: the architecture is data, mapped to modules.

`ARCHITECTURE` is the upstream table (from, repeats, block, args) at depth and width 1.0; `build`
scales it by `YoloConfig.depth` and `.width` (YOLOv5s: 0.33 / 0.50, YOLOv5n: 0.33 / 0.25) and maps
each row to a block through `BLOCKS`, so that the state_dict keys are upstream's
(`model.0.conv.weight` ... `model.24.m.2.weight`, `model.24.anchors`) and weights trained with
ultralytics/yolov5 load unchanged. Nothing is `eval`-ed.

Shapes: the input is (B, 3, H, W) in [0, 1] with H and W multiples of 32; in training mode the
model returns per level (B, anchors, H / stride, W / stride, 5 + classes) raw outputs; in eval
mode `decode` turns them into (B, N, 5 + classes) boxes: centre x, y, width, height [input px],
objectness and class probabilities.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from detector import WeightsError  # noqa: F401 (raised here; yolo.WeightsError is the name callers know)
from jaxnav import extras

try:
    import torch
    from torch import nn
except ImportError as e:
    raise extras.missing(e, __name__) from None

# (from, repeats, block, args): upstream yolov5s.yaml's backbone and head, before scaling.
ARCHITECTURE = (
    (-1, 1, "Conv", (64, 6, 2, 2)),  # 0 P1/2
    (-1, 1, "Conv", (128, 3, 2)),  # 1 P2/4
    (-1, 3, "C3", (128,)),
    (-1, 1, "Conv", (256, 3, 2)),  # 3 P3/8
    (-1, 6, "C3", (256,)),
    (-1, 1, "Conv", (512, 3, 2)),  # 5 P4/16
    (-1, 9, "C3", (512,)),
    (-1, 1, "Conv", (1024, 3, 2)),  # 7 P5/32
    (-1, 3, "C3", (1024,)),
    (-1, 1, "SPPF", (1024, 5)),  # 9
    (-1, 1, "Conv", (512, 1, 1)),  # 10
    (-1, 1, "Upsample", ()),
    ((-1, 6), 1, "Concat", ()),  # with backbone P4
    (-1, 3, "C3", (512, False)),  # 13
    (-1, 1, "Conv", (256, 1, 1)),  # 14
    (-1, 1, "Upsample", ()),
    ((-1, 4), 1, "Concat", ()),  # with backbone P3
    (-1, 3, "C3", (256, False)),  # 17 P3/8 small
    (-1, 1, "Conv", (256, 3, 2)),
    ((-1, 14), 1, "Concat", ()),  # with head P4
    (-1, 3, "C3", (512, False)),  # 20 P4/16 medium
    (-1, 1, "Conv", (512, 3, 2)),
    ((-1, 10), 1, "Concat", ()),  # with head P5
    (-1, 3, "C3", (1024, False)),  # 23 P5/32 large
    ((17, 20, 23), 1, "Detect", ()),  # 24
)
# Anchor (width, height) pairs in input pixels, per level P3, P4, P5 (upstream's defaults).
ANCHORS = ((10, 13, 16, 30, 33, 23), (30, 61, 62, 45, 59, 119), (116, 90, 156, 198, 373, 326))


@dataclasses.dataclass(frozen=True)
class YoloConfig:
    """The network's shape: `build(YoloConfig())` is YOLOv5s for one class, `person`."""

    depth: float = 0.33  # depth multiple: repeats of the C3 blocks
    width: float = 0.50  # width multiple: channels
    classes: tuple[str, ...] = ("person",)
    anchors: tuple[tuple[int, ...], ...] = ANCHORS

    def __post_init__(self):
        for name in ("depth", "width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 2:
                raise ValueError(f"{name}: expected a multiple in (0, 2], got {value!r}")
        if not self.classes or not all(isinstance(c, str) and c for c in self.classes):
            raise ValueError(f"classes: expected one or more class names, got {self.classes!r}")
        if len(self.anchors) != 3 or any(len(a) != len(self.anchors[0]) or len(a) % 2 for a in self.anchors):
            raise ValueError(f"anchors: expected three levels of (w, h) pairs, got {self.anchors!r}")


VARIANTS = {"yolov5s": YoloConfig(), "yolov5n": YoloConfig(width=0.25)}


class Conv(nn.Module):
    """Conv2d (no bias) + BatchNorm + SiLU; 'same' padding for odd kernels."""

    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, p: int | None = None):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c_out, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x):
        return self.act(self.bn(self.conv(x)))


class Bottleneck(nn.Module):
    """1x1 then 3x3 conv, with a residual connection when `shortcut` (and the widths agree)."""

    def __init__(self, c_in: int, c_out: int, shortcut: bool = True):
        super().__init__()
        self.cv1 = Conv(c_in, c_out, 1)
        self.cv2 = Conv(c_out, c_out, 3)
        self.add = shortcut and c_in == c_out

    def forward(self, x):
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """CSP block: two 1x1 branches, `n` bottlenecks on one, concatenated, a 1x1 to `c_out`."""

    def __init__(self, c_in: int, c_out: int, n: int = 1, shortcut: bool = True):
        super().__init__()
        hidden = c_out // 2
        self.cv1 = Conv(c_in, hidden, 1)
        self.cv2 = Conv(c_in, hidden, 1)
        self.cv3 = Conv(2 * hidden, c_out, 1)
        self.m = nn.Sequential(*(Bottleneck(hidden, hidden, shortcut) for _ in range(n)))

    def forward(self, x):
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained k x k max pools, concatenated."""

    def __init__(self, c_in: int, c_out: int, k: int = 5):
        super().__init__()
        hidden = c_in // 2
        self.cv1 = Conv(c_in, hidden, 1)
        self.cv2 = Conv(hidden * 4, c_out, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x):
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        return self.cv2(torch.cat((x, y1, y2, self.m(y2)), 1))


class Upsample(nn.Upsample):
    def __init__(self):
        super().__init__(scale_factor=2, mode="nearest")


class Concat(nn.Module):
    def forward(self, xs):
        return torch.cat(xs, 1)


class Detect(nn.Module):
    """Per level a 1x1 conv to anchors x (5 + classes); `anchors` (levels, A, 2) in grid cells
    of each level (upstream's buffer), `stride` (levels,) input px per cell."""

    def __init__(self, num_classes: int, anchors: Sequence[Sequence[int]], channels: Sequence[int]):
        super().__init__()
        self.nc, self.no = num_classes, num_classes + 5
        self.nl, self.na = len(anchors), len(anchors[0]) // 2
        self.register_buffer("anchors", torch.tensor(anchors, dtype=torch.float32).view(self.nl, -1, 2))
        self.register_buffer("stride", torch.ones(self.nl), persistent=False)
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in channels)

    def forward(self, xs):
        out = []
        for i, x in enumerate(xs):
            b, _, ny, nx = x.shape
            out.append(self.m[i](x).view(b, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2).contiguous())
        return out

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """(B, N, 5 + classes): box centre x, y, width, height [input px], objectness, class probabilities."""
        boxes = []
        for i, x in enumerate(raw):
            b, _, ny, nx, _ = x.shape
            y = x.sigmoid()
            gy, gx = torch.meshgrid(torch.arange(ny, dtype=y.dtype), torch.arange(nx, dtype=y.dtype), indexing="ij")
            grid = torch.stack((gx, gy), -1).view(1, 1, ny, nx, 2) - 0.5
            anchor = (self.anchors[i] * self.stride[i]).view(1, self.na, 1, 1, 2)
            xy = (y[..., :2] * 2 + grid) * self.stride[i]
            wh = (y[..., 2:4] * 2) ** 2 * anchor
            boxes.append(torch.cat((xy, wh, y[..., 4:]), -1).view(b, -1, self.no))
        return torch.cat(boxes, 1)


BLOCKS = {"Conv": Conv, "C3": C3, "SPPF": SPPF, "Upsample": Upsample, "Concat": Concat, "Detect": Detect}


def _channels(c: float) -> int:
    """Channels as upstream rounds them: up to a multiple of 8."""
    return int(math.ceil(c / 8) * 8)


class Yolo(nn.Module):
    """The network of `config`; `model` holds the blocks in table order (upstream's key names)."""

    def __init__(self, config: YoloConfig = YoloConfig()):
        super().__init__()
        self.config = config
        channels, blocks, sources = [], [], []  # output channels of each row so far
        for index, (source, repeats, name, args) in enumerate(ARCHITECTURE):
            repeats = max(round(repeats * config.depth), 1) if repeats > 1 else repeats
            if name in ("Conv", "C3", "SPPF"):
                c_in, c_out = channels[source] if channels else 3, _channels(args[0] * config.width)
                extra = args[1:]
                extra = (repeats, *extra) if name == "C3" else extra
                block = BLOCKS[name](c_in, c_out, *extra)
            elif name == "Concat":
                c_out = sum(channels[s] for s in source)
                block = Concat()
            elif name == "Upsample":
                c_out = channels[source]
                block = Upsample()
            elif name == "Detect":
                c_out = 0
                block = Detect(len(config.classes), config.anchors, [channels[s] for s in source])
            else:
                raise ValueError(f"ARCHITECTURE row {index}: unknown block {name!r}; known: {', '.join(BLOCKS)}")
            blocks.append(block)
            sources.append(source)
            channels.append(c_out)
        self.model = nn.ModuleList(blocks)
        self._sources = sources
        self._keep = {s for source in sources for s in ((source,) if isinstance(source, int) else source) if s >= 0}
        detect = self.model[-1]
        with torch.no_grad():
            levels = self._features(torch.zeros(1, 3, 256, 256))
            detect.stride.copy_(torch.tensor([256.0 / x.shape[-2] for x in levels]))
            detect.anchors /= detect.stride.view(-1, 1, 1)
            for conv, s in zip(detect.m, detect.stride):  # upstream's prior: 8 objects per 640 x 640 image
                bias = conv.bias.view(detect.na, -1)
                bias[:, 4] += math.log(8 / (640 / float(s)) ** 2)
                bias[:, 5:] += math.log(0.6 / (detect.nc - 0.99999))

    @property
    def detect(self) -> Detect:
        return self.model[-1]

    def _features(self, x):
        """Runs every block but the head's convs: the three levels' inputs to Detect."""
        saved = {}
        for i, (block, source) in enumerate(zip(self.model, self._sources)):
            if isinstance(block, Detect):
                return [saved[s] for s in source]
            inputs = [x if s == -1 else saved[s] for s in source] if isinstance(source, tuple) else x
            x = block(inputs)
            if i in self._keep:
                saved[i] = x
        raise AssertionError("ARCHITECTURE has no Detect row")

    def forward(self, x: torch.Tensor):
        """Training: raw outputs per level (see module docstring); eval: decoded boxes (B, N, 5 + C)."""
        raw = self.detect(self._features(x))
        return raw if self.training else self.detect.decode(raw)


def num_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def fuse(model: Yolo) -> Yolo:
    """Folds each BatchNorm into its conv (inference only; in place, returns the model in eval)."""
    model.eval()
    for module in model.modules():
        if isinstance(module, Conv) and isinstance(module.bn, nn.BatchNorm2d):
            conv, bn = module.conv, module.bn
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                              bias=True)
            with torch.no_grad():
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                fused.bias.copy_(bn.bias - bn.running_mean * scale)
            module.conv, module.bn = fused, nn.Identity()
    return model


FORMAT = "jaxnav-yolov5"


def config_of(state_dict: dict, classes: tuple[str, ...] | None = None) -> YoloConfig:
    """The `YoloConfig` a YOLOv5 state_dict was built with: width from the first conv's channels,
    depth from the first C3's bottlenecks, the class count from the head's outputs."""
    first = state_dict["model.0.conv.weight"].shape[0]
    bottlenecks = len({k.split(".")[3] for k in state_dict if k.startswith("model.2.m.")})
    num_classes = state_dict["model.24.m.0.weight"].shape[0] // (len(ANCHORS[0]) // 2) - 5
    default = ("person",) if num_classes == 1 else tuple(f"class{i}" for i in range(num_classes))
    names = tuple(classes) if classes else default
    return YoloConfig(depth=bottlenecks / 3, width=first / 64, classes=names)


def save_weights(model: Yolo, path, half: bool = True) -> None:
    """The network's weights (fp16 by default) and its config, for `load_weights`."""
    tensors = {k: (v.half() if half and v.is_floating_point() else v) for k, v in model.state_dict().items()}
    config = dataclasses.asdict(model.config)
    torch.save({"format": FORMAT, "config": config, "state_dict": tensors}, path)


def load_weights(path, expect_classes: tuple[str, ...] | None = None) -> Yolo:
    """A `Yolo` (float32, eval mode) from a file of `save_weights`, or from a plain upstream
    state_dict (e.g. `torch.save(model.state_dict(), path)` from ultralytics/yolov5), loaded with
    `weights_only=True`.

    Raises:
      WeightsError: the file is missing, unreadable, not a YOLOv5 state_dict, or (with
        `expect_classes`) for other classes.
    """
    import pathlib

    path = pathlib.Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated or foreign files raise several kinds
        raise WeightsError(f"{path}: not a readable torch weights file ({type(e).__name__}: {e})") from e
    if isinstance(data, dict) and data.get("format") == FORMAT:
        try:
            c = data["config"]
            config = YoloConfig(depth=c["depth"], width=c["width"], classes=tuple(c["classes"]),
                                anchors=tuple(tuple(a) for a in c["anchors"]))
            state = data["state_dict"]
        except (KeyError, TypeError, ValueError) as e:
            raise WeightsError(f"{path}: a weights file whose config or state_dict is damaged "
                               f"({type(e).__name__}: {e})") from e
    elif isinstance(data, dict) and "model.0.conv.weight" in data:
        state = data
        try:
            config = config_of(state, expect_classes)
        except (KeyError, IndexError, ValueError) as e:
            raise WeightsError(f"{path}: a state_dict, but not of a YOLOv5 network ({e})") from e
    else:
        raise WeightsError(f"{path}: expected YOLOv5 weights (a state_dict with model.0.conv.weight ... "
                           f"model.24.m.2.weight, or a file of detector.yolo.save_weights)")
    if expect_classes is not None and tuple(expect_classes) != config.classes:
        raise WeightsError(f"{path}: weights for classes {list(config.classes)}, expected {list(expect_classes)}")
    model = Yolo(config)
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    wrong = [k for k in expected if k in state and tuple(state[k].shape) != tuple(expected[k].shape)]
    if missing or wrong:
        what = f"missing {missing[:3]}" if missing else f"shape of {wrong[0]} is {tuple(state[wrong[0]].shape)}, " \
                                                         f"expected {tuple(expected[wrong[0]].shape)}"
        raise WeightsError(f"{path}: not weights of YOLOv5 (depth {config.depth:.2f}, width {config.width:.2f}, "
                           f"{len(config.classes)} classes): {what}")
    bad = next((k for k in expected if state[k].is_floating_point() and not torch.isfinite(state[k]).all()), None)
    if bad is not None:
        raise WeightsError(f"{path}: tensor {bad} holds NaN or infinite values")
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items() if k in expected})
    return model.eval()
