"""The shared evaluation: N seeded episodes of a policy, one per env, and their statistics.

Used by `train.bc`, `train.ddpg` and `eval`. `python -m train.evaluate --policy pd` prints the
table and writes JSON. Errors and Table 2's statistics are of what the robot observes (the
detector's x_box, the depth camera's d_ped), as in the paper.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import numpy as np

from jaxnav import baseline, flags, seeds
from jaxnav.env import MAX_CROWD, FollowEnv, make_env
from jaxnav.flags import integer, require
from jaxnav.policies import PDGains, make_eased_policy, make_pd_policy
from jaxnav.reward import Cause
from jaxnav.rollout import Episodes, Policy, episodes
from jaxnav.scenario import ScenarioError


# Paper Table 2: mean, median, std, min, max of v_r, w_r, x_box, d_ped.
PAPER_TABLE2 = {
    "PD": {"v_r": (0.6923, 0.6923, 0.1782, 0.0, 1.0), "w_r": (0.0328, 0.0318, 0.2711, -0.5, 0.5),
           "x_box": (167.0698, 167.0, 46.9139, 83.0, 260.0), "d_ped": (2.5889, 2.6414, 0.2587, 1.958, 3.1453)},
    "IL": {"v_r": (0.6704, 0.6977, 0.1778, 0.074, 1.0), "w_r": (0.0349, 0.0093, 0.3795, -0.5, 0.5),
           "x_box": (172.2215, 172.0, 34.3104, 96.0, 255.0), "d_ped": (2.0846, 2.0737, 0.1853, 1.6653, 2.6043)},
    "RL": {"v_r": (0.6568, 0.6692, 0.2407, 0.0, 1.0), "w_r": (0.0376, 0.0279, 0.3603, -0.5, 0.5),
           "x_box": (171.2376, 172.0, 27.4392, 112.0, 253.0), "d_ped": (2.0756, 2.0696, 0.1982, 1.6754, 2.7543)},
}
STATS = ("mean", "median", "std", "min", "max")


def run_episodes(env: FollowEnv, policy: Policy, key: jax.Array, num_episodes: int, max_steps: int | None = None,
                 params=None) -> Episodes:
    """One episode per env from the starts `key` seeds, stepped until all end (at most
    `max_steps`, by default the env's time limit): `jaxnav.rollout.episodes` as NumPy arrays.

    Args:
      policy: (obs (6,), key) -> action (2,); or, with `params`, (params, obs, key) -> action.
    """
    max_steps = max_steps or int(round(env.params.task.time_limit / env.params.robot.dt))
    return Episodes(*(np.asarray(x) for x in episodes(env, policy, key, num_episodes, max_steps, params)))


PERSONAL_SPACE_M = 0.5  # m between the bodies: closer is an intrusion (social metrics)


def social(episodes: Episodes, params) -> dict:
    """How the robot moved and whom it followed: the share of steps following (the box on the
    followed person and the measured distance within [d_ped_min, d_ped_max]), on the wrong person
    (the box on another) and, with a crowd, within PERSONAL_SPACE_M of another's body; the
    closest approach to another; collisions with people (Cause.PERSON_COLLISION); path
    irregularity (the heading's total absolute change per metre driven, rad/m); RMS jerk (the
    second difference of v_r over dt^2, inside each episode)."""
    alive = episodes.alive
    box_on = episodes.box_on[alive]
    d = episodes.obs[..., 3][alive]
    turn = np.abs((np.diff(episodes.pose[..., 2], axis=0) + np.pi) % (2 * np.pi) - np.pi)
    moved = np.hypot(*np.moveaxis(np.diff(episodes.pose[..., :2], axis=0), -1, 0))
    both = alive[1:]  # a step's change from the one before, inside the episode
    v = episodes.obs[..., 0]
    ok = alive[2:] & alive[1:-1] & alive[:-2]
    jerk = (v[2:] - 2 * v[1:-1] + v[:-2]) / params.robot.dt**2
    out = {
        "following_rate": float(np.mean((box_on == 0) & (d >= params.task.d_ped_min) & (d <= params.task.d_ped_max))),
        "wrong_person_share": float(np.mean(box_on >= 1)),
        "path_irregularity_rad_per_m": float(turn[both].sum() / max(moved[both].sum(), 1e-9)),
        "rms_jerk_mps3": float(np.sqrt(np.mean(jerk[ok] ** 2))) if ok.any() else 0.0,
        "person_collisions": int(np.sum(episodes.cause == Cause.PERSON_COLLISION)),
    }
    gap = episodes.person_gap
    if np.isfinite(gap).any():
        closest = np.where(alive, gap, np.inf).min(0)
        out.update(min_person_m=float(closest.min()), mean_min_person_m=float(closest.mean()),
                   intrusion_share=float(np.mean(gap[alive] < PERSONAL_SPACE_M)))
    return out


def summarize(episodes: Episodes, params) -> dict:
    """Success, causes, return (paper Eq. 5-6), errors, bands, lost time, obstacle distance,
    Table 2 statistics and the `social` metrics of `episodes`."""
    obs, alive = episodes.obs, episodes.alive
    steps = obs[alive]  # (S, 6) every step of every episode
    e_x = np.abs(steps[:, 2] - params.task.x_target)
    e_d = np.abs(steps[:, 3] - params.task.d_target)
    d = steps[:, 3]
    cause = episodes.cause
    lost = (~episodes.detected & alive).sum(0) * params.robot.dt
    min_obs = np.where(alive, obs[..., 4], np.inf).min(0)
    table = {
        name: dict(zip(STATS, (float(f(steps[:, i])) for f in (np.mean, np.median, np.std, np.min, np.max))))
        for i, name in ((0, "v_r"), (1, "w_r"), (2, "x_box"), (3, "d_ped"))
    }
    return {
        "episodes": int(len(cause)),
        "success_rate": float(np.mean(cause == Cause.PATH_END)),
        "causes": {c.name.lower(): int(np.sum(cause == c)) for c in Cause if c != Cause.RUNNING},
        "episode_length_s": float(episodes.length.mean() * params.robot.dt),
        "mean_return": float(np.where(alive, episodes.reward, 0.0).sum(0).mean()),
        "mean_abs_e_x_px": float(e_x.mean()),
        "rms_e_x_px": float(np.sqrt(np.mean(e_x**2))),
        "mean_abs_e_d_m": float(e_d.mean()),
        "rms_e_d_m": float(np.sqrt(np.mean(e_d**2))),
        "in_band_1_3m": float(np.mean((d >= 1.0) & (d <= 3.0))),
        "in_band_1.5_2.5m": float(np.mean((d >= 1.5) & (d <= 2.5))),
        "lost_s_per_episode": float(lost.mean()),
        "min_obstacle_m": float(min_obs.min()),
        "mean_min_obstacle_m": float(min_obs.mean()),
        "table2": table,
        **social(episodes, params),
    }


def evaluate(env: FollowEnv, policy: Policy, num_episodes: int = 1000, seed: int = 0, purpose: str = "evaluation",
             params=None) -> dict:
    """`num_episodes` episodes of `policy` on `env` from the starts of `purpose`'s stream for
    `seed` (`jaxnav.seeds`), summarised (see `summarize`); with `params`, policy is
    (params, obs, key) -> action (see `jaxnav.rollout`)."""
    if isinstance(num_episodes, bool) or not isinstance(num_episodes, int) or num_episodes < 1:
        raise ValueError(f"num_episodes: expected a positive integer, got {num_episodes!r}")
    return summarize(run_episodes(env, policy, seeds.stream(seed, purpose), num_episodes, params=params), env.params)


def format_report(metrics: dict, name: str, paper: str | None = None) -> str:
    """The metrics as text; Table 2 beside the paper's row for `paper` (PD, IL or RL)."""
    lines = [f"{name}: {metrics['episodes']} episodes, success {metrics['success_rate']:.1%}, "
             f"mean length {metrics['episode_length_s']:.1f} s",
             "  ends: " + ", ".join(f"{k} {v}" for k, v in metrics["causes"].items() if v)]
    for key in ("mean_return", "mean_abs_e_x_px", "rms_e_x_px", "mean_abs_e_d_m", "rms_e_d_m", "in_band_1_3m",
                "in_band_1.5_2.5m", "lost_s_per_episode", "min_obstacle_m", "mean_min_obstacle_m", "following_rate",
                "wrong_person_share", "path_irregularity_rad_per_m", "rms_jerk_mps3", "person_collisions",
                "min_person_m", "mean_min_person_m", "intrusion_share"):
        if key in metrics:
            lines.append(f"  {key:<27} {metrics[key]:10.4f}")
    lines.append(f"  {'':6} {'stat':<7}" + "".join(f"{c:>10}" for c in ("v_r", "w_r", "x_box", "d_ped")))
    for i, stat in enumerate(STATS):
        ours = "".join(f"{metrics['table2'][c][stat]:>10.4f}" for c in ("v_r", "w_r", "x_box", "d_ped"))
        lines.append(f"  {'ours':<6} {stat:<7}{ours}")
        if paper:
            theirs = "".join(f"{PAPER_TABLE2[paper][c][i]:>10.4f}" for c in ("v_r", "w_r", "x_box", "d_ped"))
            lines.append(f"  {'paper':<6} {stat:<7}{theirs}")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class EvaluateConfig:
    """Settings of `python -m train.evaluate` (each is a flag of the same name, `_` written `-`)."""

    policy: str
    """'pd' (the PD expert), 'eased' (the PD that eases off in turns, jaxnav.policies.eased_action; among others its box is associated by the track, as in the main job), 'baseline' (jaxnav.baseline, on the track and 8 LIDAR sectors) or an actor checkpoint directory (train.bc, train.ddpg)."""
    gains: str = ""
    """With --policy pd: a PD gains JSON file (python -m train.pd --out); empty: the built-in gains."""
    scenario: str = "paper"
    """Built-in scenario name (paper), procedural:SEED, a scenario JSON path, or a pool of maps: procedural (the 64 training maps), heldout (100 others), procedural:LOW-HIGH."""
    crowd: int = -1
    """Other pedestrians walking in every episode (jaxnav.crowd); -1: the scenario's own (a file's "crowd", else 0)."""
    episodes: int = 1000
    """Episodes, one per env (evaluation stream)."""
    seed: int = 0
    """Seed of the evaluation stream."""
    json: str = ""
    """Also write the metrics to this JSON file; empty: none."""

    def __post_init__(self):
        integer("episodes", self.episodes, 1)
        integer("seed", self.seed, 0)
        integer("crowd", self.crowd, -1)
        require("crowd", self.crowd, self.crowd <= MAX_CROWD, f"at most {MAX_CROWD} others")
        require("gains", self.gains, not self.gains or self.policy == "pd", "no gains file unless --policy pd")
        if self.json:
            flags.output_file("json", self.json, (".json",))


def main(argv=None) -> None:
    args = flags.parse(EvaluateConfig, argv, "python -m train.evaluate", __doc__.splitlines()[0])
    observation, actor = baseline.OBSERVATION if args.policy in ("baseline", "eased") else {}, None
    if args.policy not in ("pd", "eased", "baseline"):
        from train.checkpoint import CheckpointError, load_actor

        try:
            actor = load_actor(args.policy)
        except CheckpointError as e:
            sys.exit(f"error: --policy: expected 'pd', 'eased', 'baseline' or a checkpoint directory: {e}")
        observation = actor[2]["observation"]  # the env gives the actor what it was trained to read
    try:
        env = make_env(args.scenario, **({} if args.crowd < 0 else {"crowd": args.crowd}), **observation)
    except ScenarioError as e:
        sys.exit(f"error: --scenario: {e}")
    except ValueError as e:
        sys.exit(f"error: {e}")
    if args.policy == "baseline":
        policy, name, paper = baseline.make_baseline(env), "baseline", None
    elif args.policy == "eased":
        policy, name, paper = make_eased_policy(env.params), "eased PD", None
    elif args.policy == "pd":
        try:
            gains = PDGains.load_or_default(args.gains)
        except ValueError as e:
            sys.exit(f"error: --gains: {e}")
        policy, name, paper = make_pd_policy(env.params, gains), "PD", "PD"
    else:
        policy, _, settings = actor
        name = f"checkpoint {args.policy}"
        paper = "IL" if settings.get("trained_by") == "train.bc" else "RL"
    t0 = time.perf_counter()
    metrics = evaluate(env, policy, args.episodes, args.seed)
    metrics["seconds"] = round(time.perf_counter() - t0, 2)
    print(format_report(metrics, name, paper))
    print(f"  ({metrics['seconds']:.1f} s including compilation)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(metrics, f, indent=1)


if __name__ == "__main__":
    main()
