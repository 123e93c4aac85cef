"""What a real follower perceives (the track, the LIDAR's sectors, the stacked history), the
baseline on it, the oracle and the start rule that keeps every episode winnable."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import lidar, oracle, pedestrian, seeds, start, track
from jaxnav.baseline import make_baseline
from jaxnav.detection import GaussianDetector
from jaxnav.env import OBS_NAMES, make_env
from jaxnav.policies import make_pd_policy
from jaxnav.reward import Cause
from jaxnav.world import pick, pooled
from jaxnav.wrappers import AutoReset, OneEpisode

GEO = track.Geometry(fx=293.0, cx=173.0, ped_radius=0.25, depth_noise_2m=0.02, dt=0.1)
TP = track.TrackParams()


def box_of(x, y):
    """The box column and depth of a person centred at (x, y) in the robot's frame."""
    return 173.0 - 293.0 * y / x, x - 0.25


def walk(state, start_xy, velocity, steps, hidden=(), box=box_of, rng=None):
    """Steps the track with a still robot along a person at constant `velocity`; returns the
    state, the person's last position and how each box was taken."""
    p = np.asarray(start_xy, float)
    hows = []
    for k in range(steps):
        p = p + np.asarray(velocity) * GEO.dt
        x_box, depth = box(*p)
        if rng is not None:
            x_box, depth = x_box + rng.normal() * 3.0, depth + rng.normal() * 0.02
        state, how = track.step(np, TP, GEO, state, 0.0, 0.0, k not in hidden, x_box, depth)
        hows.append(int(how))
    return state, p, hows


def test_track_coasts_through_two_hidden_seconds_and_takes_the_person_back():
    rng = np.random.default_rng(0)
    state = track.init(np, TP, GEO, *box_of(2.0, -1.0))
    state, p, _ = walk(state, (2.0, -1.0), (0.1, 0.5), 40, rng=rng)  # seen for 4 s: the velocity is learnt
    state, p, hows = walk(state, p, (0.1, 0.5), 20, hidden=range(20))  # hidden for 2 s
    assert hows == [0] * 20
    assert np.hypot(*(state.mean[:2] - p)) < 0.3
    assert track.features(np, GEO, state)[4] == pytest.approx(2.0)  # seconds since the last box
    state, p, hows = walk(state, p, (0.1, 0.5), 1)
    assert hows == [2] and np.hypot(*(state.mean[:2] - p)) < 0.1


def test_track_turns_with_the_robot():
    """A still person, the robot turning on the spot: the track's bearing turns the other way."""
    state = track.init(np, TP, GEO, *box_of(2.0, 0.0))
    for _ in range(10):
        state = track.predict(np, TP, GEO, state, 0.0, 0.5)
    assert track.features(np, GEO, state)[1] == pytest.approx(-0.5, abs=1e-5)
    assert track.features(np, GEO, state)[0] == pytest.approx(2.0, abs=1e-5)


def test_a_depth_read_behind_the_person_is_taken_by_its_bearing_only():
    state = track.init(np, TP, GEO, *box_of(2.0, 0.3))
    state, p, _ = walk(state, (2.0, 0.3), (0.3, 0.0), 20)
    x_box, depth = box_of(*(p + (0.03, 0.0)))
    after, how = track.update(np, TP, GEO, state, True, x_box, depth + 1.5)
    assert int(how) == 1
    assert np.hypot(*(after.mean[:2] - (p + (0.03, 0.0)))) < 0.1


def test_a_person_crossing_behind_does_not_take_the_track():
    """The followed person stands at 2 m; another crosses 2 m behind them, and for 2 s every box
    is the other's: the track stays on the followed person."""
    state = track.init(np, TP, GEO, *box_of(2.0, 0.0))
    state, _, _ = walk(state, (2.0, 0.0), (0.0, 0.0), 10)
    state, other, hows = walk(state, (4.0, -1.4), (0.0, 1.4), 20)
    assert hows.count(2) == 0 and hows.count(3) == 0  # never taken whole, never a restart
    assert np.hypot(*(state.mean[:2] - (2.0, 0.0))) < 0.3


