"""Scenarios as data: walls, obstacles, the pedestrian's path and the robot's start region.

A `Scenario` is plain, JSON-serialisable data (docs/world.md), checked where it is made: every
field's type and range, and the route itself (`check_route`). `jaxnav.world` compiles it into
the arrays the simulator reads; `jaxnav.maps` resolves a spec (a name, a file, a generated map
or a pool) into scenarios.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from typing import Any

import numpy as np

SCENARIO_DIR = pathlib.Path(__file__).parent / "scenarios"


class ScenarioError(ValueError):
    """A scenario file or value that does not describe a valid map."""


@dataclasses.dataclass(frozen=True)
class StartRegion:
    """Where episodes start (paper Alg. 2: "randomly initialize the robot's position").

    The robot is placed on the path `distance` metres of arc length behind the pedestrian, who
    starts at arc length s0 = distance + fraction * (path_length - distance), fraction drawn
    from `path_fraction` (so fraction 0 puts the robot at the path's start); the robot is shifted
    `lateral` metres to its left and faces the pedestrian up to a `heading` error.
    Each pair is a uniform range (low, high); low == high fixes the value.
    """

    distance: tuple[float, float] = (1.5, 2.5)  # m of path behind the pedestrian
    lateral: tuple[float, float] = (-0.3, 0.3)  # m, left of the path
    heading: tuple[float, float] = (-0.2, 0.2)  # rad, error from facing the pedestrian
    path_fraction: tuple[float, float] = (0.0, 0.6)  # of the path length, pedestrian start


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A map and a pedestrian route, in world metres (x right, y up)."""

    name: str
    size: tuple[float, float]  # (width, height) m
    walls: tuple[tuple[float, float, float, float], ...]  # (x0, y0, x1, y1) m segments
    boxes: tuple[tuple[float, float, float, float], ...]  # (xmin, ymin, xmax, ymax) m
    circles: tuple[tuple[float, float, float], ...]  # (x, y, radius) m
    path: tuple[tuple[float, float], ...]  # pedestrian waypoints (x, y) m
    corner_radius: float = 1.5  # m, the path's corners are rounded with arcs of this radius
    speed: float = 0.7  # m/s, pedestrian walking speed
    start: StartRegion = StartRegion()
    crowd: int = 0  # other pedestrians walking the route's lanes (jaxnav.crowd)
    crowd_starts: tuple[tuple[float, float, float], ...] = ()  # (x, y) m and direction (+1 with the person, -1
    # against) of the first others; the rest start at random along the route

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def paper_scenario() -> Scenario:
    """The built-in `paper` map (paper Sec. 4.2), `scenarios/paper.json`: 21 x 12 m with outer
    walls, two inner 4 x 5 m blocks that the figure-eight loops around (corridors of 3.5 m around
    them, 6 m between), four cabinets against the walls and two pillars beside the path; the
    pedestrian walks one figure-eight from the crossing at (10.5, 6), then on to the top corridor:
    about 70 m."""
    return read_scenario(SCENARIO_DIR / "paper.json")


BUILTIN = {"paper": paper_scenario}
MAX_WALK_SPEED = 3.0  # m/s: a brisk run; a faster "walk" is a typo
MAX_CROWD = 64  # other pedestrians at most (EnvConfig.crowd, a scenario's "crowd")
CROWD_SPACING_M = 1.0  # m of route per other pedestrian at most: a longer crowd does not fit
CROWD_RADIUS = 0.25  # m, another's body (jaxnav.env.Params.crowd_radius's default): a start nearer a wall is in it
MAX_AREA_M2 = 62_500  # m^2: 250 x 250 m, 250,000 cells of the 0.5 m obstacle grid (jaxnav.world)


# ----------------------------------------------------------------------------------------------
# JSON


def save_scenario(scenario: Scenario, path: str | pathlib.Path) -> None:
    pathlib.Path(path).write_text(json.dumps(scenario.to_json(), indent=1) + "\n")


def read_scenario(name_or_path: str | pathlib.Path) -> Scenario:
    """A built-in scenario by name (`BUILTIN`: `paper`) or a scenario JSON file
    (`jaxnav.maps.load_scenario` also takes generated maps).

    Raises:
      ScenarioError: the file is missing, is not JSON, or a field is wrong (named in the message).
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN:
        return BUILTIN[name_or_path]()
    path = pathlib.Path(name_or_path)
    if not path.is_file():
        raise ScenarioError(
            f"{path}: no such scenario file (built-in scenarios: {', '.join(BUILTIN)}; generated: procedural:SEED; "
            f"pools of maps: procedural, heldout, procedural:LOW-HIGH)"
        )
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: not valid JSON: {e}") from e
    try:
        return scenario_from_dict(data)
    except ScenarioError as e:
        raise ScenarioError(f"{path}: {e}") from e


def _numbers(value: Any, field: str, n: int | None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
        want = f"a list of {n} numbers" if n else "a list of numbers"
        raise ScenarioError(f"field '{field}': expected {want}, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ScenarioError(f"field '{field}': expected finite numbers, got {value!r}")
        out.append(float(v))
    return tuple(out)


def _rows(data: dict, field: str, n: int) -> tuple[tuple[float, ...], ...]:
    rows = data.get(field, [])
    if not isinstance(rows, list):
        raise ScenarioError(f"field '{field}': expected a list, got {rows!r}")
    return tuple(_numbers(r, f"{field}[{i}]", n) for i, r in enumerate(rows))


def _range(value: Any, field: str) -> tuple[float, float]:
    lo, hi = _numbers(value, field, 2)
    if lo > hi:
        raise ScenarioError(f"field '{field}': low {lo} is above high {hi}")
    return lo, hi


def scenario_from_dict(data: Any) -> Scenario:
    """Validates a scenario's JSON data; errors name the field that is wrong."""
    if not isinstance(data, dict):
        raise ScenarioError(f"expected a JSON object, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"field '{unknown[0]}': unknown (known fields: {', '.join(sorted(known))})")
    for required in ("name", "size", "path"):
        if required not in data:
            raise ScenarioError(f"field '{required}': missing")
    if not isinstance(data["name"], str):
        raise ScenarioError(f"field 'name': expected a string, got {data['name']!r}")
    size = _numbers(data["size"], "size", 2)
    if min(size) <= 0:
        raise ScenarioError(f"field 'size': expected positive width and height, got {size}")
    if size[0] * size[1] > MAX_AREA_M2:
        raise ScenarioError(f"field 'size': expected at most {MAX_AREA_M2:,} m^2 (the obstacle grid holds "
                            f"{MAX_AREA_M2 * 4:,} cells of 0.5 m), got {size[0]:g} x {size[1]:g} m")
    walls = _rows(data, "walls", 4)
    for i, (x0, y0, x1, y1) in enumerate(walls):
        if x0 == x1 and y0 == y1:
            raise ScenarioError(f"field 'walls[{i}]': zero-length wall")
    boxes = _rows(data, "boxes", 4)
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        if not (x0 < x1 and y0 < y1):
            raise ScenarioError(f"field 'boxes[{i}]': expected xmin < xmax and ymin < ymax")
    circles = _rows(data, "circles", 3)
    for i, (_, _, r) in enumerate(circles):
        if r <= 0:
            raise ScenarioError(f"field 'circles[{i}]': radius must be positive, got {r}")
    path = _rows(data, "path", 2)
    if len(path) < 2:
        raise ScenarioError("field 'path': expected at least 2 waypoints")
    corner_radius = _numbers([data.get("corner_radius", 1.5)], "corner_radius", 1)[0]
    speed = _numbers([data.get("speed", 0.7)], "speed", 1)[0]
    if corner_radius < 0:
        raise ScenarioError(f"field 'corner_radius': must be >= 0, got {corner_radius}")
    if not 0 < speed <= MAX_WALK_SPEED:
        raise ScenarioError(f"field 'speed': expected a walking speed in (0, {MAX_WALK_SPEED:g}] m/s, got {speed}")
    start_data = data.get("start", {})
    if not isinstance(start_data, dict):
        raise ScenarioError(f"field 'start': expected an object, got {start_data!r}")
    start_fields = {f.name for f in dataclasses.fields(StartRegion)}
    for k in start_data:
        if k not in start_fields:
            raise ScenarioError(f"field 'start.{k}': unknown (known: {', '.join(sorted(start_fields))})")
    start = StartRegion(**{k: _range(v, f"start.{k}") for k, v in start_data.items()})
    lo, hi = start.path_fraction
    if lo < 0 or hi > 1:
        raise ScenarioError(f"field 'start.path_fraction': expected within [0, 1], got {(lo, hi)}")
    if start.distance[0] <= 0:
        raise ScenarioError(f"field 'start.distance': must be positive, got {start.distance}")
    count = data.get("crowd", 0)
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_CROWD:
        raise ScenarioError(f"field 'crowd': expected a number of other pedestrians (an integer in [0, {MAX_CROWD}]), "
                            f"got {count!r}")
    scenario = Scenario(
        name=data["name"], size=size, walls=walls, boxes=boxes, circles=circles, path=path,
        corner_radius=corner_radius, speed=speed, start=start, crowd=count,
        crowd_starts=_rows(data, "crowd_starts", 3),
    )
    check_route(scenario)
    check_crowd(scenario, count)
    return scenario


def check_crowd(scenario: Scenario, count: int, radius: float = CROWD_RADIUS) -> None:
    """`count` others of body `radius` [m] must fit the route: at most one per CROWD_SPACING_M of
    it (they start along its lanes, jaxnav.crowd), a body no wider than the route's narrowest gap
    to a wall (a route is only kept ROUTE_CLEARANCE clear), and the scenario's `crowd_starts` (at
    most `count` of them) must lie in the map, clear of walls and obstacles by a body's radius and
    of each other by two, each with a direction of 1 or -1.

    Raises:
      ScenarioError: naming the field, 'crowd' (the count and the room there is), 'crowd_radius'
        or 'crowd_starts[i]'.
    """
    xy, _, ds = smooth_path(np.asarray(scenario.path, np.float64), scenario.corner_radius, 0.05)
    length = ds * (len(xy) - 1)
    room = int(length // CROWD_SPACING_M)
    if count > room:
        raise ScenarioError(f"field 'crowd': {count} other pedestrians do not fit the {length:.1f} m route of "
                            f"'{scenario.name}' (at most {room}: one per {CROWD_SPACING_M:g} m)")
    if count and radius > ROUTE_CLEARANCE:  # the route is only promised ROUTE_CLEARANCE: measure it
        narrowest = float(np.min(clearance(scenario, xy)))
        if radius > narrowest:
            raise ScenarioError(f"crowd_radius: expected a body that fits the route of '{scenario.name}' (at most "
                                f"its narrowest gap to a wall, {narrowest:.2f} m), got {radius:g} m")
    starts = scenario.crowd_starts
    if len(starts) > count:
        raise ScenarioError(f"field 'crowd_starts': {len(starts)} starts for a crowd of {count} (field 'crowd')")
    w, h = scenario.size
    for i, (x, y, direction) in enumerate(starts):
        where = f"field 'crowd_starts[{i}]': ({x:g}, {y:g})"
        if direction not in (1, -1):
            raise ScenarioError(f"{where}: expected a direction of 1 (with the followed person) or -1 (against), "
                                f"got {direction:g}")
        if not (0 <= x <= w and 0 <= y <= h):
            raise ScenarioError(f"{where} is outside the {w:g} x {h:g} m map")
        gap = float(clearance(scenario, np.array([x, y]))[0])
        if gap < radius:
            raise ScenarioError(f"{where} is inside an obstacle" if gap < 0 else
                                f"{where} is {gap:.2f} m from a wall or obstacle; a person needs {radius:g} m")
        for j in range(i):
            apart = math.hypot(x - starts[j][0], y - starts[j][1])
            if apart < 2 * radius:
                raise ScenarioError(f"{where} is {apart:.2f} m from crowd_starts[{j}]; two people need "
                                    f"{2 * radius:g} m between their centres")


# ----------------------------------------------------------------------------------------------
# The route against the map

ROUTE_CLEARANCE = 0.25  # m: the pedestrian's radius; a route closer to a wall or obstacle goes through it
ROBOT_RADIUS = 0.30  # m: the robot must fit beside the route where it may start (plus the lateral offset)


def clearance(scenario: Scenario, points: np.ndarray) -> np.ndarray:
    """(N,) distance [m] from each point (N, 2) to the nearest wall, box or circle; negative
    inside a box or circle."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    best = np.full(len(p), np.inf)
    segments = [list(w) for w in scenario.walls] + [e for b in scenario.boxes for e in box_segments(b)]
    if segments:
        segs = np.asarray(segments, np.float64)
        a, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
        t = np.clip(((p[:, None] - a) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-12), 0.0, 1.0)
        best = np.linalg.norm(a + t[..., None] * e - p[:, None], axis=-1).min(1)
    for x0, y0, x1, y1 in scenario.boxes:
        inside = (p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1)
        best = np.where(inside, -best, best)
    for x, y, r in scenario.circles:
        best = np.minimum(best, np.hypot(p[:, 0] - x, p[:, 1] - y) - r)
    return best


def _nearest_leg(path: np.ndarray, point: np.ndarray) -> int:
    """Index i of the route leg (waypoint i to i + 1) nearest to `point`."""
    a, e = path[:-1], path[1:] - path[:-1]
    t = np.clip(((point - a) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-12), 0.0, 1.0)
    return int(np.argmin(np.linalg.norm(a + t[:, None] * e - point, axis=-1)))


def check_route(scenario: Scenario) -> None:
    """The route must be walkable: distinct consecutive waypoints inside the map, a smoothed path
    at least ROUTE_CLEARANCE from every wall and obstacle, longer than the start distance, and,
    where the robot may start, room for it (ROBOT_RADIUS plus the start's lateral offset).

    Raises:
      ScenarioError: naming the field and the waypoint.
    """
    path = np.asarray(scenario.path, np.float64)
    w, h = scenario.size
    for i, (x, y) in enumerate(path):
        if not (0 <= x <= w and 0 <= y <= h):
            raise ScenarioError(f"field 'path[{i}]': waypoint ({x:g}, {y:g}) is outside the {w:g} x {h:g} m map")
        if i and np.array_equal(path[i], path[i - 1]):
            raise ScenarioError(f"field 'path[{i}]': waypoint ({x:g}, {y:g}) repeats path[{i - 1}]")
    xy, _, ds = smooth_path(path, scenario.corner_radius, 0.05)
    length = ds * (len(xy) - 1)
    gap = clearance(scenario, xy)
    worst = int(np.argmin(gap))
    if gap[worst] < ROUTE_CLEARANCE:
        i = _nearest_leg(path, xy[worst])
        where = "through an obstacle" if gap[worst] < 0 else f"{gap[worst]:.2f} m from a wall or obstacle"
        raise ScenarioError(
            f"field 'path[{i}]': the route from waypoint {i} ({path[i][0]:g}, {path[i][1]:g}) to {i + 1} passes "
            f"{where} at ({xy[worst][0]:.2f}, {xy[worst][1]:.2f}); it needs {ROUTE_CLEARANCE} m of clearance")
    start = scenario.start
    if length <= start.distance[1]:
        raise ScenarioError(f"field 'path': the route is {length:.2f} m long, not longer than the start distance "
                            f"{start.distance[1]:g} m (no room for the robot behind the pedestrian)")
    need = ROBOT_RADIUS + max(abs(start.lateral[0]), abs(start.lateral[1]))
    robot_s = np.arange(len(xy)) * ds
    may_start = robot_s <= start.path_fraction[1] * (length - start.distance[0])
    tight = may_start & (gap < need)
    if tight.any():
        k = int(np.flatnonzero(tight)[0])
        i = _nearest_leg(path, xy[k])
        raise ScenarioError(
            f"field 'path[{i}]': the robot may start at ({xy[k][0]:.2f}, {xy[k][1]:.2f}), on the leg from waypoint "
            f"{i}, {gap[k]:.2f} m from a wall or obstacle; it needs {need:.2f} m (robot radius {ROBOT_RADIUS} m plus "
            f"the start's lateral offset)")


def box_segments(box: tuple[float, float, float, float]) -> list[tuple[float, float, float, float]]:
    x0, y0, x1, y1 = box
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def smooth_path(
    waypoints: np.ndarray, corner_radius: float, ds: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rounds the polyline's corners with circular arcs and samples it every `ds` metres.

    Returns:
      points (P, 2) [m], headings (P,) [rad], equally spaced in arc length, and that
      spacing [m] (`ds` or a little less, so that the last point is the path's end).
    """
    pts = [p for i, p in enumerate(waypoints) if i == 0 or np.any(p != waypoints[i - 1])]
    pts = np.asarray(pts, np.float64)
    pieces: list[np.ndarray] = []  # dense samples, 1 cm apart, concatenated then resampled
    cursor = pts[0]
    for i in range(1, len(pts)):
        a, b = pts[i - 1], pts[i]
        d_in = (b - a) / np.linalg.norm(b - a)
        if i + 1 < len(pts):
            d_out = (pts[i + 1] - b) / np.linalg.norm(pts[i + 1] - b)
            turn = math.atan2(d_in[0] * d_out[1] - d_in[1] * d_out[0], d_in @ d_out)
            half_seg = 0.5 * min(np.linalg.norm(b - a), np.linalg.norm(pts[i + 1] - b))
            tangent = abs(math.tan(turn / 2))
            radius = min(corner_radius, half_seg / tangent) if tangent > 1e-9 else 0.0
            cut = radius * tangent
        else:
            turn, radius, cut = 0.0, 0.0, 0.0
        end = b - d_in * cut
        n = max(2, int(np.ceil(np.linalg.norm(end - cursor) / 0.01)) + 1)
        pieces.append(np.linspace(cursor, end, n))
        if radius > 0:
            normal = np.array([-d_in[1], d_in[0]]) * np.sign(turn)
            centre = end + normal * radius
            a0 = math.atan2(*(end - centre)[::-1])
            m = max(2, int(np.ceil(abs(turn) * radius / 0.01)) + 1)
            ang = a0 + np.linspace(0.0, turn, m)
            pieces.append(centre + radius * np.stack([np.cos(ang), np.sin(ang)], -1))
            cursor = pieces[-1][-1]
        else:
            cursor = end
    dense = np.concatenate(pieces)
    step = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    s_table = np.linspace(0.0, s[-1], max(2, math.ceil(s[-1] / ds) + 1))
    xy = np.stack([np.interp(s_table, s, dense[:, 0]), np.interp(s_table, s, dense[:, 1])], -1)
    grad = np.gradient(xy, axis=0)
    heading = np.arctan2(grad[:, 1], grad[:, 0])
    return xy, heading, float(s_table[1])
