import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.bc import BCConfig, fit, parse_config
from train.checkpoint import CheckpointError, load_actor, save_actor
from train.networks import Actor


def teacher(obs):
    """A known smooth teacher in the network's reach."""
    return jnp.tanh(jnp.stack([2.0 * (obs[..., 3] - 2.0) - obs[..., 0], -0.01 * (obs[..., 2] - 173.0)], -1))


def _data(n=6000, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform([0, -0.5, 0, 1, 0.02, -2], [1, 0.5, 346, 3, 5.6, 2], (n, 6)).astype(np.float32)
    return obs, np.asarray(teacher(obs)), np.arange(n) // 100  # 60 "episodes"


def test_bc_learns_a_known_teacher():
    obs, act, episode = _data()
    config = BCConfig(max_epochs=60, patience=60, learning_rate=3e-3, batch_size=128)
    params, history = fit(obs, act, episode, config, log=lambda *_: None)
    assert history[-1]["val_mse"] < 2e-3 < history[0]["val_mse"]
    test_obs, test_act, _ = _data(2000, seed=1)
    pred = np.asarray(Actor((30, 30)).apply(params, test_obs))
    assert np.abs(pred - test_act).mean() < 0.03


def test_checkpoint_round_trip(tmp_path):
    actor = Actor((30, 30))
    params = actor.init(jax.random.key(3), jnp.zeros(6))
    save_actor(tmp_path / "ckpt", params, (30, 30))
    policy, loaded, settings = load_actor(tmp_path / "ckpt")
    obs = jnp.asarray(_data(64)[0])
    np.testing.assert_array_equal(jax.vmap(policy)(obs, jnp.zeros(64)), actor.apply(params, obs))
    assert settings["hidden"] == [30, 30]


def test_missing_or_corrupt_checkpoints_name_the_path(tmp_path):
    with pytest.raises(CheckpointError, match="nowhere"):
        load_actor(tmp_path / "nowhere")
    path = save_actor(tmp_path / "ckpt", Actor((30, 30)).init(jax.random.key(0), jnp.zeros(6)), (30, 30))
    (path / "network.json").write_text("{ not json")
    with pytest.raises(CheckpointError, match="network.json"):
        load_actor(path)
    path = save_actor(tmp_path / "ckpt2", Actor((30, 30)).init(jax.random.key(0), jnp.zeros(6)), (30, 30))
    for f in (path / "params").rglob("*"):
        if f.is_file() and "manifest" in f.name:
            f.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="ckpt2"):
        load_actor(path)


def test_bad_config_is_rejected_before_any_work():
    with pytest.raises(ValueError, match="val_fraction"):
        BCConfig(val_fraction=1.5)
    with pytest.raises(SystemExit):
        parse_config(["--batch-size", "0"])
    with pytest.raises(ValueError, match="teacher: expected 'pd' or 'eased'"):
        BCConfig(teacher="oracle")
    with pytest.raises(ValueError, match="dagger"):
        BCConfig(dagger=-1)
    for hidden in ((), (30, 0), (30.5,), (True, 30), [30, 30]):
        with pytest.raises(ValueError, match="hidden: expected one or more positive layer widths"):
            BCConfig(hidden=hidden)


def test_the_eased_teacher_labels_its_own_episodes():
    """--teacher eased: the expert's data are the eased PD's successful episodes, labelled with its actions."""
    import jaxnav
    from jaxnav import seeds
    from jaxnav.policies import EasedGains, PDGains, eased_action
    from train.bc import TEACHERS, expert_data

    env = jaxnav.make_env("paper")
    obs, actions, _, stats = expert_data(env, TEACHERS["eased"][1](env.params, PDGains()), seeds.stream(0, "expert"), 4)
    assert stats["kept"] >= 1 and len(obs) == stats["steps"]
    expected = jax.jit(jax.vmap(lambda o: eased_action(EasedGains(), env.params, o)))(obs)
    np.testing.assert_allclose(actions, expected, atol=1e-6)


def test_dagger_labels_the_steps_the_actor_drove_and_refits_on_all():
    """A round of DAgger: the fitted actor's own episodes (the expert stream folded with 2), every
    step of them labelled by the teacher, added to the data, and the actor fitted anew."""
    import jaxnav
    from jaxnav import seeds
    from jaxnav.policies import PDGains, make_pd_policy
    from train.bc import dagger, expert_data, labeller
    from train.evaluate import run_episodes

    env = jaxnav.make_env("paper")
    teacher = make_pd_policy(env.params, PDGains())
    config = BCConfig(expert_episodes=3, dagger=1, max_epochs=2, patience=2)
    data = expert_data(env, teacher, seeds.stream(0, "expert"), 3)[:3]
    actor = Actor((30, 30))
    params0 = actor.init(jax.random.key(1), jnp.zeros(6))  # a poor actor: it drives where the PD does not
    params, history, rounds = dagger(env, actor, labeller(teacher), data, params0, [{"epoch": 1, "val_mse": 1.0}],
                                     config, log=lambda *_: None)
    driven = run_episodes(env, lambda p, o, k: actor.apply(p, o), jax.random.fold_in(seeds.stream(0, "expert"), 2), 3,
                          params=params0)
    assert rounds == [{"round": 1, "actor_success_rate": float(np.mean(driven.cause == 1)),
                       "steps": int(driven.alive.sum())}]
    assert [(h["round"], h["epoch"]) for h in history] == [(0, 1), (1, 2), (1, 3)]
    obs = np.concatenate([data[0], driven.obs[driven.alive]])
    ids = np.concatenate([data[2], data[2].max() + 1 + np.nonzero(driven.alive)[1]])
    best = fit(obs, labeller(teacher)(obs), ids, config, log=lambda *_: None)[0]
    jax.tree.map(np.testing.assert_array_equal, params, best)


def test_train_bc_end_to_end_writes_a_loadable_checkpoint(tmp_path, capsys):
    from train import evaluate
    from train.bc import train

    out = tmp_path / "bc"
    result = train(BCConfig(out=str(out), expert_episodes=8, eval_episodes=8, max_epochs=3, patience=3))
    assert result["expert"]["kept"] >= 6 and len(result["history"]) == 3
    assert (out / "metrics.json").is_file() and (out / "network.json").is_file()
    assert load_actor(out)[2]["teacher"] == "pd"
    from conftest import read_scalars

    scalars = read_scalars(out / "tensorboard")  # the same numbers as metrics.json
    assert [v for _, v in scalars["val_mse"]] == pytest.approx([h["val_mse"] for h in result["history"]])
    assert scalars["evaluation/success_rate"] == [(3, pytest.approx(result["evaluation"]["success_rate"]))]
    evaluate.main(["--policy", str(out), "--episodes", "8", "--json", str(tmp_path / "eval.json")])
    assert "checkpoint" in capsys.readouterr().out and (tmp_path / "eval.json").is_file()