def test_the_column_spread_is_the_tracks_position_seen_through_the_camera():
    """track.column_sigma against the columns of positions drawn from the track's covariance."""
    rng = np.random.default_rng(0)
    state, _, _ = walk(track.init(np, TP, GEO, *box_of(2.0, 0.3)), (2.0, 0.3), (0.3, 0.4), 10, hidden=range(3, 10))
    xy = rng.multivariate_normal(state.mean[:2], state.cov[:2, :2], 200_000)
    columns = GEO.cx - GEO.fx * xy[:, 1] / xy[:, 0]
    expected = math.sqrt(np.var(columns) + TP.box_sigma_px ** 2)
    assert state.since == 7 and expected > 2 * TP.box_sigma_px  # it coasted: the spread is the track's
    assert float(track.column_sigma(np, TP, GEO, state)) == pytest.approx(expected, rel=0.05)  # linearised: 3 % low here


def test_track_jax_and_numpy_agree():
    state = track.init(np, TP, GEO, *box_of(2.0, -0.5))
    args = (0.4, 0.2, True, 190.0, 1.9)
    want, how = track.step(np, TP, GEO, state, *args)
    got, got_how = jax.jit(lambda s: track.step(jnp, TP, GEO, s, *args))(jax.tree.map(jnp.asarray, state))
    np.testing.assert_allclose(got.mean, want.mean, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got.cov, want.cov, rtol=1e-4, atol=1e-7)
    assert int(got_how) == int(how)


def test_the_filters_products_are_matrix_products():
    """track's sums of products, written so that XLA fuses them, against NumPy's matmul."""
    rng = np.random.default_rng(0)
    for shapes in (((4, 4), (4, 4)), ((4, 2), (2, 2)), ((4, 2), (2,)), ((4,), (4, 4)), ((4, 4), (4,)), ((4,), (4,))):
        a, b = (rng.normal(size=s) for s in shapes)
        np.testing.assert_allclose(track._mm(a, b), a @ b, rtol=1e-12, atol=1e-12, err_msg=str(shapes))


def test_sectors_match_a_dense_scan():
    env = make_env("procedural:1000000-1000016", crowd=3)  # held-out maps, with others about
    fov = env.params.lidar.lidar_fov
    count, beams = 8, 4001
    edges = np.linspace(-fov / 2, fov / 2, count + 1)
    angles = jnp.asarray(np.stack([np.linspace(edges[j], edges[j + 1], beams) for j in range(count)]).ravel())
    directions = jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)

    @jax.jit
    @jax.vmap
    def both(sim):
        from jaxnav.world import pick

        local = lidar.local_obstacles(pick(env.params.world, sim.world_id), sim.pose, sim.ped_xy, 0.25,
                                      jnp.concatenate([sim.crowd.xy, jnp.full((3, 1), 0.25)], -1))
        return lidar.sectors(local, fov, count), lidar.scan(local, directions).reshape(count, beams).min(-1)

    got, dense = (np.asarray(x) for x in both(jax.jit(OneEpisode(env, 16).reset)(jax.random.key(3)).pipeline_state))
    for i, j in np.ndindex(got.shape):
        if np.isinf(dense[i, j]):
            assert np.isinf(got[i, j])
        else:
            assert got[i, j] <= dense[i, j] + 1e-4 and dense[i, j] - got[i, j] < 5e-3, (i, j, got[i, j], dense[i, j])


def test_stacked_observation_restarts_with_the_episode():
    env = make_env("paper", detector=GaussianDetector(), stack=3, track=True, sectors=4, time_limit=2.0)
    one = len(OBS_NAMES) + len(track.FEATURES) + 4
    assert env.observation_size == 3 * one and env.obs_names[one] == "v_r@-1"
    batch = AutoReset(env, 2)
    b = jax.jit(batch.reset)(jax.random.key(0))
    first = np.asarray(b.state.obs)
    np.testing.assert_array_equal(first[:, one:2 * one], first[:, :one])
    policy = jax.jit(jax.vmap(make_pd_policy(env.params)))
    step = jax.jit(batch.step)
    previous = first
    for t in range(25):  # the time limit ends every episode at step 20
        b = step(b, policy(b.state.obs))
        obs = np.asarray(b.state.obs)
        if t == 19:
            assert np.all(np.asarray(b.done))
            np.testing.assert_array_equal(obs[:, one:2 * one], obs[:, :one])  # a fresh start repeats itself
            np.testing.assert_array_equal(obs[:, 2 * one:], obs[:, :one])
            assert np.all(obs[:, len(OBS_NAMES) + 4] == 0.0)  # the track starts afresh: no time since a box
        else:
            np.testing.assert_array_equal(obs[:, one:2 * one], previous[:, :one])
        previous = obs


def test_observation_options_are_checked():
    for bad, message in (({"sectors": -1}, "sectors"), ({"stack": 0}, "stack"), ({"track": 1}, "track")):
        with pytest.raises(ValueError, match=message):
            make_env("paper", **bad)


