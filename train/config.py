"""The DDPG / TD3 configuration: one frozen dataclass, every field a flag of `python -m train.ddpg`.

Defaults are the paper's (Table 1) where it gives a value; the rest are ours and say why. TD3 is
three switches of the same learner: `--twin-critics --target-noise 0.2 --policy-delay 2`.
"""

from __future__ import annotations

import dataclasses

from jaxnav.env import MAX_CROWD, EnvConfig, observation_of
from jaxnav.flags import finite, integer, output_dir, require, widths
from jaxnav.maps import file_crowd

CRITIC_HIDDEN = (128, 128)
"""The critic's hidden layer widths by default (DDPGConfig.critic_hidden)."""

PLACEMENT = ("coordinator", "num_processes", "process_id", "cluster_timeout_s")
"""Fields that say where a run computes, not what: a run resumes, and its processes agree, whatever
they are (the result does not depend on how the shards are placed)."""


def check_placement(config) -> None:
    """ValueError naming the field unless `config`'s PLACEMENT fields (train.ddpg's, and the
    commands that train.launch starts the same way) make sense together."""
    integer("cluster_timeout_s", config.cluster_timeout_s, 1)
    integer("num_processes", config.num_processes, 1)
    integer("process_id", config.process_id, 0)
    if config.coordinator not in ("", "auto"):
        host, _, port = config.coordinator.rpartition(":")
        require("coordinator", config.coordinator, bool(host) and port.isdigit() and 0 < int(port) < 65536,
                "HOST:PORT, 'auto' or ''")
        require("process_id", config.process_id, config.process_id < config.num_processes,
                f"a number below num_processes ({config.num_processes})")
        return
    for name, alone in (("num_processes", 1), ("process_id", 0)):
        require(name, getattr(config, name), getattr(config, name) == alone,
                f"{alone} without --coordinator HOST:PORT" + (" (it comes from the cluster with "
                                                            "--coordinator auto)" if config.coordinator else ""))


def env_options(config) -> dict:
    """The `make_env` options of a run's training episodes (train.ddpg's, train.bc's): its crowd
    mixture and its actor's observation."""
    mixed = config.crowd_min < config.crowd
    return {"crowd": config.crowd, "crowd_min": config.crowd_min if mixed else None, **observation_of(config)}


def check_env_options(config, crowd: int) -> None:
    """ValueError naming the field unless a run's crowd mixture and observation fields (train.ddpg's,
    train.bc's) make sense: crowd in [0, MAX_CROWD], crowd_min in [0, crowd], the observation's
    as `EnvConfig` checks them. A crowd of -1 becomes the scenario file's (`jaxnav.maps.file_crowd`)
    or, on any other scenario, `crowd`."""
    if config.crowd == -1:
        own = file_crowd(config.scenario)
        object.__setattr__(config, "crowd", crowd if own is None else own)  # frozen: set once, as it is built
    for name in ("crowd", "crowd_min"):
        integer(name, getattr(config, name), 0)
    require("crowd", config.crowd, config.crowd <= MAX_CROWD, f"at most {MAX_CROWD} others")
    require("crowd_min", config.crowd_min, config.crowd_min <= config.crowd, f"at most crowd ({config.crowd})")
    EnvConfig(**observation_of(config))


def as_saved_before(saved: dict) -> dict:
    """A run's saved config with the fields added since given the values it ran with: all its
    `crowd` others in every episode, its final comparison with them, the paper's observation and
    the paper's 30-30 critic."""
    crowd = saved.get("crowd", 0)
    return {"crowd": crowd, "crowd_min": crowd, "final_crowds": [crowd], "track": False, "sectors": 0, "stack": 1,
            "critic_hidden": [30, 30], **saved}


