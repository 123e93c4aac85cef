"""Behaviour cloning of the PD expert (paper Sec. 4.5, Alg. 1, Eq. 4).

`python -m train.bc --out runs/bc` collects PD episodes from random starts (`--teacher eased`: of
the PD that eases off in turns, `jaxnav.policies.eased_action`), keeps the successful ones, fits
the 6-30-30-2 actor by MSE with Adam, stops on validation loss (`--dagger N`: then N rounds in which
the actor drives and the teacher labels what it saw), evaluates the result with the shared evaluation and
writes an orbax checkpoint, `network.json` and `metrics.json`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxnav.env import OBS_NAMES, make_env
from jaxnav.policies import EasedGains, PDGains, make_eased_policy, make_pd_policy
from jaxnav.reward import Cause
from jaxnav.scenario import ScenarioError
from jaxnav import flags, seeds
from train.checkpoint import save_actor
from train.config import check_env_options, env_options
from train.evaluate import evaluate, format_report, run_episodes
from train.networks import Actor
from train.scalars import Scalars


TEACHERS = {"pd": ("PD", make_pd_policy),  # --teacher: its name, and the expert for the env's params and the PD's gains
            "eased": ("eased PD", lambda params, gains: make_eased_policy(params, EasedGains(pd=gains)))}


@dataclasses.dataclass(frozen=True)
class BCConfig:
    """Settings of `python -m train.bc` (each is a flag of the same name, `_` written `-`)."""

    out: str = "runs/bc"
    """Run directory: the actor's orbax checkpoint, network.json and metrics.json."""
    scenario: str = "paper"
    """Built-in scenario name (paper), procedural:SEED, a scenario JSON path, or a pool of maps
    (procedural: the 64 training maps; heldout: 100 others; procedural:LOW-HIGH), one per episode."""
    pd_gains: str = ""
    """The expert's gains: a JSON file of python -m train.pd ('' for the built-in gains)."""
    teacher: str = "pd"
    """The expert: 'pd' (the paper's PD) or 'eased' (the PD that eases off in turns, with the PD's gains of --pd-gains)."""
    crowd: int = -1
    """The most other pedestrians of an expert episode (jaxnav.crowd); 0: the paper's one person;
    -1: a scenario file's own "crowd", 0 on any other scenario."""
    crowd_min: int = 0
    """The fewest: each expert episode draws how many walk, uniformly from crowd_min to crowd."""
    track: bool = False
    """The actor observes the followed person's track (jaxnav.track) after the paper's six numbers
    (and, among others, the PD's box is associated by the track's column)."""
    sectors: int = 0
    """...and the LIDAR's nearest return in this many sectors."""
    stack: int = 1
    """...and the last `stack` observations, newest first."""
    expert_episodes: int = 1000
    """PD episodes from random starts (the expert stream); the successful ones are the data."""
    dagger: int = 0
    """Rounds of DAgger (Ross et al., 2011) after the first fit: the actor drives expert_episodes
    episodes from new starts, the teacher labels every step it saw (successful or not), and the
    actor is fitted anew on all the data so far (0: the paper's behaviour cloning alone)."""
    seed: int = 0
    """Seeds the expert episodes, the train/validation split, the init and the batches."""
    hidden: tuple[int, ...] = (30, 30)
    """Actor hidden layer widths (paper: 30, 30)."""
    learning_rate: float = 1e-3
    """Adam learning rate."""
    batch_size: int = 256
    """Transitions per gradient step."""
    max_epochs: int = 100
    """Passes over the training transitions at most."""
    patience: int = 8
    """Stop after this many epochs without a better validation loss."""
    val_fraction: float = 0.1
    """Fraction of the kept episodes held out for validation (split by episode)."""
    eval_episodes: int = 1000
    """Episodes of the shared evaluation of the trained actor (evaluation stream, seed 0)."""
    tensorboard: bool = True
    """Also write the epochs' losses and the evaluation as TensorBoard events in OUT/tensorboard."""
    overwrite: bool = False
    """Replace a run already in OUT (its network.json and metrics.json); without it such an OUT is refused."""

    def __post_init__(self):
        for name in ("expert_episodes", "batch_size", "max_epochs", "patience", "eval_episodes"):
            flags.integer(name, getattr(self, name), 1)
        flags.integer("dagger", self.dagger, 0)
        fraction, rate = self.val_fraction, self.learning_rate
        flags.require("val_fraction", fraction, flags.finite(fraction) and 0.0 < fraction < 1.0, "a number in (0, 1)")
        flags.require("learning_rate", rate, flags.finite(rate) and rate > 0, "a positive number")
        flags.widths("hidden", self.hidden)
        flags.require("pd_gains", self.pd_gains, isinstance(self.pd_gains, str), "a path or ''")
        flags.require("teacher", self.teacher, self.teacher in TEACHERS, " or ".join(map(repr, TEACHERS)))
        check_env_options(self, crowd=0)
        flags.output_dir("out", self.out, ("network.json", "metrics.json"), self.overwrite)


