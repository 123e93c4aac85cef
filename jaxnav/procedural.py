"""Procedural scenarios: a seeded generator of maps with a pedestrian route through them.

`generate(seed)` draws one of three layouts, each with outer walls: an open `room` (8-20 x 6-12 m),
a `corridor` (16-24 m long, 5-6.5 m wide) or `two rooms` joined by a doorway (1.8-2.6 m wide)
in a dividing wall. The route is a random walk of waypoints through the free space, with turns
and U-turns that the smoothing rounds (corner radius 1-1.5 m, as the paper's 1.5 m); obstacles (boxes and pillars) are then
placed beside it. Every draw is checked: the smoothed route keeps `clearance` (the robot's radius
plus a margin) from every wall and obstacle, is at least `min_length` long, and passes the
scenario validation (`jaxnav.scenario.check_route`); a draw that fails is redrawn from the same
seed's stream, at most `attempts` times, then `ScenarioError` says which condition failed.

`jaxnav.load_scenario("procedural:SEED")` (`jaxnav.maps`) and every command's `--scenario procedural:SEED` use it.
"""

from __future__ import annotations

import math

import numpy as np

from jaxnav.scenario import ROBOT_RADIUS, Scenario, ScenarioError, StartRegion, check_route, clearance, smooth_path

LAYOUTS = ("room", "corridor", "two rooms")
MARGIN = 0.9  # m beyond the robot's radius that the route keeps from walls and obstacles


def _outer(w: float, h: float) -> list[tuple[float, float, float, float]]:
    return [(0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)]


def _layout(rng, kind: str):
    """Walls, the map size and the regions waypoints are drawn in (with a doorway to pass)."""
    if kind == "room":
        w, h = rng.uniform(8, 20), rng.uniform(6, 12)
        return (w, h), _outer(w, h), None
    if kind == "corridor":
        w, h = rng.uniform(16, 24), rng.uniform(5.0, 6.5)
        return (w, h), _outer(w, h), None
    w, h = rng.uniform(14, 22), rng.uniform(6, 12)
    x, door, y = rng.uniform(0.4 * w, 0.6 * w), rng.uniform(1.8, 2.6), rng.uniform(2.0, h - 2.0)
    walls = _outer(w, h) + [(x, 0, x, y - door / 2), (x, y + door / 2, x, h)]
    return (w, h), walls, (x, y)


def _route(rng, size, door, keep: float, legs: int, narrow: bool) -> list[tuple[float, float]]:
    """Waypoints: a random walk of `legs` moves inside the map (`keep` from its walls): a turn of
    17-97 degrees and a leg of 3-7 m, or (one move in five) a U-turn made of two quarter turns
    around a 2.6-3.6 m leg, so that the way back runs beside the way out (in a corridor, `narrow`:
    turns of 9-34 degrees and U-turns around 2.2-2.8 m); with a doorway, the
    walk crosses it once, straight through, half way along."""
    w, h = size
    lo, hi = np.array([keep, keep]), np.array([w - keep, h - keep])
    point = rng.uniform(lo, hi)
    if door is not None:  # start in the left room
        point[0] = rng.uniform(keep, door[0] - keep)
    points = [point]
    heading = rng.uniform(-math.pi, math.pi)
    for leg in range(legs):
        if door is not None and leg == legs // 2:
            points += [np.array([door[0] - 1.2, door[1]]), np.array([door[0] + 1.2, door[1]])]
            point, heading = points[-1], 0.0
            continue
        for _ in range(20):
            u_turn = rng.uniform() < 0.2
            side = rng.choice([-1.0, 1.0])
            if u_turn:  # two quarter turns around a short leg: the way back runs beside the way out
                turns = [side * math.pi / 2, side * math.pi / 2]
                lengths = [rng.uniform(2.2, 2.8) if narrow else rng.uniform(2.6, 3.6), rng.uniform(3.0, 7.0)]
            else:
                bend = rng.uniform(0.15, 0.6) if narrow else rng.uniform(0.3, 1.7)
                turns, lengths = [side * bend], [rng.uniform(3.0, 7.0)]
            trial, h, ok = [], heading, True
            for turn, length in zip(turns, lengths):
                h += turn
                nxt = (trial[-1] if trial else point) + length * np.array([math.cos(h), math.sin(h)])
                ok &= bool(np.all(nxt >= lo) and np.all(nxt <= hi))
                ok &= door is None or (nxt[0] < door[0] - keep) == (point[0] < door[0])
                trial.append(nxt)
            if ok:
                points += trial
                point, heading = trial[-1], h
                break
    return [(float(x), float(y)) for x, y in points]


