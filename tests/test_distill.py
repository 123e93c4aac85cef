"""The detection-noise model: fitting a stand-in detector, sampling in jit, the env's use of it."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.noise import fit as noise_fit
from jaxnav import detection


def _stand_in(seed=0, sequences=400, steps=30, p_stay=0.9, p_recover=0.4, bias=2.0, sigma=5.0, rho=0.6,
              fp_rate=0.0, visible=None, near=None):
    """Records of a detector with known behaviour: a Markov chain on detected / missed, a Gaussian
    AR(1) box-centre error, conditions spread over every bin. `near`: (p_stay, sigma) where the
    background is within 3 m behind the person (`behind` drawn per sequence: 0-6 m)."""
    rng = np.random.default_rng(seed)
    shape = (sequences, steps)
    vis = np.ones(shape, bool) if visible is None else visible
    behind = np.broadcast_to(rng.uniform(0, 6, (sequences, 1)), shape)
    close = behind[:, 0] < 3.0
    stay = np.where(close, near[0], p_stay) if near else np.full(sequences, p_stay)
    spread = np.where(close, near[1], sigma)[:, None] if near else sigma
    det = np.zeros(shape, bool)
    z = np.zeros(shape)
    state, zt = np.ones(sequences, bool), rng.normal(size=sequences)
    for t in range(steps):
        p = np.where(state, stay, p_recover)
        now = np.where(vis[:, t], rng.uniform(size=sequences) < p, rng.uniform(size=sequences) < fp_rate)
        zt = rho * zt + np.sqrt(1 - rho**2) * rng.normal(size=sequences)
        det[:, t], z[:, t], state = now, zt, now
    x_true = rng.uniform(20, 326, shape)
    return noise_fit.Records(
        visible=vis, x_true=x_true, offset=np.abs(x_true - 173) / 173,
        range_m=rng.uniform(1, 5, shape), image_speed=rng.uniform(-150, 150, shape),
        walk_speed=rng.choice([0.0, 0.7], shape), behind=behind, detected=det,
        x_top=np.where(det, np.where(vis, x_true + bias + spread * z, rng.uniform(0, 346, shape)), np.nan),
        iou_top=np.where(det & vis, 0.8, 0.0))


def _model(fields, tmp_path, name="model.json"):
    path = tmp_path / name
    path.write_text(json.dumps(fields))
    return detection.load_noise_model(path)


def test_fitting_a_stand_in_detector_recovers_its_numbers(tmp_path):
    records = _stand_in(sequences=2000)
    fields = noise_fit.fit(records)
    p_stay, p_recover = np.asarray(fields["p_stay"]), np.asarray(fields["p_recover"])
    weights = np.asarray(fields["samples_per_bin"])  # about 400 steps in each of the 144 bins
    assert abs(np.average(p_stay, weights=weights) - 0.9) < 0.01
    assert abs(np.average(p_recover, weights=weights) - 0.4) < 0.02
    assert np.all(np.abs(p_stay - 0.9) < 0.08) and np.all(np.abs(p_recover - 0.4) < 0.25)  # 4 sigma per bin
    assert abs(np.average(fields["bias_px"], weights=weights) - 2.0) < 0.2
    assert abs(np.average(fields["scale_px"], weights=weights) - 5.0) < 0.3
    assert np.all(np.abs(np.asarray(fields["bias_px"]) - 2.0) < 1.5)
    assert np.all(np.abs(np.asarray(fields["scale_px"]) - 5.0) < 1.5)
    assert abs(fields["rho"] - 0.6) < 0.05
    assert np.average(fields["p_wide"], weights=weights) < 0.05 or fields["wide"] < 1.6  # Gaussian: no tail
    # 20 % misses in runs of mean length 1 / p_recover = 2.5 steps
    runs = noise_fit.miss_runs(records.visible, records.detected)
    assert abs(runs.mean() - 2.5) < 0.2
    assert abs(1 - records.detected.mean() - 0.2) < 0.02
    model = _model(fields, tmp_path)
    m_det, m_x, _ = noise_fit.sample_model(model, records, jax.random.key(0), replicates=4)
    assert abs(1 - m_det.mean() - 0.2) < 0.02
    assert abs(noise_fit.miss_runs(np.broadcast_to(records.visible, m_det.shape), m_det).mean() - 2.5) < 0.25
    err = (m_x - records.x_true)[m_det]
    assert abs(err.mean() - 2.0) < 0.3 and abs(err.std() - 5.0) < 0.5


def test_the_fit_tells_a_near_background_from_a_far_one(tmp_path):
    """Where the background is within 3 m behind the person the stand-in detects less often and
    misplaces more (p_stay 0.75 against 0.9, sigma 9 against 5): the fit's behind_m axis splits
    the two, and the model sampled on the same conditions gives both back."""
    records = _stand_in(sequences=1500, near=(0.75, 9.0))
    fields = noise_fit.fit(records)
    assert fields["axes"]["behind_m"] == [3.0]
    weights = np.asarray(fields["samples_per_bin"])
    for index, (p_stay, sigma) in ((0, (0.75, 9.0)), (1, (0.9, 5.0))):  # behind_m is the last axis
        w = weights[..., index]
        assert abs(np.average(np.asarray(fields["p_stay"])[..., index], weights=w) - p_stay) < 0.02
        assert abs(np.average(np.asarray(fields["scale_px"])[..., index], weights=w) - sigma) < 0.5
    _, m_x, m_on = noise_fit.sample_model(_model(fields, tmp_path), records, jax.random.key(0), replicates=4)
    close = np.broadcast_to(records.behind < 3.0, m_x.shape)
    err = m_x - records.x_true
    assert abs(err[m_on & close].std() - 9.0) < 0.6 and abs(err[m_on & ~close].std() - 5.0) < 0.4


def test_validation_finds_the_model_inside_the_detectors_intervals(tmp_path):
    fields = noise_fit.fit(_stand_in(seed=1))
    report = noise_fit.validate(fields, _stand_in(seed=2, sequences=300), jax.random.key(1))
    rates = [row["rate_inside"] for row in report["bins"]]
    assert len(rates) > 30 and np.mean(rates) > 0.75  # 95 % intervals, and the fit has its own error
    wrong = noise_fit.validate({**fields, "p_stay": (np.asarray(fields["p_stay"]) * 0.7).tolist()},
                               _stand_in(seed=2, sequences=300), jax.random.key(1))
    assert np.mean([row["rate_inside"] for row in wrong["bins"]]) < 0.2  # a wrong model is caught


def test_false_positives_follow_their_chain_where_nobody_is_visible(tmp_path):
    visible = np.zeros((400, 30), bool)
    records = _stand_in(visible=visible, fp_rate=0.05)
    fields = noise_fit.fit(records)
    assert abs(fields["fp_start"] - 0.05) < 0.01
    assert fields["fp_columns"][0] < 20 and fields["fp_columns"][-1] > 326
    m_det, _, m_on = noise_fit.sample_model(_model(fields, tmp_path), records, jax.random.key(0), replicates=2)
    assert abs(m_det.mean() - 0.05) < 0.01 and not m_on.any()


def _table(**changes):
    shape = (1,) * len(detection.AXES)
    one = np.ones(shape).tolist()
    fields = {"format": detection.FORMAT, "version": detection.VERSION,
              "axes": {name: [] for name in detection.AXES}, "p_stay": one, "p_recover": one,
              "bias_px": np.zeros(shape).tolist(), "scale_px": one, "p_wrong": np.zeros(shape).tolist(),
              "p_wide": np.zeros(shape).tolist(), "rho": 0.0, "wide": 2.0, "fp_start": 0.0, "fp_stay": 0.0,
              "fp_columns": [0.0, 346.0], "latency_s": 0.0}
    return {**fields, **changes}


@pytest.mark.parametrize("changes, message", [
    ({"version": 0}, "expected version 1"),
    ({"format": "other"}, "expected format"),
    ({"p_stay": [[1.0]]}, r"p_stay: expected numbers of shape .* got shape \(1, 1\)"),
    ({"rho": None}, "rho: expected a finite number"),
    ({"axes": {"range_m": []}}, "axes: expected range_m, offset"),
])
def test_a_bad_noise_file_is_named_with_its_field(tmp_path, changes, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_table(**changes)))
    with pytest.raises(detection.NoiseModelError, match=f"{path}: .*{message}"):
        detection.load_noise_model(path)
    fields = _table()
    del fields["p_wrong"]
    path.write_text(json.dumps(fields))
    with pytest.raises(detection.NoiseModelError, match="missing field 'p_wrong'"):
        detection.load_noise_model(path)
    path.write_text("{not json")
    with pytest.raises(detection.NoiseModelError, match="not a readable JSON"):
        detection.load_noise_model(path)


def test_a_version_1_file_loads_as_one_bin_along_behind(tmp_path):
    one = np.ones((1, 1, 1, 1)).tolist()
    old = _table(version=1, axes={name: [] for name in detection.AXES_V1}, p_stay=one, p_recover=one,
                 bias_px=one, scale_px=one, p_wrong=np.zeros((1, 1, 1, 1)).tolist(),
                 p_wide=np.zeros((1, 1, 1, 1)).tolist())
    model = _model(old, tmp_path)
    assert len(model.edges) == len(detection.AXES) and model.edges[-1].shape == (0,)
    with pytest.raises(detection.NoiseModelError, match="axes: expected range_m, .*behind_m in that order"):
        _model({**old, "version": 2}, tmp_path)


def test_the_markov_state_carries_across_steps_and_resets_with_the_episode(tmp_path):
    # Never recovers once missed, never misses once detected: the episode's first miss decides all.
    model = _model(_table(p_stay=[[[[[1.0]]]]], p_recover=[[[[[0.0]]]]]), tmp_path)
    env = jaxnav.make_env(detector=model, lidar_noise=0.0)
    state = jax.jit(env.reset)(jax.random.key(0))
    assert bool(state.pipeline_state.tracker.detected)
    step = jax.jit(env.step)
    for _ in range(5):
        state = step(state, jnp.zeros(2))
        assert bool(state.pipeline_state.detected)
    missing = state.replace(pipeline_state=state.pipeline_state.replace(
        tracker=state.pipeline_state.tracker._replace(detected=jnp.asarray(False))))
    for _ in range(5):
        missing = step(missing, jnp.zeros(2))
        assert not bool(missing.pipeline_state.detected)
    assert bool(jax.jit(env.reset)(jax.random.key(1)).pipeline_state.tracker.detected)


def test_the_depth_follows_a_box_that_misses_the_body(tmp_path):
    # every detection lands at column 60, where the RealSense sees the wall behind the person
    model = _model(_table(p_wrong=[[[[[1.0]]]]], fp_columns=[60.0, 60.0]), tmp_path)
    env = jaxnav.make_env(detector=model, lidar_noise=0.0, depth_noise_2m=0.0)
    truth = jaxnav.make_env(detector=jaxnav.GaussianDetector(sigma_px=0.0), lidar_noise=0.0, depth_noise_2m=0.0)
    state, true_state = env.reset(jax.random.key(3)), truth.reset(jax.random.key(3))
    state, true_state = env.step(state, jnp.zeros(2)), truth.step(true_state, jnp.zeros(2))
    assert float(state.obs[2]) == 60.0 and bool(state.pipeline_state.detected)
    assert float(state.obs[3]) > float(true_state.obs[3]) + 0.5  # the wall, not the body


def test_the_distill_command_writes_a_model_the_env_loads(tmp_path):
    from detector import distill

    out = tmp_path / "noise" / "model.json"
    config = distill.DistillConfig(sequences=5, steps=3, out=str(out), plot=str(tmp_path / "plot.png"),
                                   records=str(tmp_path / "records.npz"))
    said = []
    fields = distill.distill(config, "python -m detector.distill --sequences 5 --steps 3", log=said.append)
    model = detection.load_noise_model(out)
    assert model.p_stay.shape == (72,) and model.latency_s == pytest.approx(0.0229)  # stated, not timed
    assert fields["axes"]["behind_m"] == []  # not among the default conditions: one bin
    assert fields["card"]["weights_sha256"] and fields["card"]["fit_sequences"] == 4
    assert (tmp_path / "plot.png").stat().st_size > 0
    assert "--sequences 5 --steps 3" in (out.parent / "README.md").read_text()
    assert any(line.startswith("populated bins") for line in said)
    env = jaxnav.make_env(detector=model)
    assert jax.jit(env.step)(jax.jit(env.reset)(jax.random.key(0)), jnp.zeros(2)).obs.shape == (6,)
    # --refit fits what the records file holds: a stand-in with known numbers put in its place.
    saved = dict(np.load(config.records, allow_pickle=False))
    stand_in = _stand_in(sequences=500)
    saved.update(stand_in._asdict(), held_out=np.arange(500) % 5 == 0)
    np.savez_compressed(config.records, **saved)
    with pytest.raises(ValueError, match="out: expected a new file"):  # the model it wrote is not replaced unasked
        dataclasses.replace(config, refit=True)
    again = distill.distill(dataclasses.replace(config, refit=True, overwrite=True), "refit", log=said.append)
    weights = np.asarray(again["samples_per_bin"])
    assert abs(np.average(again["p_stay"], weights=weights) - 0.9) < 0.02 and abs(again["rho"] - 0.6) < 0.05
    assert again["card"]["fit_sequences"] == 400 and said[-2].startswith("rho")
    # A list of records files fits their union (open-loop and closed-loop records, say).
    twin = tmp_path / "twin.npz"
    np.savez_compressed(twin, **saved)
    both = distill.distill(dataclasses.replace(config, refit=True, overwrite=True,
                                               records=f"{config.records},{twin}"), "refit both", log=said.append)
    assert both["card"]["fit_sequences"] == 800
    assert [s["file"] for s in both["card"]["sources"]] == [config.records, str(twin)]
    assert abs(both["rho"] - 0.6) < 0.05 and abs(np.average(both["p_stay"], weights=weights) - 0.9) < 0.02
    assert f"`{twin}`: 500 sequences" in (out.parent / "README.md").read_text()
    short = tmp_path / "short.npz"
    np.savez_compressed(short, **{**saved, **{k: v[:, :10] for k, v in stand_in._asdict().items()}})
    with pytest.raises(detection.NoiseModelError, match=r"sequences of different lengths \[10, 30\]"):
        distill.distill(dataclasses.replace(config, refit=True, overwrite=True, records=f"{config.records},{short}"),
                        "refit", log=said.append)
    with pytest.raises(ValueError, match="records: expected one file to render into"):
        dataclasses.replace(config, records=f"{config.records},{twin}")
    # --conditions chooses the binned conditions: with behind_m the stand-in's near/far split is found.
    near = _stand_in(sequences=1000, near=(0.75, 9.0))
    np.savez_compressed(twin, **{**saved, **near._asdict(), "held_out": np.arange(1000) % 5 == 0})
    binned = distill.distill(dataclasses.replace(config, refit=True, overwrite=True, records=str(twin),
                                                 conditions=",".join(detection.AXES)), "refit", log=said.append)
    p_stay, weights = np.asarray(binned["p_stay"]), np.asarray(binned["samples_per_bin"])
    assert binned["axes"]["behind_m"] == [3.0] and p_stay.shape[-1] == 2
    assert np.average(p_stay[..., 0], weights=weights[..., 0]) < np.average(p_stay[..., 1], weights=weights[..., 1]) - 0.1


@pytest.mark.parametrize("changes, message", [
    ({"sequences": 4}, "sequences: expected at least 5"),
    ({"steps": 1}, "steps: expected at least 2"),
    ({"preset": "foggy"}, "preset: expected one of clean, noisy"),
    ({"weights": "nowhere.pt"}, "weights: no such file nowhere.pt"),
    ({"latency_ms": -1.0}, r"latency_ms: expected a number in \[0, 1000\) ms"),
    ({"conditions": "range_m,clutter"}, "conditions: expected a comma-separated list of range_m, offset"),
])
def test_a_bad_distill_config_fails_before_any_work(changes, message):
    from detector import distill

    with pytest.raises(ValueError, match=message):
        distill.DistillConfig(**changes)


def _crowd(detect, merge, covered=(0.5,), apart=(1.0,)):
    return {"axes": {"covered": list(covered), "apart": list(apart)}, "detect": detect, "merge": merge}


def _person(x, width, rng, visible=True, covered=0.0, apart=np.inf, neighbour=0.0):
    from jaxnav.camera import Target

    z = jnp.zeros(())
    return Target(visible=jnp.asarray(visible), x_box=jnp.asarray(x, jnp.float32), offset=z,
                  box=jnp.array([x - width / 2, 100.0, x + width / 2, 200.0]), depth=z, range=jnp.asarray(rng), bearing=z,
                  image_speed=z, walk_speed=z, row=z, behind=z, covered=jnp.asarray(covered), apart=jnp.asarray(apart),
                  neighbour_x=jnp.asarray(neighbour, jnp.float32))


def test_crowding_measures_cover_by_nearer_people_and_the_nearest_neighbour():
    from jaxnav.camera import crowding

    me = _person(100.0, 40.0, 3.0)
    others = jax.tree.map(lambda *x: jnp.stack(x), _person(120.0, 60.0, 1.5), _person(300.0, 20.0, 5.0),
                          _person(110.0, 40.0, 1.0, visible=False))
    me, others = crowding(me, others)
    # The nearer one at 90-150 covers 30 of my 80-120; the hidden one covers nobody.
    assert float(me.covered) == pytest.approx(0.75) and float(me.apart) == pytest.approx(20 / 40)
    assert float(me.neighbour_x) == 120.0
    np.testing.assert_allclose(others.covered, [0.0, 0.0, 0.0])  # a farther or a hidden one covers no one
    np.testing.assert_allclose(others.apart, [20 / 60, 180 / 20, 10 / 40])
    np.testing.assert_allclose(others.neighbour_x, [100.0, 120.0, 100.0])
    alone, nobody = crowding(me, jax.tree.map(lambda x: x[2:], others))
    assert float(alone.covered) == 0.0 and float(alone.apart) == np.inf and float(alone.neighbour_x) == 100.0


def test_the_crowd_table_scales_the_chance_of_a_box_and_merges_with_the_neighbour(tmp_path):
    base = _table(p_stay=np.full((1, 1, 1, 1, 1), 0.8).tolist(), p_recover=np.full((1, 1, 1, 1, 1), 0.8).tolist())
    # Bins (covered below / above 0.5, apart below / above 1): close boxes merge; covered and close,
    # never a box; covered and apart, half the chance; alone (0, 1), as without the table.
    model = _model({**base, "crowd": _crowd([[1.0, 1.0], [0.0, 0.5]], [[1.0, 0.0], [0.0, 0.0]])}, tmp_path)
    plain = _model(base, tmp_path, "plain.json")
    u = jax.random.uniform(jax.random.key(0), (4000, 6))
    sample = jax.jit(jax.vmap(lambda m, u, t: m.sample(u, t, m.initial())[0], in_axes=(None, 0, None)))
    alone = _person(100.0, 40.0, 2.0, neighbour=100.0)
    for a, b in zip(sample(model, u, alone), sample(plain, u, alone)):
        np.testing.assert_array_equal(a, b)
    close = _person(100.0, 40.0, 2.0, apart=0.5, neighbour=140.0)
    x = np.asarray(sample(model, u, close).x_box)
    on = np.asarray(sample(model, u, close).on_target)
    np.testing.assert_allclose(x[on], np.asarray(sample(plain, u, close).x_box)[on] + 20.0, atol=1e-4)  # halfway to 140
    assert not np.asarray(sample(model, u, close._replace(covered=jnp.asarray(0.7))).detected).any()
    hidden = sample(model, u, close._replace(covered=jnp.asarray(0.7), apart=jnp.asarray(2.0)))
    assert np.asarray(hidden.detected).mean() == pytest.approx(0.4, abs=0.03)  # 0.5 x 0.8
    views = jax.tree.map(lambda *v: jnp.stack(v), close, close._replace(covered=jnp.asarray(0.7)), alone)
    more = jax.jit(jax.vmap(lambda u: model.sample_crowd(u, views, model.initial())[0]))(u[:, :3])
    lone = jax.jit(jax.vmap(lambda u: plain.sample_crowd(u, views, plain.initial())[0]))(u[:, :3])
    assert np.asarray(more.detected[:, 0]).mean() == pytest.approx(0.8, abs=0.03)  # long-run 0.8 / (1 - 0.8 + 0.8)
    assert not np.asarray(more.detected[:, 1]).any()
    both = np.asarray(more.detected[:, 0])
    assert np.all(np.abs(np.asarray(more.x_box[both, 0]) - 120.0) < np.abs(np.asarray(lone.x_box[both, 0]) - 120.0) + 1e-3)
    np.testing.assert_array_equal(more.x_box[:, 2], lone.x_box[:, 2])  # alone: as without the table
    np.testing.assert_array_equal(more.detected[:, 2], lone.detected[:, 2])


@pytest.mark.parametrize("crowd, message", [
    ({"axes": {"apart": [1.0], "covered": [0.5]}, "detect": [[1.0]], "merge": [[0.0]]}, "crowd.axes: expected covered, apart"),
    (_crowd([[1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]), r"crowd.detect: expected numbers of shape \(2, 2\)"),
    (_crowd([[1.0, -1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]), r"crowd.detect: expected values in \[0, inf\], got -1"),
    (_crowd([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 1.5]]), r"crowd.merge: expected values in \[0, 1\], got 1.5"),
    (_crowd([[1.0]], [[0.0]], covered=(), apart=(2.0, 1.0)), "crowd.axes.apart: expected increasing inner bin edges"),
    ({**_crowd([[1.0]], [[0.0]], covered=(), apart=()), "others_range_m": [3.0], "others_stay": np.ones((3, 2, 1, 1)).tolist(),
      "others_recover": np.ones((2, 2, 1, 1)).tolist()}, r"crowd.others_stay: expected numbers of shape \(2, 2, 1, 1\)"),
    ({**_crowd([[1.0]], [[0.0]], covered=(), apart=()), "others_range_m": [3.0], "others_stay": [[[[1.0]]], [[[1.0]], [[1.0]]]],
      "others_recover": np.ones((2, 2, 1, 1)).tolist()}, "crowd.others_stay: expected numbers of shape .*ragged"),
])
def test_a_bad_crowd_table_is_named_with_its_field(tmp_path, crowd, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({**_table(), "crowd": crowd}))
    with pytest.raises(detection.NoiseModelError, match=f"{path}: {message}"):
        detection.load_noise_model(path)


def test_the_crowd_fit_recovers_a_stand_ins_factor_and_merges():
    from jaxnav.noise import crowd_fit

    rng = np.random.default_rng(0)
    s, t, p, m = 300, 20, 2, 3
    covered = np.broadcast_to(rng.choice([0.0, 0.7], (s, 1, 1)), (s, t, p))  # per sequence: half covered
    apart = np.broadcast_to(rng.choice([0.5, np.inf], (s, 1, 1)), (s, t, p))
    x = np.broadcast_to(np.array([150.0, 170.0]), (s, t, p))
    chance = np.where(covered > 0, 0.3, 0.9)  # the stand-in detector's own chance (the tables say 0.9)
    found = rng.uniform(size=(s, t, p)) < chance
    spans = found & np.isfinite(apart) & (rng.uniform(size=(s, t, p)) < 0.25)
    half = np.where(spans, 30.0, 10.0)
    boxes = np.full((s, t, m, 4), np.nan)
    boxes[:, :, :p] = np.stack([x - half, np.zeros_like(x), x + half, np.zeros_like(x)], -1)
    boxes[:, :, :p][~found] = np.nan
    on = np.where(found, np.arange(p), -1)
    records = crowd_fit.CrowdRecords(
        visible=np.ones((s, t, p), bool), x_true=x, offset=np.zeros((s, t, p)), range_m=np.full((s, t, p), 2.0),
        image_speed=np.zeros((s, t, p)), walk_speed=np.full((s, t, p), 1.0), behind=np.full((s, t, p), 9.0),
        covered=covered, apart=apart, neighbour_x=x[..., ::-1], boxes=boxes,
        boxes_on=np.concatenate([on, np.full((s, t, 1), -1)], -1), start_x=np.full(s, 150.0),
        start_unassociated=np.zeros(s, np.int32), box_on=np.zeros((s, t), np.int32))
    fields = _table(p_stay=[[[[[0.9]]]]], p_recover=[[[[[0.9]]]]])
    model = detection.noise_model_from(fields)
    crowd = crowd_fit.fit(records, model, fields)
    detect, merge = np.asarray(crowd["detect"]), np.asarray(crowd["merge"])
    # covered 0.7 falls in the last covered bin, apart 0.5 in the first apart bin.
    assert detect[-1, 0] == pytest.approx(0.3 / 0.9, abs=0.03) and detect[0, 0] == pytest.approx(1.0, abs=0.03)
    assert detect[0, -1] == 1.0 and merge[0, -1] == 0.0  # alone: the one-person tables
    assert merge[0, 0] == pytest.approx(0.25, abs=0.03) and merge[-1, 0] == pytest.approx(0.25, abs=0.05)
    stay, recover = np.asarray(crowd["others_stay"]), np.asarray(crowd["others_recover"])
    # Given the followed person's box (none / one), all at 2 m: the first range bin.
    assert stay.shape == (2, len(crowd_fit.OTHERS_RANGE_M) + 1, 3, len(crowd_fit.EDGES["apart"]) + 1)
    # The stand-in has no memory and boxes each person on their own: both chains at its chance
    # where they have many samples (a box before is common when uncovered, rare when covered),
    # whatever the followed person's box, shrunk toward the range's pooled one elsewhere.
    assert stay[:, 0, 0, -1] == pytest.approx([0.9, 0.9], abs=0.05)
    assert recover[1, 0, -1, 0] == pytest.approx(0.3, abs=0.05)
    assert max(stay[1, 0, -1, 0], recover[1, 0, -1, 0]) < 0.45 < min(stay[1, 0, 0, -1], recover[1, 0, 0, -1])


def test_the_crowd_fit_finds_the_others_boxed_when_the_followed_person_is_not():
    from jaxnav.noise import crowd_fit

    rng = np.random.default_rng(1)
    s, t, p = 200, 20, 2
    # Two people side by side: the stand-in boxes one of them, the followed one 70 % of the time.
    followed = rng.uniform(size=(s, t)) < 0.7
    found = np.stack([followed, ~followed], -1)
    x = np.broadcast_to(np.array([150.0, 190.0]), (s, t, p))
    boxes = np.stack([x - 10.0, np.zeros_like(x), x + 10.0, np.zeros_like(x)], -1)
    boxes[~found] = np.nan
    records = crowd_fit.CrowdRecords(
        visible=np.ones((s, t, p), bool), x_true=x, offset=np.zeros((s, t, p)), range_m=np.full((s, t, p), 2.0),
        image_speed=np.zeros((s, t, p)), walk_speed=np.full((s, t, p), 1.0), behind=np.full((s, t, p), 9.0),
        covered=np.zeros((s, t, p)), apart=np.full((s, t, p), 2.0), neighbour_x=x[..., ::-1], boxes=boxes,
        boxes_on=np.where(found, np.arange(p), -1), start_x=np.full(s, 150.0),
        start_unassociated=np.zeros(s, np.int32), box_on=np.zeros((s, t), np.int32))
    fields = _table(p_stay=[[[[[0.7]]]]], p_recover=[[[[[0.7]]]]])
    crowd = crowd_fit.fit(records, detection.noise_model_from(fields), fields)
    j = int(np.searchsorted(crowd_fit.EDGES["apart"], 2.0, side="right"))  # apart 2: someone else in view
    stay, recover = np.asarray(crowd["others_stay"])[:, 0, 0, j], np.asarray(crowd["others_recover"])[:, 0, 0, j]
    assert stay[0] > 0.95 and recover[0] > 0.95  # the followed person missed: the other boxed, whatever before
    assert stay[1] < 0.05 and recover[1] < 0.05
    model = detection.noise_model_from({**fields, "crowd": crowd})
    other = jax.tree.map(lambda v: v[None], _person(190.0, 20.0, 2.0, apart=2.0, neighbour=150.0))
    for detected, boxed in ((False, True), (True, False)):
        state = model.initial()._replace(detected=jnp.asarray(detected), others=jnp.array([True]))
        candidates, _ = jax.vmap(lambda u: model.sample_crowd(u, other, state))(jax.random.uniform(jax.random.key(0), (500, 1)))
        assert np.asarray(candidates.detected).mean() == pytest.approx(float(boxed), abs=0.06)


def test_the_others_chain_carries_their_boxes_from_step_to_step(tmp_path):
    base = _table()
    never_back = {**_crowd([[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]), "others_range_m": [],
                  "others_stay": np.ones((1, 2, 2)).tolist(), "others_recover": np.zeros((1, 2, 2)).tolist()}
    model = _model({**base, "crowd": never_back}, tmp_path)
    views = jax.tree.map(lambda *v: jnp.stack(v), *[_person(100.0 + 50 * i, 40.0, 3.0) for i in range(3)])
    state = model.initial()
    candidates, state = model.sample_crowd(jnp.full(3, 0.5), views, state)  # no state yet: every one boxed before
    assert np.asarray(candidates.detected).all() and state.others.shape == (3,)
    hidden = views._replace(visible=jnp.array([True, False, True]))
    _, state = model.sample_crowd(jnp.full(3, 0.5), hidden, state)
    for _ in range(3):  # the one missed never comes back; the others stay boxed
        candidates, state = model.sample_crowd(jnp.full(3, 0.5), views, state)
        assert np.asarray(candidates.detected).tolist() == [True, False, True]