def baseline_obs(env, sectors):
    n = len(OBS_NAMES)
    obs = np.zeros(env.observation_size, np.float32)
    obs[:6] = (0.5, 0.0, 173.0, 2.0, 5.6, 0.0)
    obs[n:n + 5] = (2.25, 0.0, 0.0, 0.1, 0.0)  # the followed person at 2 m, straight ahead
    obs[n + 5:] = sectors
    return jnp.asarray(obs)


def test_baseline_stops_for_someone_close_ahead_and_not_for_someone_beside():
    env = make_env("paper", track=True, sectors=8)
    policy = make_baseline(env)
    centres = np.asarray(lidar.sector_centres(env.params.lidar.lidar_fov, 8))
    ahead = np.where(np.abs(centres) < 0.5, 0.8 - 0.25, 5.6)  # a body 0.8 m ahead (its surface 0.55 m)
    assert float(policy(baseline_obs(env, ahead))[0]) == -1.0  # braking as hard as it can
    beside = np.where(np.abs(centres - math.pi / 2) < 0.3, 3.0 - 0.25, 5.6)  # one 3 m to the left
    assert float(policy(baseline_obs(env, beside))[0]) > 0.0
    with pytest.raises(ValueError, match="track=True"):
        make_baseline(make_env("paper"))


def test_every_start_lets_the_person_reach_the_end_in_time():
    env = make_env("heldout")
    states = jax.jit(OneEpisode(env, 512).reset)(jax.random.key(1)).pipeline_state
    reach = jax.vmap(lambda w: pedestrian.reach(w, env.params.task.time_limit - start.FINISH_S))(states.walk)
    remaining = env.params.world.path_length[states.world_id] - states.ped_s
    assert np.all(np.asarray(remaining) <= np.asarray(reach) + 1e-3)
    paper = make_env("paper")  # the paper's constant walk reaches every end: its starts are as drawn
    s0 = jax.jit(OneEpisode(paper, 64).reset)(jax.random.key(1)).pipeline_state.ped_s
    assert float(np.max(s0)) < 0.61 * float(paper.params.world.path_length) + 2.5


@pytest.mark.slow
def test_the_oracle_wins_every_start_of_a_held_out_sample():
    env = make_env("heldout", detector=GaussianDetector())
    cause = oracle.episodes(env, seeds.stream(0, "evaluation"), 24).cause
    lost = [(i, Cause(int(c)).name) for i, c in enumerate(cause) if c != Cause.PATH_END]
    assert not lost, f"the oracle loses held-out starts {lost}"


def test_state_policies_need_their_params():
    from jaxnav.rollout import episodes

    env = make_env("paper")
    with pytest.raises(ValueError, match="reads"):
        episodes(env, lambda p, s, k: jnp.zeros(2), jax.random.key(0), 2, 2, reads="truth")
    with pytest.raises(ValueError, match="params"):
        episodes(env, lambda p, s, k: jnp.zeros(2), jax.random.key(0), 2, 2, reads="state")


def test_oracle_command_refuses_bad_policies_before_work(tmp_path, capsys):
    with pytest.raises(SystemExit):
        oracle.main(["--policies", "pd,pd"])
    assert "policies: expected a comma-separated list without repeats" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        oracle.main(["--policies", str(tmp_path), "--scenario", "paper", "--episodes", "1"])
    assert "expected pd, pd-ideal, pd-track, baseline or a checkpoint directory" in str(e.value)


@pytest.mark.parametrize("argv, message", [
    (["--perception", "truth"], "perception: expected 'ideal' or 'shipped', got 'truth'"),
    (["--k-bearing", "-1"], "k_bearing: expected a number >= 0, got -1.0"),
    (["--view-margin", "0.6"], "view_margin: expected a number in [0, 0.5) rad"),
    (["--forecast", "cv"], "forecast: expected 'script', 'constant' or 'track', got 'cv'"),
    (["--forecast", "track"], "forecast: expected 'track' only with --perception shipped"),
])
def test_oracle_command_refuses_bad_search_settings_before_work(argv, message, capsys):
    with pytest.raises(SystemExit):
        oracle.main(argv)
    assert message in capsys.readouterr().err


