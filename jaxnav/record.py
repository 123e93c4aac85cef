"""An episode as an MCAP file for Foxglove (`mcap` + `mcap-protobuf-support`, Foxglove's protobuf
schemas): open it in Foxglove's 3D, Image and Plot panels.

Topics (log time = the step's time since the episode began):
- `/map` (foxglove.SceneUpdate, once): walls and box edges as lines, pillars as cylinders, the
  pedestrian's route as a line strip, in frame `world`;
- `/tf` (foxglove.FrameTransform, each step): `world` -> `robot` and `world` -> `pedestrian`;
- `/lidar` (foxglove.LaserScan, frame `robot`): the scan, when the episode has one;
- `/tracking` (google.protobuf.Struct): v_r, w_r, x_box, d_ped, d_obs, theta_obs, detected,
  reward (plot `/tracking.fields.x_box.number_value`);
- `/camera/sae` (foxglove.CompressedImage, PNG) and `/camera/boxes` (foxglove.ImageAnnotations:
  the detected box red, the true one green), when the event camera ran.
The file is written under a temporary name and renamed: a failure leaves nothing behind.
"""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np

from jaxnav import extras

OBS_FIELDS = ("v_r", "w_r", "x_box", "d_ped", "d_obs", "theta_obs")


class RecordError(ValueError):
    """An episode or path that cannot be recorded; the message names it."""


def _check(name: str, value, shape_tail: tuple = ()) -> np.ndarray | None:
    if value is None:
        return None
    a = np.asarray(value, np.float64)
    if a.shape[1:] != shape_tail:
        raise RecordError(f"{name}: expected shape (T, {', '.join(map(str, shape_tail))}), got {a.shape}")
    bad = ~np.isfinite(a) if name not in ("det_box", "true_box") else np.isinf(a)
    if bad.any():
        step = int(np.argwhere(bad)[0][0])
        raise RecordError(f"{name}: not finite at step {step} ({a[step]!r})"[:200])
    return a


def record_episode(path, scenario, world, dt: float, pose, ped_xy, obs, detected, reward=None, scan=None,
                   lidar_fov: float | None = None, sae=None, det_box=None, true_box=None) -> pathlib.Path:
    """Writes one episode (arrays of T steps) to `path`.

    Args:
      scenario: the `Scenario` (walls, boxes, circles); world: its `World` (the smoothed route).
      pose (T, 3), ped_xy (T, 2), obs (T, 6), detected (T,), reward (T,): after each step.
      scan (T, N) m with lidar_fov rad; sae (T, 2, H, W) in [0, 255], or (T, H, W) composites
        (0.5 ON + 0.5 OFF, uint8); det_box / true_box (T, 4) px
        (nan or -1 where none).
    Raises:
      RecordError: a field with NaNs or the wrong shape, or a path that cannot be written.
    """
    from google.protobuf.struct_pb2 import Struct

    Writer = extras.load("mcap_protobuf.writer", __name__).Writer
    extras.load("foxglove_schemas_protobuf", __name__)

    pose, ped_xy, obs = _check("pose", pose, (3,)), _check("ped_xy", ped_xy, (2,)), _check("obs", obs, (6,))
    steps = len(pose)
    if not (len(ped_xy) == len(obs) == steps == len(np.asarray(detected))) or steps == 0:
        raise RecordError(f"episode: pose, ped_xy, obs and detected need the same number of steps > 0, got "
                          f"{len(pose)}, {len(ped_xy)}, {len(obs)}, {len(np.asarray(detected))}")
    reward = _check("reward", np.zeros((steps, 1)) if reward is None else np.asarray(reward)[:, None], (1,))[:, 0]
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise RecordError(f"dt: expected a positive number of seconds per step, got {dt!r}")
    scan = _check("scan", scan, (np.asarray(scan).shape[1],)) if scan is not None else None
    det_box = _check("det_box", det_box, (4,))
    true_box = _check("true_box", true_box, (4,))
    path = pathlib.Path(path)
    if not path.parent.is_dir() or not os.access(path.parent, os.W_OK) or path.is_dir():
        raise RecordError(f"{path}: cannot write here (no such directory, not writable, or a directory)")
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f)
            writer.write_message("/map", _scene(scenario, world), log_time=0, publish_time=0)
            for t in range(steps):
                ns = int(round((t + 1) * dt * 1e9))
                for child, (x, y), yaw in (("robot", pose[t, :2], pose[t, 2]), ("pedestrian", ped_xy[t], 0.0)):
                    writer.write_message("/tf", _transform(ns, child, x, y, yaw), log_time=ns, publish_time=ns)
                tracking = Struct()
                tracking.update({**dict(zip(OBS_FIELDS, map(float, obs[t]))), "detected": bool(detected[t]),
                                 "reward": float(reward[t])})
                writer.write_message("/tracking", tracking, log_time=ns, publish_time=ns)
                if scan is not None:
                    writer.write_message("/lidar", _scan(ns, scan[t], lidar_fov), log_time=ns, publish_time=ns)
                if sae is not None:
                    writer.write_message("/camera/sae", _image(ns, np.asarray(sae[t])), log_time=ns, publish_time=ns)
                    writer.write_message("/camera/boxes", _boxes(ns, det_box, true_box, t), log_time=ns,
                                         publish_time=ns)
            writer.finish()
        os.replace(tmp, path)
    except OSError as e:
        raise RecordError(f"{path}: cannot write it ({e.strerror or e})") from e
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _time(ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 10**9, nanos=ns % 10**9)


