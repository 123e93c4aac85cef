"""Tuning the PD expert's gains (the controller itself is `jaxnav.policies.pd_action`).

`python -m train.pd --out runs/pd_gains.json` runs a coordinate search over `TUNE_GRID` on
episodes of the tuning stream (`jaxnav.seeds`: never the evaluation's episodes) and writes the best
gains as JSON; `python -m train.evaluate --policy pd --gains FILE` and `python -m train.bc
--pd-gains FILE` use them.
"""

from __future__ import annotations

import dataclasses
import sys

from jaxnav import flags
from jaxnav.env import make_env
from jaxnav.flags import integer
from jaxnav.policies import PDGains, pd_action
from jaxnav.scenario import ScenarioError
from train.evaluate import evaluate

TUNE_GRID = {
    "kp_x": (0.002, 0.004, 0.008, 0.012, 0.016, 0.024),
    "kd_x": (0.0, 2.5e-4, 5e-4, 1e-3, 2e-3),
    "kp_d": (0.6, 1.2, 2.2, 3.0, 4.0),
    "kd_d": (0.0, 0.15, 0.3, 0.6),
    "v_ff": (0.3, 0.5, 0.6, 0.7),
}


def score(metrics: dict) -> float:
    """Lower is better: RMS centring error in 30 px units plus RMS distance error in 0.3 m units
    (each costs about 1 reward per step at that size), plus 10 per failed episode fraction."""
    return metrics["rms_e_x_px"] / 30.0 + metrics["rms_e_d_m"] / 0.3 + 10.0 * (1.0 - metrics["success_rate"])


def tune(env, grid: dict[str, tuple[float, ...]], num_episodes: int = 256, seed: int = 0, start: PDGains | None = None,
         log=None):
    """Coordinate search over `grid` (field -> candidate values), one field at a time, twice, on
    `num_episodes` episodes of the tuning stream for `seed`.

    Returns: (best gains, best score, [(gains, score), ...] tried).
    """
    def pd(gains, obs, key):  # the gains as params: one compiled evaluation serves every candidate
        return pd_action(gains, env.params, obs)

    def run(gains):
        return score(evaluate(env, pd, num_episodes, seed, purpose="tuning", params=gains))

    best = start or PDGains()
    best_score = run(best)
    tried = [(best, best_score)]
    for sweep in range(2):
        for name, values in grid.items():
            for value in values:
                gains = best.replace(**{name: value})
                s = run(gains)
                tried.append((gains, s))
                if s < best_score:
                    best, best_score = gains, s
            if log:
                log(f"sweep {sweep + 1}/2, {name}: best {getattr(best, name):g}, score {best_score:.4f}")
    return best, best_score, tried


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Settings of `python -m train.pd` (each is a flag of the same name, `_` written `-`)."""

    scenario: str = "paper"
    """Built-in scenario name (paper), procedural:SEED, a scenario JSON path, or a pool of maps: procedural (the 64 training maps), heldout (100 others), procedural:LOW-HIGH."""
    episodes: int = 256
    """Episodes per candidate gain set (tuning stream)."""
    seed: int = 0
    """Seed of the tuning stream."""
    out: str = "runs/pd_gains.json"
    """Where the tuned gains go (JSON)."""

    def __post_init__(self):
        integer("episodes", self.episodes, 1)
        integer("seed", self.seed, 0)
        flags.output_file("out", self.out, (".json",))


def main(argv=None) -> None:
    config = flags.parse(TuneConfig, argv, "python -m train.pd", "Tune the PD expert's gains.")
    try:
        env = make_env(config.scenario)
    except ScenarioError as e:
        sys.exit(f"error: --scenario: {e}")
    best, best_score, tried = tune(env, TUNE_GRID, config.episodes, config.seed, log=print)
    print(f"tried {len(tried)} gain sets; default score {tried[0][1]:.4f}, best {best_score:.4f}")
    print({k: v for k, v in dataclasses.asdict(best).items() if k in TUNE_GRID})
    best.save(config.out)
    print(f"wrote {config.out}")


if __name__ == "__main__":
    main(sys.argv[1:])