def test_the_oracles_pd_manoeuvre_is_the_pds_law_on_the_truth():
    params = make_env("paper").params
    plain = oracle._manoeuvres(oracle.OracleConfig())
    targets, holds, then = oracle._manoeuvres(oracle.OracleConfig(with_pd=True))
    assert targets.shape[0] == plain[0].shape[0] + 1 and (int(holds[-1]), int(then[-1])) == (0, 2)
    assert np.array_equal(then[:-1], plain[2])
    pose = jnp.array([1.0, 2.0, 0.5])
    ahead = pose[:2] + 3.0 * jnp.array([math.cos(0.5), math.sin(0.5)])
    v, w = oracle.pd_on_truth(params, pose, jnp.array([0.6, 0.0]), ahead)
    gains = oracle.PDGains()
    expected_v = gains.v_ff + gains.kp_d * (3.0 - params.person.ped_radius - params.task.d_target)
    assert float(v) == pytest.approx(expected_v, abs=1e-4)
    assert abs(float(w)) < 1e-3 + gains.kp_x * abs(params.camera.davis.cx - params.task.x_target)
    left = pose[:2] + 3.0 * jnp.array([math.cos(0.8), math.sin(0.8)])
    assert float(oracle.pd_on_truth(params, pose, jnp.array([0.6, 0.0]), left)[1]) > 0.1  # the person to the left: turn left


def test_the_constant_and_track_forecasts_walk_everyone_on_at_their_present_velocity():
    env = make_env("paper", crowd=3, track=True)  # the paper's walk: a constant speed along the route
    sim, h, dt = jax.jit(env.reset)(jax.random.key(2)).pipeline_state, 5, float(env.params.robot.dt)
    sim = sim.replace(crowd=sim.crowd._replace(velocity=jnp.array([[0.5, 0.0], [0.0, -0.8], [0.3, 0.4]])),
                      pose=jnp.array([1.0, 2.0, math.pi / 2]),
                      track=sim.track._replace(mean=jnp.array([2.0, 0.5, 0.3, -0.2])))

    @jax.jit
    def forecasts(sim):
        scripted = oracle._on_route(env.params, oracle.person_ahead(env.params, env.config, sim, h)).xy
        return oracle.constant_ahead(env.params, sim, h), oracle.track_ahead(env.params, sim, h), scripted

    (here, person, heading, others), tracked, scripted = forecasts(sim)
    # The track's person from the robot's frame (facing +y) into the world's: 2 m ahead is +y, 0.5 m left is -x.
    np.testing.assert_allclose(tracked[0], [0.5, 4.0], atol=1e-5)
    np.testing.assert_allclose(tracked[1][-1], [0.5 + 0.2 * h * dt, 4.0 + 0.3 * h * dt], atol=1e-5)
    np.testing.assert_allclose(tracked[2], np.array([0.2, 0.3]) / math.hypot(0.2, 0.3), atol=1e-5)
    assert np.array_equal(here, sim.ped_xy)
    assert float(jnp.linalg.norm(heading)) == pytest.approx(1.0, abs=1e-5)
    assert np.allclose(person, scripted, atol=0.02)  # half a second ahead on a straight stretch of the route
    t = dt * np.arange(1, h + 1)[:, None, None]
    assert np.allclose(others, np.asarray(sim.crowd.xy) + t * np.asarray(sim.crowd.velocity), atol=1e-5)
    untracked = sim.replace(track=None)
    with pytest.raises(ValueError, match="forecast 'track': expected an env that keeps the person's track"):
        oracle.plan(env.params, env.config, oracle.OracleConfig(forecast="track"), untracked)
    with pytest.raises(ValueError, match="forecast: expected one of"):
        oracle.plan(env.params, env.config, oracle.OracleConfig(forecast="cv"), sim)


@pytest.mark.slow
def test_the_oracle_runs_in_the_controllers_perception(tmp_path):
    out = tmp_path / "table.json"
    oracle.main(["--scenario", "procedural:3", "--crowd", "2", "--episodes", "2", "--perception", "shipped",
                 "--k-bearing", "50", "--view-margin", "0.3", "--with-pd", "--forecast", "constant", "--policies", "pd-track",
                 "--json", str(out)])
    table = json.loads(out.read_text())
    assert (table["perception"], table["k_bearing"], table["view_margin"], table["forecast"]) == (
        "shipped", 50.0, 0.3, "constant")
    assert table["with_pd"] and len(table["oracle_causes"]) == 2 and set(table["controllers"]) == {"pd-track"}


def test_the_shared_evaluation_runs_the_baseline_among_others(capsys):
    from train import evaluate

    evaluate.main(["--policy", "baseline", "--scenario", "procedural:3", "--crowd", "2", "--episodes", "2"])
    assert capsys.readouterr().out.startswith("baseline: 2 episodes, success")
    with pytest.raises(SystemExit):
        evaluate.main(["--policy", "pd", "--crowd", "65"])
    assert "crowd: expected at most 64 others, got 65" in capsys.readouterr().err


