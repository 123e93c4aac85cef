"""The event camera: rendering, the DVS pixel model, its SAE paths (dense, listed, count window),
AEDAT4 and the CLI."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import eventcam
from jaxnav.eventcam import demo, dvs, recordings, render, sae

H, W = 12, 40


def _edge(position):
    """Bright (0.8) left of column `position`, dark (0.2) right of it."""
    x = jnp.arange(W)[None, :] + 0.5
    return jnp.broadcast_to(jnp.where(x < position, 0.8, 0.2), (H, W)).astype(jnp.float32)


def _run(params, frames, key=0, every_event=True):
    """frames: a list of (H, W) intensities, the first seen at power-on at t = 0, then 2.5 ms apart."""
    pixels = dvs.power_on(params, jax.random.key(key), frames[0], 0.0)
    times = 2500.0 * jnp.arange(1, len(frames))
    return dvs.simulate(params, pixels, jnp.stack(frames[1:]), times, jax.random.key(key + 1), every_event)


def _listed(dense, capacity=20_000):
    e, count = dvs.events_of(dense, capacity)
    n = int(e.valid.sum())
    assert n == int(count)
    return tuple(np.asarray(a[:n]) for a in (e.t, e.x, e.y, e.p))


def test_still_scene_gives_no_events_except_noise():
    still = [_edge(20.0)] * 5
    _, dense = _run(dvs.PRESETS["clean"], still)
    assert int(dvs.events_of(dense, 100)[1]) == 0
    assert float(jnp.max(dvs.sae_of(dense, 0.0, 10_000.0))) == 0.0
    # The noisy preset fires at about its shot-noise rate: 5 Hz x 90k pixels x 0.3 s.
    params = dvs.PRESETS["noisy"]
    h, w = 260, 346
    frames = jnp.full((40, h, w), 0.5)
    pixels = dvs.power_on(params, jax.random.key(0), frames[0], 0.0)
    counts = 0
    for i in range(3):  # 3 windows of 100 ms
        pixels, dense = dvs.simulate(params, pixels, frames, 100_000.0 * i + 2500.0 * jnp.arange(1, 41),
                                     jax.random.key(i), True)
        counts += int(dvs.events_of(dense, 20_000)[1])
    expected = params.shot_rate_hz * h * w * 0.3
    assert 0.9 * expected < counts < 1.2 * expected  # leak adds a little on top


def test_moving_edge_fires_on_where_it_brightens_and_off_where_it_darkens():
    params = dvs.DVSParams(sigma_c=0.0)
    forward = [_edge(10.0 + 2 * i) for i in range(5)]  # the bright side grows right: 2 px per sub-frame
    _, dense = _run(params, forward)
    t, x, y, p = _listed(dense)
    assert set(p) == {1} and set(x) == set(range(10, 18)) and set(y) == set(range(H))
    assert np.all(np.diff(t) >= 0) and t.min() > 0 and t.max() <= 10_000
    # Each pixel's first event comes while the edge passes it: column 10 + 2i + (0 or 1) in interval i.
    first = {c: t[x == c].min() for c in set(x)}
    for c, t_first in first.items():
        assert 2500 * ((c - 10) // 2) < t_first <= 2500 * ((c - 10) // 2 + 1)
    # log(0.81 / 0.21) / 0.2 = 6.7: six crossings per pixel, 370 us apart; 1 ms refractory keeps 2.
    assert all(np.sum(x == c) == 2 * H for c in set(x))
    backward = forward[::-1]
    _, dense = _run(params, backward)
    t, x, y, p = _listed(dense)
    assert set(p) == {0} and set(x) == set(range(10, 18))


def test_refractory_period_and_threshold_set_the_event_count():
    jump = [jnp.full((H, W), 0.2), jnp.full((H, W), 0.8)]  # +1.35 in log intensity in one interval
    for refractory, expected in ((0.0, 6), (1000.0, 2), (3000.0, 1)):
        _, dense = _run(dvs.DVSParams(sigma_c=0.0, refractory_us=refractory, max_per_interval=8), jump)
        assert int(dvs.events_of(dense, 10_000)[1]) == expected * H * W, refractory


def test_dense_sae_equals_the_sae_of_the_listed_events():
    rng = np.random.default_rng(0)
    frames = [jnp.asarray(rng.uniform(0.1, 0.9, (H, W)), jnp.float32)]
    for _ in range(4):
        frames.append(jnp.clip(frames[-1] * jnp.asarray(rng.uniform(0.6, 1.5, (H, W)), jnp.float32), 0.02, 1.0))
    params = dvs.PRESETS["noisy"].replace(shot_rate_hz=2000.0)
    _, dense = _run(params, frames)
    _, latest_only = _run(params, frames, every_event=False)
    fast = np.asarray(dvs.sae_of(dense, 0.0, 10_000.0))
    np.testing.assert_array_equal(fast, np.asarray(dvs.sae_of(latest_only, 0.0, 10_000.0)))
    t, x, y, p = _listed(dense)
    assert len(t) > 100
    slow = np.asarray(sae.fixed_time(sae.pad(t, x, y, p), 10_000, 10_000, width=W, height=H))
    np.testing.assert_allclose(fast, slow, atol=255 / 10_000 + 1e-3)  # listed times are rounded to 1 us


def test_render_sees_a_wall_ahead_at_its_distance_and_the_floor_below(env):
    wall = jnp.array([[3.0, -10.0, 3.0, 10.0]])  # 3 m ahead, across the whole view
    nobody = render.figure(jnp.array([-50.0, 0.0]), 0.0, 0.0)
    frame = render.render(env.params, render.View(), wall, jnp.zeros((0, 3)), jnp.zeros(3), nobody)
    depth = np.asarray(frame.depth)
    np.testing.assert_allclose(depth[100, :], 3.0, rtol=1e-5)  # above the horizon: the wall
    v = 250  # below the horizon, the floor at mount * fy / (v + 0.5 - cy) when nearer than the wall
    np.testing.assert_allclose(depth[v, 173], 0.8 * 293.0 / (v + 0.5 - 130.0), rtol=1e-4)
    assert not frame.mask.any() and np.all(np.asarray(frame.box) == -1)
    assert float(frame.intensity.min()) > 0.0 and float(frame.intensity.max()) <= 1.0


def test_render_box_matches_the_cylinder_that_jaxnav_detects(env):
    """The figure's tight box and the jaxnav camera's box (a 0.25 m cylinder, 1.75 m tall) agree
    to a few pixels in width and centre, for a pedestrian 2.5 m ahead."""
    from jaxnav import camera, lidar

    params = env.params
    pose = jnp.array([2.0, 6.0, 0.0])
    ped_xy = jnp.array([4.5, 6.1])
    frame = render.render(params, render.View(), jnp.zeros((0, 4)), jnp.zeros((0, 3)), pose,
                          render.figure(ped_xy, 0.0, 0.0))
    local = lidar.local_obstacles(params.world, pose, ped_xy, params.person.ped_radius)
    target = camera.observe_target(params, local, jnp.zeros(2), jnp.zeros(2))
    u0, v0, u1, v1 = np.asarray(frame.box)
    assert abs(0.5 * (u0 + u1) - float(target.x_box)) < 3.0
    assert abs((u1 - u0) - float(target.box[2] - target.box[0])) < 0.35 * float(target.box[2] - target.box[0])
    assert v1 > 200 and v0 < 60  # feet low in the image, head high
    assert np.asarray(frame.mask)[int(v0):int(v1), int(u0):int(u1)].mean() > 0.3


def test_render_draws_the_others_in_their_own_looks_hiding_and_hidden(env):
    """Two others: one 1.5 m ahead hides the followed person (2.5 m ahead) but for a sliver, one
    3.5 m ahead to the side is seen whole; each gets its own box, and the followed person's mask
    keeps only what they leave of it."""
    params = env.params
    pose = jnp.array([2.0, 6.0, 0.0])
    followed = render.figure(jnp.array([4.5, 6.0]), 0.0, 0.0)
    xy = jnp.array([[3.5, 6.1], [5.5, 5.0]])
    others = jax.vmap(render.figure)(xy, jnp.zeros(2), jnp.array([0.0, 1.5]), render.crowd_looks(2))
    alone = render.render(params, render.View(), jnp.zeros((0, 4)), jnp.zeros((0, 3)), pose, followed)
    frame = render.render(params, render.View(), jnp.zeros((0, 4)), jnp.zeros((0, 3)), pose, followed, others)
    assert alone.others_box.shape == (0, 4) and frame.others_box.shape == (2, 4)
    near, side = np.asarray(frame.others_box)
    assert near[0] >= 0 and side[0] >= 0
    assert side[0] > near[2] - 5  # the one to the side (y 1 m to the right) is right of the near one
    assert np.asarray(frame.mask).sum() < 0.2 * np.asarray(alone.mask).sum()  # hidden but for a sliver
    assert not (np.asarray(frame.mask) & ~np.asarray(alone.mask)).any()  # seen only where it stands
    looks = render.crowd_looks(8)
    assert len({round(float(h), 3) for h in looks.height}) == 8  # each its own height


def test_aedat4_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    n = 2000
    ev = np.stack([np.sort(rng.integers(0, 50_000, n)) + 1_700_000_000_000_000, rng.integers(0, 346, n),
                   rng.integers(0, 260, n), rng.integers(0, 2, n)], 1).astype(np.int64)
    path = tmp_path / "rec.aedat4"
    recordings.write_aedat4(path, ev)
    back, size = recordings.read_aedat4(path)
    assert size == (346, 260)
    np.testing.assert_array_equal(back, ev)
    frames = recordings.windows_of(back, *size)
    assert frames.shape == (5, 2, 260, 346)
    # A reference written another way: window 2 is (20, 30] ms after the first event; each pixel
    # and polarity holds 255 (t_last - 20 ms) / 10 ms of its latest event there.
    t = back[:, 0] - back[0, 0]
    want = np.zeros((2, 260, 346))
    for (ti, x, y, p) in zip(t, back[:, 1], back[:, 2], back[:, 3]):
        if 20_000 < ti <= 30_000:
            want[p, y, x] = 255.0 * (ti - 20_000) / 10_000
    np.testing.assert_allclose(frames[2], want, atol=1e-3)


def test_broken_aedat4_files_are_reported_by_name(tmp_path):
    junk = tmp_path / "junk.aedat4"
    junk.write_bytes(b"garbage" * 20)
    with pytest.raises(recordings.EventFileError, match="junk.aedat4: not a readable AEDAT4 file"):
        recordings.read_aedat4(junk)
    with pytest.raises(recordings.EventFileError, match="missing.aedat4: no such file"):
        recordings.read_aedat4(tmp_path / "missing.aedat4")


def test_cli_renders_a_demo_and_converts_recordings(tmp_path, capsys):
    from jaxnav.eventcam.__main__ import main  # in this process: the worker's compiled env is shared

    out = tmp_path / "demo"
    main(["--out", str(out), "--seconds", "0.1"])
    assert "10 windows of 10 ms" in capsys.readouterr().out
    assert len(list(out.glob("sae_*.png"))) == 10 and (out / "sae.mp4").stat().st_size > 0
    demo_events = recordings.check_events(np.load(out / "events.npy"), "events.npy")
    assert len(demo_events) > 0

    recordings.write_aedat4(tmp_path / "rec.aedat4", demo_events)
    main(["--aedat4", str(tmp_path / "rec.aedat4"), "--out", str(tmp_path / "real")])
    assert len(list((tmp_path / "real").glob("sae_*.png"))) >= 9

    bad = tmp_path / "pedro"
    bad.mkdir()
    np.save(bad / "s1.npy", np.zeros((3, 5), np.int64))
    with pytest.raises(SystemExit, match=r"s1.npy: expected an \(N, 4\) array"):
        main(["--pedro", str(bad), "--out", str(tmp_path / "p")])


@pytest.mark.slow
def test_few_subframes_count_and_report_the_events_they_drop(env):
    """At 1 sub-frame per 10 ms a pixel can pass 11 events an interval (1 ms refractory) but
    keeps 3: the run counts what it dropped and says so; at 4 sub-frames nothing is dropped."""
    assert dvs.slots_needed(dvs.PRESETS["clean"], 10_000) == 11 and dvs.slots_needed(dvs.PRESETS["clean"], 2500) == 3
    drive = demo.drive(env, lambda obs, key: jnp.array([1.0, 1.0]), jax.random.key(0), 4)  # speeding up, turning
    said = []
    *_, dropped = demo.record(env, drive, jax.random.key(1), 20, subframes=1, log=said.append)
    assert dropped["slots"] > 0 and len(said) == 1 and f"{dropped['slots']} events dropped" in said[0]
    *_, dropped = demo.record(env, drive, jax.random.key(1), 20, subframes=4, log=said.append)
    assert dropped["slots"] == 0 and len(said) == 1


def test_the_camera_uses_the_envs_intrinsics():
    """One owner per number: a longer focal length in the env renders the same wall edge further
    from the image centre."""
    wall = jnp.array([[3.0, 0.5, 3.0, 10.0]])  # 3 m ahead, from 0.5 m left of the axis outwards
    nobody = render.figure(jnp.array([-50.0, 0.0]), 0.0, 0.0)
    for fx in (293.0, 400.0):
        params = jaxnav.make_env(davis=jaxnav.camera.DAVIS346.replace(fx=fx)).params
        frame = render.render(params, render.View(), wall, jnp.zeros((0, 3)), jnp.zeros(3), nobody)
        row = np.asarray(frame.depth)[100]
        edge = np.flatnonzero(row < 3.5).max() + 1  # the first column right of the wall's end
        assert abs(edge - (173 - fx * 0.5 / 3.0)) <= 1.0, fx


def test_the_count_window_matches_the_sorted_events_fixed_count_sae():
    preset, key = dvs.PRESETS["clean"], jax.random.key(0)
    h, w, s = 20, 30, 8
    base = jax.random.uniform(key, (h, w), minval=0.1, maxval=1.0)
    images = jnp.stack([base * (1 + 0.5 * jnp.sin(0.7 * i + 0.3 * jnp.arange(w)[None, :])) for i in range(1, s + 1)])
    _, dense = dvs.simulate(preset, dvs.power_on(preset, key, base, 0.0), images, 2500.0 * jnp.arange(1, s + 1), key)
    events, made = dvs.events_of(dense, 100_000)
    assert int(made) > 2000
    for count in (500, 5000):
        sorted_sae = np.asarray(sae.fixed_count(events, jnp.int32(s * 2500), count, w, h))
        ours = np.asarray(eventcam.count_window(dense, count))
        assert ((sorted_sae > 0) != (ours > 0)).sum() <= 0.02 * (sorted_sae > 0).sum(), count
        assert np.abs(sorted_sae - ours).max() < 12  # of 255: the start placed to 1/32 of a sub-frame


@pytest.mark.parametrize("batch", [1, 3])
def test_a_batch_of_episodes_one_after_another_is_the_vmapped_batch(batch):
    """`eventcam.one_after_another` (how `eventcam.batched` runs the events: a batch's pixel
    arrays outgrow the cache) gives each episode's events bit for bit as vmapping does."""
    params = dvs.PRESETS["noisy"]
    frames = jnp.stack([jnp.stack([_edge(5.0 + 3 * k + 2 * s) for s in range(5)]) for k in range(batch)])
    keys = jax.random.split(jax.random.key(3), batch)
    pixels = jax.vmap(lambda f, k: dvs.power_on(params, k, f[0], 0.0))(frames, keys)
    times = 2500.0 * jnp.arange(1, 5)

    def events(px, f, key):
        return dvs.simulate(params, px, f[1:], times, key, True)

    mapped = jax.jit(eventcam.one_after_another(events))(pixels, frames, keys)
    for a, b in zip(jax.tree.leaves(mapped), jax.tree.leaves(jax.jit(jax.vmap(events))(pixels, frames, keys))):
        np.testing.assert_array_equal(a, b)
    assert int(jnp.sum(mapped[1].dt >= 0)) > 0