def _transform(ns: int, child: str, x: float, y: float, yaw: float):
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    return FrameTransform(timestamp=_time(ns), parent_frame_id="world", child_frame_id=child,
                          translation=Vector3(x=float(x), y=float(y), z=0.0),
                          rotation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _scene(scenario, world):
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from jaxnav.scenario import box_segments

    segments = [*scenario.walls, *(e for b in scenario.boxes for e in box_segments(b))]
    points = [Point3(x=float(x), y=float(y), z=0.0) for s in segments for x, y in (s[:2], s[2:])]
    walls = LinePrimitive(type=LinePrimitive.LINE_LIST, thickness=0.05, points=points, color=Color(r=0.1, g=0.1, b=0.1, a=1))
    route = np.asarray(world.path_xy)
    path = LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=0.03, color=Color(r=1.0, g=0.5, b=0.0, a=1),
                         points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in route[::4]])
    pillars = [CylinderPrimitive(pose=Pose(position=Vector3(x=float(x), y=float(y), z=0.5),
                                           orientation=Quaternion(w=1.0)),
                                 size=Vector3(x=2 * r, y=2 * r, z=1.0), color=Color(r=0.5, g=0.5, b=0.5, a=1))
               for x, y, r in scenario.circles]
    entity = SceneEntity(timestamp=_time(0), frame_id="world", id="map", lines=[walls, path], cylinders=pillars)
    return SceneUpdate(entities=[entity])


def _scan(ns: int, ranges: np.ndarray, fov: float):
    from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    return LaserScan(timestamp=_time(ns), frame_id="robot", pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                     start_angle=-fov / 2, end_angle=fov / 2, ranges=[float(r) for r in ranges])


def _image(ns: int, sae: np.ndarray):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    cv2 = extras.load("cv2", __name__)

    gray = sae if sae.ndim == 2 else np.clip(0.5 * sae[0] + 0.5 * sae[1], 0, 255)
    gray = np.asarray(gray).astype(np.uint8)
    ok, png = cv2.imencode(".png", gray)
    return CompressedImage(timestamp=_time(ns), frame_id="camera", data=png.tobytes(), format="png")


def _boxes(ns: int, det_box, true_box, t: int):
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.Point2_pb2 import Point2
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    out = []
    for boxes, color in ((det_box, Color(r=1, g=0, b=0, a=1)), (true_box, Color(r=0, g=0.8, b=0, a=1))):
        if boxes is None or not np.all(np.isfinite(boxes[t])) or boxes[t][0] < 0:
            continue
        x0, y0, x1, y1 = map(float, boxes[t])
        out.append(PointsAnnotation(timestamp=_time(ns), type=PointsAnnotation.LINE_LOOP, outline_color=color,
                                    thickness=2.0, points=[Point2(x=x0, y=y0), Point2(x=x1, y=y0),
                                                           Point2(x=x1, y=y1), Point2(x=x0, y=y1)]))
    return ImageAnnotations(points=out)