def steps_of(episodes, keep: np.ndarray, first_id: int = 0):
    """The observations of the kept episodes' steps (S, observation size) and each step's episode
    id (S,), numbered from `first_id`."""
    alive = episodes.alive & keep[None, :]
    ids = first_id + np.broadcast_to(np.arange(keep.size)[None, :], alive.shape)[alive]
    return episodes.obs[alive], ids


def labeller(teacher):
    """The teacher's actions (S, 2) for observations (S, observation size)."""
    label = jax.jit(jax.vmap(lambda o: teacher(o, None)))
    return lambda obs: np.asarray(label(obs))


def expert_data(env, teacher, key: jax.Array, num_episodes: int):
    """The teacher's successful episodes: (obs (S, observation size), actions (S, 2), episode id (S,)), stats."""
    episodes = run_episodes(env, teacher, key, num_episodes)
    keep = episodes.cause == Cause.PATH_END
    obs, episode = steps_of(episodes, keep)
    return obs, labeller(teacher)(obs), episode, {"episodes": num_episodes, "kept": int(keep.sum()),
                                                  "steps": int(len(obs))}


def fit(obs, actions, episode, config: BCConfig, log=print, obs_names=OBS_NAMES):
    """Fits the actor (reading `obs_names`) by MSE (paper Eq. 4), split by episode, early-stopped
    on validation loss.

    Returns: (best params, history: list of dicts per epoch).
    """
    # The expert stream's episodes are seeded by the stream itself; split, init and batches by fold_in 1.
    key_split, key_init, key = jax.random.split(jax.random.fold_in(seeds.stream(config.seed, "expert"), 1), 3)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key_split)))
    ids = np.unique(episode)
    val_ids = rng.choice(ids, size=max(1, int(round(config.val_fraction * len(ids)))), replace=False)
    is_val = np.isin(episode, val_ids)
    if is_val.all():
        raise ValueError("fit: too few episodes to hold some out for validation")
    x_train, y_train = jnp.asarray(obs[~is_val]), jnp.asarray(actions[~is_val])
    x_val, y_val = jnp.asarray(obs[is_val]), jnp.asarray(actions[is_val])
    actor = Actor(tuple(config.hidden), tuple(obs_names))
    params = actor.init(key_init, x_train[:1])
    optimiser = optax.adam(config.learning_rate)
    opt_state = optimiser.init(params)
    num_batches = max(1, len(x_train) // config.batch_size)

    def loss_fn(params, x, y):
        return jnp.mean((actor.apply(params, x) - y) ** 2)

    @jax.jit
    def epoch(params, opt_state, key):
        order = jax.random.permutation(key, len(x_train))[: num_batches * config.batch_size]

        def one(carry, idx):
            params, opt_state = carry
            loss, grads = jax.value_and_grad(loss_fn)(params, x_train[idx], y_train[idx])
            updates, opt_state = optimiser.update(grads, opt_state)
            return (optax.apply_updates(params, updates), opt_state), loss

        (params, opt_state), losses = jax.lax.scan(one, (params, opt_state), order.reshape(num_batches, -1))
        return params, opt_state, losses.mean(), loss_fn(params, x_val, y_val)

    best, best_val, since, history = params, np.inf, 0, []
    for i in range(config.max_epochs):  # host loop: progress and early stopping only
        key, key_epoch = jax.random.split(key)
        t0 = time.perf_counter()
        params, opt_state, train_loss, val_loss = epoch(params, opt_state, key_epoch)
        train_loss, val_loss = float(train_loss), float(val_loss)
        if not (np.isfinite(train_loss) and np.isfinite(val_loss)):
            raise FloatingPointError(f"fit: loss became {train_loss} / {val_loss} at epoch {i + 1}")
        if val_loss < best_val:
            best, best_val, since = params, val_loss, 0
        else:
            since += 1
        history.append({"epoch": i + 1, "train_mse": train_loss, "val_mse": val_loss})
        log(f"epoch {i + 1:3d}/{config.max_epochs}  train mse {train_loss:.5f}  val mse {val_loss:.5f}  "
            f"best {best_val:.5f}  ({time.perf_counter() - t0:.2f} s)")
        if since >= config.patience:
            log(f"stopped: no better validation loss for {config.patience} epochs")
            break
    return best, history


def dagger(env, actor, label, data, params, history, config: BCConfig, log=print):
    """`config.dagger` rounds of DAgger from the fitted `params`: each round the actor drives
    `expert_episodes` episodes (the expert stream, folded with 2 + round), `label` (the teacher)
    gives the action of every step it saw, and the actor is fitted anew on `data` (obs, actions,
    episode ids) with them added. Returns (params, history with each epoch's round, the rounds'
    stats)."""
    obs, actions, episode = data

    def policy(params, obs, key):  # one function for every round: its runs compile once
        return actor.apply(params, obs)

    rounds, history = [], [dict(h, round=0) for h in history]
    for r in range(1, config.dagger + 1):
        key = jax.random.fold_in(seeds.stream(config.seed, "expert"), 1 + r)
        episodes = run_episodes(env, policy, key, config.expert_episodes, params=params)
        new_obs, new_ids = steps_of(episodes, np.ones(config.expert_episodes, bool), int(episode.max()) + 1)
        obs, actions, episode = (np.concatenate(x) for x in ((obs, new_obs), (actions, label(new_obs)),
                                                              (episode, new_ids)))
        success = float(np.mean(episodes.cause == Cause.PATH_END))
        log(f"dagger {r}/{config.dagger}: the actor succeeded in {success:.1%} of {config.expert_episodes} "
            f"episodes; {len(new_obs)} steps labelled, fitting on {len(obs)}")
        params, more = fit(obs, actions, episode, config, log, actor.obs_names)
        history += [dict(h, round=r, epoch=len(history) + h["epoch"]) for h in more]
        rounds.append({"round": r, "actor_success_rate": success, "steps": int(len(new_obs))})
    return params, history, rounds


def train(config: BCConfig, log=print) -> dict:
    """Expert data, fit, evaluation, checkpoint: the whole of `python -m train.bc`."""
    t_start = time.perf_counter()
    env = make_env(config.scenario, **env_options(config))
    gains = PDGains.load_or_default(config.pd_gains)
    name, make_teacher = TEACHERS[config.teacher]
    teacher = make_teacher(env.params, gains)
    obs, actions, episode, stats = expert_data(env, teacher, seeds.stream(config.seed, "expert"),
                                               config.expert_episodes)
    log(f"expert: kept {stats['kept']} of {stats['episodes']} {name} episodes ({stats['steps']} steps)")
    if stats["kept"] < 2:
        raise RuntimeError(f"train.bc: {stats['kept']} of {stats['episodes']} expert episodes succeeded with the "
                           f"{name} on the gains {config.pd_gains or '(built in)'}; at least 2 are needed to learn "
                           f"from")
    t_data = time.perf_counter() - t_start
    params, history = fit(obs, actions, episode, config, log, env.obs_names)
    t_fit = time.perf_counter() - t_start - t_data
    actor = Actor(tuple(config.hidden), env.obs_names)
    params, history, stats["dagger"] = dagger(env, actor, labeller(teacher), (obs, actions, episode), params,
                                              history, config, log)
    t_dagger = time.perf_counter() - t_start - t_data - t_fit
    out = save_actor(config.out, params, tuple(config.hidden),
                     {"trained_by": "train.bc", "crowd": config.crowd, "teacher": config.teacher,
                      "dagger": config.dagger}, env.observation)
    metrics = evaluate(env, lambda o, k: actor.apply(params, o), config.eval_episodes, seed=0)
    log(format_report(metrics, "BC", "IL"))
    result = {
        "config": dataclasses.asdict(config), "expert": stats, "history": history,
        "best_val_mse": min(h["val_mse"] for h in history if h["round"] == history[-1]["round"]), "evaluation": metrics,
        "seconds": {"expert_data": round(t_data, 2), "fit": round(t_fit, 2), "dagger": round(t_dagger, 2),
                    "total": round(time.perf_counter() - t_start, 2)},
    }
    (out / "metrics.json").write_text(json.dumps(result, indent=1) + "\n")
    scalars = Scalars(out / "tensorboard", config.tensorboard)
    for row in history:
        scalars.add(row, row["epoch"], skip=("epoch", "round"))
    scalars.add({"evaluation": metrics}, history[-1]["epoch"])
    scalars.close()
    log(f"wrote {config.out} in {result['seconds']['total']:.1f} s")
    return result


def parse_config(argv=None) -> BCConfig:
    return flags.parse(BCConfig, argv, "python -m train.bc", __doc__.splitlines()[0])


def main(argv=None) -> None:
    config = parse_config(argv)
    try:
        train(config)
    except (ScenarioError, ValueError, RuntimeError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        sys.exit(f"interrupted: nothing was written to {config.out} (the actor is saved at the end); run it again")


if __name__ == "__main__":
    main(sys.argv[1:])