def _privileged_reference(params, sim) -> np.ndarray:
    """jaxnav.privileged.features of one episode, written as a plain loop over the others."""
    world = pick(params.world, sim.world_id) if pooled(params.world) else params.world
    x, y, th = (float(v) for v in sim.pose)
    c, s = math.cos(th), math.sin(th)

    def frame(dx, dy):
        return [c * dx + s * dy, c * dy - s * dx]

    stride = params.person.ped_stride
    person = pedestrian.locate(world, sim.ped_s, sim.ped_v, stride)
    later = pedestrian.locate(world, sim.ped_s + sim.ped_v * 2.0, sim.ped_v, stride)
    out = frame(float(person.xy[0]) - x, float(person.xy[1]) - y) + frame(*map(float, person.velocity))
    out += frame(float(later.xy[0]) - x, float(later.xy[1]) - y)
    others = []
    for k in range(sim.crowd.xy.shape[0]):
        if sim.crowd.present is None or bool(sim.crowd.present[k]):
            ox, oy = (float(v) for v in sim.crowd.xy[k])
            others.append((math.hypot(ox - x, oy - y), frame(ox - x, oy - y) + frame(*map(float, sim.crowd.velocity[k]))))
    others.sort(key=lambda pair: pair[0])
    for k in range(4):
        out += others[k][1] if k < len(others) else [10.0, 0.0, 0.0, 0.0]
    return np.array(out + [int(sim.lost_steps) * params.robot.dt, float(int(sim.box_on) == 0)])


def test_the_privileged_readings_match_a_plain_loop():
    """A critic's true-state readings (jaxnav.privileged) are the person's and the nearest
    others' places and velocities in the robot's frame, nearest first, a missing other far
    ahead."""
    from jaxnav import privileged

    crowded = make_env("paper", crowd=6, crowd_min=0)
    batch = OneEpisode(crowded, 6)  # an episode that ends keeps its last state: readings as good as any
    action = jnp.tile(jnp.array([0.5, 0.1]), (6, 1))
    run = jax.jit(lambda key: jax.lax.fori_loop(0, 30, lambda i, s: batch.step(s, action), batch.reset(key)))
    sims = run(jax.random.key(0)).pipeline_state
    got = np.asarray(jax.jit(jax.vmap(lambda s: privileged.features(crowded.params, s)))(sims))
    assert got.shape == (6, len(privileged.NAMES))
    present = np.asarray(sims.crowd.present).sum(1)
    assert present.min() < 4 < present.max(), present  # both a short crowd and a long one
    for i in range(6):
        sim = jax.tree.map(lambda x: x[i], sims)
        np.testing.assert_allclose(got[i], _privileged_reference(crowded.params, sim), atol=1e-4)


@pytest.mark.slow  # 28 s in one process on 2026-12-24: two learners compiled
def test_a_privileged_critic_leaves_the_actors_observation_alone(env):
    """A learner with the privileged critic collects the same observations as one without (its
    actor sees nothing more; the two programs round the LIDAR's last bits apart) and keeps the
    readings beside them in its replay."""
    from jax.sharding import Mesh

    from jaxnav import privileged
    from train.config import DDPGConfig
    from train.learner import AXIS, make_learner

    config = dict(scenario="paper", crowd=0, final_crowds=(0,), track=False, sectors=0, num_envs=16, shards=2, steps_per_call=10, updates_per_step=2,
                  batch_size=16, buffer_size=2000, learning_starts=64)
    mesh = Mesh(jax.devices()[:1], (AXIS,))
    rows = []
    for flag in (False, True):
        learner = make_learner(DDPGConfig(privileged_critic=flag, **config), env, mesh)
        params = learner.actor.init(jax.random.key(1), jnp.zeros(len(env.obs_names)))
        rows.append(np.asarray(learner.prefill(learner.init(jax.random.key(0), params)).shards.replay.data.obs))
    size = len(env.obs_names)
    assert rows[0].shape[-1] == size and rows[1].shape[-1] == size + len(privileged.NAMES)
    filled = rows[0][:, :32]
    np.testing.assert_allclose(rows[1][:, :32, :size], filled, rtol=1e-5)  # XLA fuses the two programs apart
    assert np.all(np.abs(rows[1][:, :32, size:size + 2]) > 0)  # the person's true place, beside
