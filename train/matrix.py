"""Controllers against scenarios: `python -m train.matrix --policy NAME=pd|DIR ... --scenario S ...`.

Each policy runs `--episodes` episodes (the evaluation stream of `--seed`) on each scenario; a pool
of maps (`heldout`: 100 procedural maps never trained on, randomised walking speeds) spreads the
episodes over its maps; `--crowd 0 4 8` runs each scenario with that many others walking too.
Printed: success, mean return, mean |e_x|, mean |e_d|, following rate, the share of time on the
wrong person, collisions with people and the causes of failure per pair; `--json FILE` keeps the
metrics.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from jaxnav import flags
from jaxnav.env import MAX_CROWD, make_env
from jaxnav.flags import integer, require
from jaxnav.policies import make_pd_policy
from jaxnav.scenario import ScenarioError
from train.checkpoint import CheckpointError, load_actor
from train.evaluate import evaluate

FAILURES = ("too_far", "too_close", "collision", "person_collision", "lost", "time_limit")


def split_policy(item: str) -> tuple[str, str]:
    """NAME=SOURCE -> (NAME, SOURCE); ValueError naming the field otherwise."""
    name, sep, source = item.partition("=")
    if not sep or not name or not source:
        raise ValueError(f"policy: expected NAME=pd or NAME=CHECKPOINT_DIR, got {item!r}")
    return name, source


def parse_policies(items: list[str]) -> dict:
    """NAME=pd or NAME=DIR -> name -> (policy (obs, key) factory of an env's params, the `make_env`
    options of what it reads); checkpoints read now."""
    out = {}
    for item in items:
        name, source = split_policy(item)
        if source == "pd":
            out[name] = (lambda params: make_pd_policy(params)), {}
        else:
            try:
                actor, _, settings = load_actor(source)
            except CheckpointError as e:
                raise CheckpointError(f"--policy {name}: {e}") from e
            out[name] = (lambda params, actor=actor: actor), settings["observation"]
    return out


def run(policies: dict, envs: dict, episodes: int, seed: int, log=print) -> dict:
    """policy name -> scenario -> `train.evaluate` metrics, for envs (scenario -> observation
    options as a sorted tuple of items -> env: each policy runs on the env of what it reads)."""
    results = {}
    for scenario, by_observation in envs.items():
        log(f"{scenario}: {episodes} episodes per policy")
        log("  policy        success    return  mean |e_x| px  mean |e_d| m  following  wrong person  failures")
        for name, (make, observation) in policies.items():
            env = by_observation[tuple(sorted(observation.items()))]
            m = evaluate(env, make(env.params), episodes, seed)
            results.setdefault(name, {})[scenario] = m
            failures = ", ".join(f"{c} {m['causes'][c]}" for c in FAILURES if m["causes"].get(c))
            log(f"  {name:12s} {m['success_rate']:7.1%}  {m['mean_return']:8.0f}  {m['mean_abs_e_x_px']:13.2f}  "
                f"{m['mean_abs_e_d_m']:12.4f}  {m['following_rate']:9.1%}  {m['wrong_person_share']:12.1%}  "
                f"{failures or '-'}")
    return results


@dataclasses.dataclass(frozen=True)
class MatrixConfig:
    """Settings of `python -m train.matrix` (each is a flag of the same name, `_` written `-`)."""

    policy: tuple[str, ...]
    """Controllers as NAME=pd or NAME=CHECKPOINT_DIR, one or more."""
    scenario: tuple[str, ...] = ("paper", "heldout")
    """Scenarios or pools of maps (procedural, heldout, procedural:LOW-HIGH), one or more."""
    crowd: tuple[int, ...] = (-1,)
    """Others walking in each scenario's episodes (jaxnav.crowd), one or more counts: each scenario
    runs once per count (named SCENARIO+N for N > 0); -1: the scenario's own (a file's "crowd", else 0)."""
    episodes: int = 1000
    """Episodes per policy and scenario (evaluation stream)."""
    seed: int = 0
    """Seed of the evaluation stream."""
    json: str = ""
    """Also write the metrics to this JSON file; empty: none."""

    def __post_init__(self):
        names = [split_policy(item)[0] for item in self.policy]
        repeated = sorted({n for n in names if names.count(n) > 1})
        require("policy", " ".join(self.policy), not repeated, f"distinct names (repeated: {', '.join(repeated)})")
        integer("episodes", self.episodes, 1)
        integer("seed", self.seed, 0)
        for n in self.crowd:
            require("crowd", " ".join(map(str, self.crowd)), isinstance(n, int) and -1 <= n <= MAX_CROWD,
                    f"counts of others in [0, {MAX_CROWD}] (or -1: each scenario's own)")
        flags.distinct("crowd", " ".join(map(str, self.crowd)), list(self.crowd))
        flags.distinct("scenario", " ".join(self.scenario), list(self.scenario))
        if self.json:
            flags.output_file("json", self.json, (".json",))


def main(argv=None) -> None:
    args = flags.parse(MatrixConfig, argv, "python -m train.matrix", __doc__.splitlines()[0])
    try:
        policies = parse_policies(args.policy)
        observations = {tuple(sorted(o.items())) for _, o in policies.values()}
        envs = {scenario + (f"+{n}" if n > 0 else ""): {o: make_env(scenario, **({} if n < 0 else {"crowd": n}), **dict(o))
                                                        for o in observations}
                for scenario in args.scenario for n in args.crowd}  # all load before any work
    except (CheckpointError, ScenarioError, ValueError) as e:
        sys.exit(f"error: {e}")
    results = run(policies, envs, args.episodes, args.seed)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