def differing_field(a: dict, b: dict, skip: tuple[str, ...] = ()) -> str | None:
    """The first field (in sorted order) whose value differs between configs `a` and `b` (as
    JSON dicts), `skip` apart; None if they agree."""
    return next((name for name in sorted(set(a) | set(b)) if name not in skip and a.get(name) != b.get(name)), None)


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """Settings of `python -m train.ddpg` (each is a flag of the same name, `_` written `-`)."""

    out: str = "runs/ddpg"
    """Run directory: checkpoints, metrics.jsonl, the trained actor, the BC actor if trained here."""
    scenario: str = "procedural"
    """Where it trains: built-in scenario name (paper), procedural:SEED, a scenario JSON path, or a
    pool of maps (procedural: the 64 training maps with randomised walks; heldout: 100 others;
    procedural:LOW-HIGH), one per episode. Ours: across maps; the actor then beats the PD on the
    held-out maps and on the paper map as well (README)."""
    final_scenario: str = "heldout"
    """Where the final comparison runs ('' for the training scenario): by default the 100 held-out
    maps, never trained on."""
    crowd: int = -1
    """The most other pedestrians of a training episode (jaxnav.crowd: they block the LIDAR, hide
    the person, are detected, and the robot's box is the one it associates); 0: the paper's one
    person alone; -1: a scenario file's own "crowd", 8 on any other scenario (the main job's)."""
    crowd_min: int = 0
    """The fewest: each training episode (and the BC teacher's) draws how many walk, uniformly
    from crowd_min to crowd (EnvConfig.crowd_min); crowd_min = crowd: that many in every one."""
    final_crowds: tuple[int, ...] = (0, 4, 8)
    """The final comparison runs once with each of these many others."""
    track: bool = True
    """The actor observes the followed person's track (jaxnav.track) after the paper's six
    numbers, and the association among a crowd is by the track's predicted column."""
    sectors: int = 8
    """...and the LIDAR's nearest return in this many sectors (0: none)."""
    stack: int = 1
    """...and the last `stack` observations, newest first (1: the current one alone)."""
    pd_gains: str = ""
    """The PD expert's gains (BC's teacher and the reference): a JSON file of python -m train.pd,
    '' for the built-in gains."""
    init_actor: str = "pd"
    """'pd' (ours: a residual actor, the PD's action plus a learned correction that starts at zero,
    so the run starts from the PD itself; --anchor pulls toward it), 'bc' (the paper's warm start:
    behaviour cloning with train.bc's defaults into OUT/bc, reused if already there; the default
    until 2026-12-24), a checkpoint directory, or 'random' (the paper's alternative: no warm start)."""
    seed: int = 0
    """Seeds the run's streams (jaxnav.seeds): training (network init, envs, noise, replay
    sampling), selection (periodic evaluations); the final comparison uses the evaluation stream
    of seed 0."""

    num_envs: int = 512
    """Envs stepped in parallel; each step of the batch adds num_envs transitions."""
    total_env_steps: int = 6_000_000
    """Length of the run: env-steps collected after the prefill, rounded up to whole calls. The
    main job's 24M-step run (2026-12-24) kept its actor of 5.14M env-steps: none of the 19
    selections after it did better, so 6M keeps the same actor in a quarter of the time."""
    updates_per_step: int = 4
    """Gradient updates per step of the env batch (per num_envs transitions)."""
    batch_size: int = 256
    """Transitions per gradient update (paper Table 1: 64; ours trains on 4x fewer updates per
    transition than the paper's one-per-step, so each update averages more)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (paper Table 1)."""
    learning_starts: int = 20_000
    """Transitions collected with the initial actor before the first update."""

    gamma: float = 0.99
    """Discount (paper Table 1)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (paper Table 1)."""
    critic_lr: float = 1e-4
    """Adam learning rate of the critic (paper Table 1)."""
    tau: float = 0.001
    """Soft target update rate (paper Table 1)."""
    critic_hidden: tuple[int, ...] = CRITIC_HIDDEN
    """The critic's hidden layer widths (paper: 30, 30; the actor keeps the paper's 30, 30). Ours:
    128, 128. On the held-out maps, from the main job's BC actor, 24M env-steps, 1000 episodes at
    each size: 88.7 / 41.0 / 19.4 % success and 12136 / 5388 / 2835 return alone, with 4 and with 8
    others, against 89.1 / 38.9 / 18.8 % and 10788 / 4800 / 2511 with 30, 30. 256, 256 stepped at
    0.6x the env-steps/s and succeeded no more often on the selection episodes (docs/training.md)."""
    reward_scale: float = 0.01
    """Rewards are multiplied by this in the TD target: the paper's +-500 would put Q in the
    tens of thousands. A positive rescaling leaves the optimal policy unchanged."""
    critic_warmup: int = 2_000
    """Updates of the critic alone before the actor learns, so a warm-started actor is not pushed
    by an untrained critic."""

    anchor: float = 1.0
    """Pull of the actor toward the initial actor's actions (the PD's for a residual actor: its
    correction toward zero): the actor loss adds anchor x mean|Q| x the mean squared action
    difference (TD3+BC's term; its alpha = 2.5 is 0.4 here). 0 is the paper's DDPG. Ours: from
    the PD (--init-actor pd, the default), 0.03 leaves the PD's success within 1M env-steps; 0.4
    and 1.0 stay within 2.5 points under it on the selection episodes, and held out 1.0 holds it at
    every size (docs/training.md: A residual actor on the PD). From BC (0.03 until 2026-12-24): plain DDPG (0) leaves the BC actor
    for a far worse one within 1M env-steps and has not come back to the PD by 12M. On the paper
    map, from the same BC actor, 12M env-steps, 1000 episodes: 0.02 return 8748, 0.1 18244, 0.4
    17859 (PD 17615). Across maps: 0.1 (12M env-steps) stays at the BC actor (on the training
    pool: 61.0 % / 3381 against the PD's 61.4 % / 3649); 0.03 (24M) moves off it and beats the
    PD on the held-out maps and the paper map. With --init-actor random the pull is toward that random
    start: use --anchor 0 there."""

    ou_mu: tuple[float, ...] = (0.0, 0.0)
    """Ornstein-Uhlenbeck mean per action (dv, dw), in normalised action units [-1, 1]."""
    ou_theta: tuple[float, ...] = (0.0, 0.2)
    """OU mean reversion per action and control step (paper Table 1's values)."""
    ou_sigma: tuple[float, ...] = (0.2, 0.3)
    """OU scale per action and control step, in normalised action units: paper Table 1's numbers
    applied to the actor's [-1, 1] output. The paper adds them to the scaled increments (m/s,
    rad/s); that reading is 5x (dv, 0.2 m/s of dv_max 0.2) and 2x (dw, 0.3 rad/s of dw_max 0.5)
    larger here: --ou-sigma 1.0 0.6. The noise restarts at 0 with each episode; with theta = 0
    the dv noise is a random walk."""

    privileged_critic: bool = False
    """An asymmetric actor-critic: the critic reads, beside the observation, the true state's
    readings of jaxnav.privileged (the person's true place and velocity, the nearest others'); the
    actor, which the robot runs, the observation alone. Off by default: the main job with it held
    out 88.5 / 38.7 / 19.4 % alone, with 4 and with 8 others (without: 88.5 / 38.5 / 19.9 %; the PD
    88.3 / 39.5 / 20.3 %), and earned 1.05-1.12x the return (docs/training.md)."""
    twin_critics: bool = False
    """TD3's clipped double Q: two critics, the TD target takes the smaller."""
    target_noise: float = 0.0
    """TD3's target policy smoothing: std of the noise on the target action (0 = DDPG)."""
    target_noise_clip: float = 0.5
    """Clip of that noise, in normalised action units."""
    policy_delay: int = 1
    """TD3's delayed actor: the actor and the targets update every this many critic updates."""

    shards: int = 2
    """The env batch, replay and gradient batch are split into this many equal shards, each with
    its own random stream; devices take equal parts, so a run gives the same result on any
    device count that divides it."""
    steps_per_call: int = 500
    """Steps of the env batch per jitted call; the host logs and checks for NaN between calls."""
    eval_every: int = 1_000_000
    """Env-steps between evaluations (rounded up to whole calls); the best actor is kept."""
    eval_episodes: int = 200
    """Episodes per periodic evaluation (the selection stream: not the final report's episodes)."""
    checkpoint_every: int = 1_000_000
    """Env-steps between checkpoints of the whole run (rounded up to whole calls)."""
    final_episodes: int = 1000
    """Episodes (evaluation stream, seed 0) of the final comparison of the kept actor with the PD and BC actors
    (0 skips it)."""
    resume: bool = False
    """Continue the run in OUT from its last checkpoint (the config must match)."""
    tensorboard: bool = True
    """Also write the metrics.jsonl scalars as TensorBoard events in OUT/tensorboard."""

    coordinator: str = ""
    """HOST:PORT of process 0's coordination service: the run spreads over num_processes
    processes (jax.distributed; python -m train.launch starts them on one machine). 'auto': the
    addresses and counts of the cluster JAX detects (SLURM, Open MPI). '' (default): one process."""
    num_processes: int = 1
    """Processes of the run (with --coordinator HOST:PORT); each holds an equal part of the shards."""
    process_id: int = 0
    """This process's number, 0 to num_processes - 1 (with --coordinator HOST:PORT); process 0
    evaluates, logs and writes the metrics, the actors and the report."""
    cluster_timeout_s: int = 120
    """Seconds a process waits for the others to join at the start, and for a silent one while
    running before every process stops (the coordination service's heartbeat)."""

    def __post_init__(self):
        output_dir("out", self.out)
        positive = ("num_envs", "total_env_steps", "updates_per_step", "batch_size", "buffer_size",
                    "policy_delay", "shards", "steps_per_call", "eval_every", "eval_episodes",
                    "checkpoint_every")
        for name in positive:
            integer(name, getattr(self, name), 1)
        for name in ("learning_starts", "final_episodes", "critic_warmup"):
            integer(name, getattr(self, name), 0)
        for name in ("actor_lr", "critic_lr", "reward_scale"):
            require(name, getattr(self, name), finite(getattr(self, name)) and getattr(self, name) > 0,
                     "a positive number")
        require("gamma", self.gamma, finite(self.gamma) and 0 <= self.gamma < 1, "a number in [0, 1)")
        widths("critic_hidden", self.critic_hidden)
        require("tau", self.tau, finite(self.tau) and 0 < self.tau <= 1, "a number in (0, 1]")
        for name in ("target_noise", "target_noise_clip", "anchor"):
            require(name, getattr(self, name), finite(getattr(self, name)) and getattr(self, name) >= 0,
                     "a non-negative number")
        for name in ("ou_mu", "ou_theta", "ou_sigma"):
            value = getattr(self, name)
            require(name, value, isinstance(value, tuple) and len(value) == 2 and all(map(finite, value)),
                     "two finite numbers (dv, dw)")
        require("ou_theta", self.ou_theta, all(0 <= t <= 1 for t in self.ou_theta), "values in [0, 1]")
        require("ou_sigma", self.ou_sigma, all(s >= 0 for s in self.ou_sigma), "non-negative values")
        for name in ("num_envs", "batch_size", "buffer_size"):
            require(name, getattr(self, name), getattr(self, name) % self.shards == 0,
                     f"a multiple of shards ({self.shards})")
        require("buffer_size", self.buffer_size, self.buffer_size >= self.num_envs,
                 f"at least num_envs ({self.num_envs})")
        require("learning_starts", self.learning_starts, self.learning_starts <= self.buffer_size,
                 f"at most buffer_size ({self.buffer_size})")
        check_env_options(self, crowd=8)
        crowds = self.final_crowds
        require("final_crowds", crowds, isinstance(crowds, tuple) and len(crowds) > 0 and all(
            isinstance(k, int) and not isinstance(k, bool) and 0 <= k <= MAX_CROWD for k in crowds),
            f"one or more numbers of others in [0, {MAX_CROWD}]")
        require("final_crowds", crowds, len(set(crowds)) == len(crowds), "each number once (it is repeated)")
        check_placement(self)
        require("shards", self.shards, self.shards % self.num_processes == 0,
                f"a multiple of num_processes ({self.num_processes}): each process holds an equal part")
        require("init_actor", self.init_actor, isinstance(self.init_actor, str) and self.init_actor != "",
                 "'bc', 'pd', 'random' or a checkpoint directory")

    @property
    def distributed(self) -> bool:
        """Whether the run joins a multi-process run (jax.distributed) before any work."""
        return self.coordinator != ""

    @property
    def env_steps_per_call(self) -> int:
        return self.num_envs * self.steps_per_call

    @property
    def num_calls(self) -> int:
        """Jitted calls of the run, after the prefill (total_env_steps rounded up to whole calls)."""
        return -(-self.total_env_steps // self.env_steps_per_call)

    @property
    def prefill_steps(self) -> int:
        """Steps of the env batch before the first update (learning_starts rounded up)."""
        return -(-self.learning_starts // self.num_envs)

    def every(self, env_steps: int) -> int:
        """An interval in env-steps as a number of calls (at least one)."""
        return max(1, -(-env_steps // self.env_steps_per_call))
