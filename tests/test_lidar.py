import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import lidar
from jaxnav.scenario import Scenario, box_segments, paper_scenario
from jaxnav.world import build_world

FOV = math.radians(240.0)
BEAMS = 683
PED_R = 0.25


def reference_scan(segments, circles, pose, angles):
    """Slow, obvious float64 ray casting: every beam against every segment and circle."""
    d = np.stack([np.cos(pose[2] + angles), np.sin(pose[2] + angles)], -1)  # (N, 2)
    o = np.asarray(pose[:2], np.float64)
    best = np.full(len(angles), np.inf)
    for x0, y0, x1, y1 in segments:
        a, e = np.array([x0, y0]) - o, np.array([x1 - x0, y1 - y0])
        den = d[:, 0] * e[1] - d[:, 1] * e[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (a[0] * e[1] - a[1] * e[0]) / den
            t = (a[0] * d[:, 1] - a[1] * d[:, 0]) / den
        hit = (np.abs(den) > 1e-12) & (s > 0) & (t >= 0) & (t <= 1)
        best = np.where(hit, np.minimum(best, s), best)
    for cx, cy, r in circles:
        c = np.array([cx, cy]) - o
        proj = d @ c
        disc = proj**2 - (c @ c - r * r)
        s = proj - np.sqrt(np.maximum(disc, 0))
        best = np.where((disc >= 0) & (s > 0), np.minimum(best, s), best)
    return best


def random_scenario(rng) -> Scenario:
    walls = [(0, 0, 10, 0), (10, 0, 10, 10), (10, 10, 0, 10), (0, 10, 0, 0)]
    walls += [tuple(rng.uniform(0.5, 9.5, 4)) for _ in range(4)]
    boxes = []
    for _ in range(3):
        x, y = rng.uniform(1, 8, 2)
        w, h = rng.uniform(0.3, 2.0, 2)
        boxes.append((x, y, x + w, y + h))
    circles = [(*rng.uniform(1, 9, 2), rng.uniform(0.1, 0.6)) for _ in range(3)]
    return Scenario("random", (10.0, 10.0), tuple(walls), tuple(boxes), tuple(circles), ((1.0, 1.0), (9.0, 9.0)))


def all_segments(scenario):
    segs = list(scenario.walls)
    for box in scenario.boxes:
        segs += box_segments(box)
    return np.asarray(segs, np.float64)


def free_pose(rng, scenario, margin=0.1):
    segs = all_segments(scenario)
    while True:
        p = rng.uniform(0.2, scenario.size[0] - 0.2, 2)
        inside = any(x0 - margin < p[0] < x1 + margin and y0 - margin < p[1] < y1 + margin for x0, y0, x1, y1 in scenario.boxes)
        near_circle = any(np.hypot(p[0] - x, p[1] - y) < r + margin for x, y, r in scenario.circles)
        a, e = segs[:, :2], segs[:, 2:] - segs[:, :2]
        t = np.clip(((p - a) * e).sum(1) / (e * e).sum(1), 0, 1)
        near_seg = np.linalg.norm(a + t[:, None] * e - p, axis=1).min() < margin
        if not (inside or near_circle or near_seg):
            return np.array([p[0], p[1], rng.uniform(-np.pi, np.pi)])


def ours(world, pose, ped):
    local = lidar.local_obstacles(world, jnp.asarray(pose, jnp.float32), jnp.asarray(ped, jnp.float32), PED_R)
    return local, np.asarray(lidar.scan(local, lidar.beam_directions(FOV, BEAMS)), np.float64)


def grazing(segments, circles, pose, angles, eps=1e-5, jump=1e-2):
    """Beams whose reference range jumps under a tiny rotation: they graze an end or an edge,
    where float32 and float64 may rightly disagree on hit or miss."""
    lo = reference_scan(segments, circles, pose, angles - eps)
    hi = reference_scan(segments, circles, pose, angles + eps)
    same = np.isclose(lo, hi, atol=jump, rtol=0) | (np.isinf(lo) & np.isinf(hi))
    return ~same


@pytest.mark.parametrize("seed", range(6))
def test_scan_matches_a_numpy_reference_on_random_maps(seed):
    rng = np.random.default_rng(seed)
    scenario = random_scenario(rng)
    full = build_world(scenario, sensor_radius=100.0)  # no culling
    culled = build_world(scenario, sensor_radius=5.6 + 0.5)
    angles = np.linspace(-FOV / 2, FOV / 2, BEAMS)
    for _ in range(8):
        pose = free_pose(rng, scenario)
        ped = free_pose(rng, scenario, margin=PED_R + 0.1)[:2]
        if np.hypot(*(ped - pose[:2])) < PED_R + 0.1:
            continue
        circles = list(scenario.circles) + [(ped[0], ped[1], PED_R)]
        ref = reference_scan(all_segments(scenario), circles, pose, angles)
        skip = grazing(all_segments(scenario), circles, pose, angles)
        assert skip.mean() < 0.01
        _, got = ours(full, pose, ped)
        both_inf = np.isinf(ref) & np.isinf(got)
        err = np.where(both_inf | skip, 0.0, np.abs(ref - got))
        assert err.max() < 1e-4, f"pose {pose}: max error {err.max()} at beam {err.argmax()}"
        # The visibility grid drops only what lies beyond the sensor's range.
        _, got_culled = ours(culled, pose, ped)
        err = np.where(skip, 0.0, np.abs(np.minimum(ref, 5.6) - np.minimum(got_culled, 5.6)))
        assert err.max() < 1e-4, f"culled, pose {pose}: max error {err.max()}"


def _one_wall(x_wall=7.0):
    return Scenario("wall", (10.0, 10.0), ((x_wall, 0.0, x_wall, 10.0),), (), (), ((1.0, 1.0), (2.0, 1.0)))


def test_a_wall_2_m_ahead_reads_2_m():
    world = build_world(_one_wall(), sensor_radius=100.0)
    pose, far_ped = np.array([5.0, 5.0, 0.0]), np.array([-50.0, -50.0])
    local, got = ours(world, pose, far_ped)
    angles = np.linspace(-FOV / 2, FOV / 2, BEAMS)
    centre = BEAMS // 2
    assert abs(got[centre] - 2.0) < 1e-5
    front = np.abs(angles) < math.atan2(5.0, 2.0) - 0.01
    np.testing.assert_allclose(got[front], 2.0 / np.cos(angles[front]), rtol=1e-5)
    assert np.isinf(got[np.abs(angles) > math.pi / 2]).all()
    near = lidar.nearest(local, FOV)
    assert abs(float(near.distance) - 2.0) < 1e-5 and abs(float(near.bearing)) < 1e-5


def test_the_blind_side_is_not_seen_but_counts_for_clearance():
    world = build_world(_one_wall(4.0), sensor_radius=100.0)
    local, _ = ours(world, np.array([5.0, 5.0, 0.0]), np.array([-50.0, -50.0]))  # wall 1 m behind
    near = lidar.nearest(local, FOV)
    # The wall's nearest point is behind; the closest point inside the 240 deg view is at +-120 deg.
    assert abs(float(near.distance) - 1.0 / math.cos(math.radians(60))) < 1e-4
    assert abs(abs(float(near.bearing)) - FOV / 2) < 1e-4
    assert abs(float(lidar.clearance(local)) - 1.0) < 1e-5


@pytest.mark.parametrize("seed", range(3))
def test_policy_path_d_obs_is_the_scan_minimum_within_beam_resolution(seed):
    rng = np.random.default_rng(100 + seed)
    spacing = FOV / (BEAMS - 1)
    scenarios = [paper_scenario(), random_scenario(rng)]
    for scenario in scenarios:
        world = build_world(scenario, sensor_radius=6.1)
        for _ in range(25):
            pose = free_pose(rng, scenario)
            ped = free_pose(rng, scenario, margin=PED_R + 0.1)[:2]
            local, scan = ours(world, pose, ped)
            near = lidar.nearest(local, FOV)
            d = float(near.distance)
            assert d <= scan.min() + 1e-5  # nothing in the view is closer than the nearest point
            assert scan.min() - d <= 2 * d * spacing + 1e-4, f"{scenario.name} pose {pose}"


def test_env_d_obs_and_theta_obs_are_the_closest_return_of_a_dense_reference_scan(quiet_env):
    """The env's observation against the float64 reference cast with 48,001 beams over the
    240 deg view (0.005 deg apart), from the env's own start poses."""
    scenario = paper_scenario()
    angles = np.linspace(-FOV / 2, FOV / 2, 48_001)
    reset = jax.jit(quiet_env.reset)
    for k in range(12):
        state = reset(jax.random.key(k))
        pose, ped = np.asarray(state.pipeline_state.pose, np.float64), np.asarray(state.pipeline_state.ped_xy)
        ref = reference_scan(all_segments(scenario), list(scenario.circles) + [(ped[0], ped[1], PED_R)], pose, angles)
        i = int(np.argmin(ref))
        assert abs(float(state.obs[4]) - min(ref[i], 5.6)) < 1e-4, k
        if ref[i] < 5.6:
            assert abs(float(state.obs[5]) - angles[i]) < 0.01, k


def test_scan_mode_reports_every_beam_and_its_minimum():
    env = jaxnav.make_env(lidar_mode="scan", lidar_noise=0.0, num_beams=181)
    state = jax.jit(env.reset)(jax.random.key(0))
    scan = np.asarray(state.info["scan"])
    assert scan.shape == (181,)
    assert (scan >= 0.02).all() and (scan <= 5.6).all()
    assert abs(float(state.obs[4]) - scan.min()) < 1e-6