def _obstacles(rng, scenario: Scenario, xy: np.ndarray, count: int, keep: float):
    """Up to `count` boxes and pillars beside the route: at a random point of it, off to one side
    by the clearance plus up to 1.2 m, kept only where the whole route stays clear of them
    (6 x `count` tries)."""
    boxes, circles = list(scenario.boxes), list(scenario.circles)
    for _ in range(6 * count):
        if len(boxes) + len(circles) >= count:
            break
        i = rng.integers(0, len(xy) - 1)
        tangent = xy[min(i + 1, len(xy) - 1)] - xy[max(i - 1, 0)]
        normal = np.array([-tangent[1], tangent[0]]) / max(np.linalg.norm(tangent), 1e-9)
        round_ = rng.uniform() < 0.4
        half = rng.uniform(0.15, 0.4) if round_ else rng.uniform(0.25, 0.8)
        centre = xy[i] + rng.choice([-1, 1]) * normal * (keep + half + rng.uniform(0.1, 1.2))
        w, h = scenario.size
        if not (half + 0.3 < centre[0] < w - half - 0.3 and half + 0.3 < centre[1] < h - half - 0.3):
            continue
        if round_:
            trial = (tuple(boxes), tuple(circles + [(float(centre[0]), float(centre[1]), float(half))]))
        else:
            hx, hy = half, rng.uniform(0.25, 0.8)
            box = (float(centre[0] - hx), float(centre[1] - hy), float(centre[0] + hx), float(centre[1] + hy))
            trial = (tuple(boxes + [box]), tuple(circles))
        candidate = Scenario(scenario.name, scenario.size, scenario.walls, trial[0], trial[1], scenario.path,
                             scenario.corner_radius, scenario.speed, scenario.start)
        if clearance(candidate, xy).min() >= keep:
            boxes, circles = list(trial[0]), list(trial[1])
    return tuple(boxes), tuple(circles)


def generate(seed: int, layout: str | None = None, clearance_m: float = ROBOT_RADIUS + MARGIN,
             min_length: float = 25.0, obstacles: tuple[int, int] = (2, 7), attempts: int = 200) -> Scenario:
    """The procedural scenario of `seed` (reproducible: numpy's generator seeded by it).

    Args:
      layout: one of LAYOUTS, or None to draw it.
      clearance_m: m the smoothed route keeps from every wall and obstacle.
      min_length: m, the shortest route accepted.
      obstacles: (low, high) obstacles tried beside the route.
      attempts: draws before giving up.
    Raises:
      ScenarioError: the parameters cannot give a valid map in `attempts` draws (the message
        says which condition failed most).
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ScenarioError(f"seed: expected a non-negative integer, got {seed!r}")
    if layout is not None and layout not in LAYOUTS:
        raise ScenarioError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    if not (clearance_m > 0 and min_length > 0 and attempts >= 1 and 0 <= obstacles[0] <= obstacles[1]):
        raise ScenarioError(f"generate: expected a positive clearance, length and attempts and obstacles (low <= high), "
                            f"got clearance {clearance_m}, min_length {min_length}, obstacles {obstacles}, "
                            f"attempts {attempts}")
    rng = np.random.default_rng([int(seed), 0x5CE7A])
    failures = {"too short": 0, "too close to a wall": 0, "invalid route": 0}
    for _ in range(attempts):
        kind = layout or LAYOUTS[rng.integers(0, len(LAYOUTS))]
        size, walls, door = _layout(rng, kind)
        room = min(size) if door is None else min(size[1], door[0], size[0] - door[0])
        if room <= 2 * clearance_m + 0.5:  # no room for a route that keeps the clearance
            failures["too close to a wall"] += 1
            continue
        path = _route(rng, size, door, clearance_m, legs=int(rng.integers(6, 12)), narrow=kind == "corridor")
        if len(path) < 3:
            failures["too short"] += 1
            continue
        corner = float(rng.uniform(1.0, 1.5))
        empty = Scenario(f"procedural:{seed}", (float(size[0]), float(size[1])), tuple(walls), (), (), tuple(path),
                         corner, 0.7, StartRegion())
        xy, _, ds = smooth_path(np.asarray(path), corner, 0.05)
        if ds * (len(xy) - 1) < min_length:
            failures["too short"] += 1
            continue
        if clearance(empty, xy).min() < clearance_m:
            failures["too close to a wall"] += 1
            continue
        boxes, circles = _obstacles(rng, empty, xy, int(rng.integers(obstacles[0], obstacles[1] + 1)), clearance_m)
        scenario = Scenario(empty.name, empty.size, empty.walls, boxes, circles, empty.path, corner, 0.7,
                            StartRegion())
        try:
            check_route(scenario)
        except ScenarioError:
            failures["invalid route"] += 1
            continue
        return scenario
    worst = max(failures, key=failures.get)
    raise ScenarioError(f"procedural:{seed}: no valid map in {attempts} draws (clearance {clearance_m} m, "
                        f"min_length {min_length} m; failures: " + ", ".join(f"{k} {v}" for k, v in failures.items())
                        + f"; most: {worst})")
