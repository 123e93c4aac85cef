"""Top-down plots of a scenario with trajectories (paper Fig. 7 style).

`python -m jaxnav.plot --out docs/map.png` draws the `paper` map with one episode of the demo
follower from the scenario's nominal start.
"""

from __future__ import annotations

import dataclasses
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from jaxnav import flags  # noqa: E402
from jaxnav.flags import integer  # noqa: E402
from jaxnav.reward import Cause  # noqa: E402
from jaxnav.scenario import Scenario  # noqa: E402
from jaxnav.world import build_world  # noqa: E402


def draw_map(scenario: Scenario, ax=None, path: bool = True):
    """Walls, boxes, circles and (optionally) the pedestrian's smoothed path on `ax`."""
    ax = ax or plt.gca()
    for x0, y0, x1, y1 in scenario.walls:
        ax.plot([x0, x1], [y0, y1], color="k", lw=2)
    for x0, y0, x1, y1 in scenario.boxes:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.55"))
    for x, y, r in scenario.circles:
        ax.add_patch(Circle((x, y), r, color="0.55"))
    if path:
        xy = np.asarray(build_world(scenario, sensor_radius=1.0).path_xy)
        ax.plot(xy[:, 0], xy[:, 1], color="tab:orange", lw=1, ls="--", label="pedestrian path")
    ax.set_aspect("equal")
    ax.set_xlim(-0.3, scenario.size[0] + 0.3)
    ax.set_ylim(-0.3, scenario.size[1] + 0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def episode_slice(done: np.ndarray) -> slice:
    """The steps of the first episode in a (T,) done series, its last step included."""
    ends = np.flatnonzero(done)
    return slice(0, ends[0] + 1 if len(ends) else len(done))


def plot_trajectory(scenario: Scenario, traj, env_index: int = 0, ax=None, title: str | None = None):
    """The first episode of env `env_index` of a `jaxnav.Trajectory`: robot and pedestrian paths."""
    ax = draw_map(scenario, ax)
    steps = episode_slice(np.asarray(traj.done[:, env_index]))
    robot = np.asarray(traj.pose[steps, env_index])
    ped = np.asarray(traj.ped_xy[steps, env_index])
    ax.plot(ped[:, 0], ped[:, 1], color="tab:red", lw=2, label="pedestrian")
    ax.plot(robot[:, 0], robot[:, 1], color="tab:blue", lw=2, label="robot")
    ax.plot(*robot[0, :2], "o", color="tab:blue")
    ax.plot(*ped[0], "o", color="tab:red")
    cause = Cause(int(traj.cause[steps][-1, env_index]))
    n = robot.shape[0]
    ax.set_title(title or f"{scenario.name}: {n} steps ({n / 10:.0f} s), ended: {cause.name.lower()}")
    ax.legend(loc="upper right", fontsize=8)
    return ax


@dataclasses.dataclass(frozen=True)
class PlotConfig:
    """Settings of `python -m jaxnav.plot` (each is a flag of the same name, `_` written `-`)."""

    out: str
    """PNG file to write (.png)."""
    scenario: str = "paper"
    """Built-in scenario name, procedural:SEED, or a scenario JSON path."""
    steps: int = 1200
    """Control steps of the demo episode (0.1 s each)."""
    seed: int = 0
    """Seeds the episode's sensor noise."""
    mcap: str = ""
    """Also write the episode as an MCAP file for Foxglove (jaxnav.record); empty: none."""

    def __post_init__(self):
        flags.output_file("out", self.out, (".png",))
        if self.mcap:
            flags.output_file("mcap", self.mcap, (".mcap",))
        integer("steps", self.steps, 1)
        integer("seed", self.seed, 0)


def main(argv=None) -> None:
    import jax

    from jaxnav import pedestrian
    from jaxnav.env import make_env
    from jaxnav.policies import follower
    from jaxnav.rollout import rollout
    from jaxnav.scenario import ScenarioError

    config = flags.parse(PlotConfig, argv, "python -m jaxnav.plot", "Draw a map with one demo episode.")
    # Nominal start: the robot at the path's start facing the pedestrian, 2 m ahead of it on the path.
    try:
        env = make_env(config.scenario, start_distance=(2.0, 2.0), start_lateral=(0.0, 0.0),
                       start_heading=(0.0, 0.0), start_fraction=(0.0, 0.0))
    except ScenarioError as e:
        sys.exit(f"error: --scenario: {e}")
    traj = rollout(env, follower, jax.random.key(config.seed), num_envs=1, num_steps=config.steps)
    fig, ax = plt.subplots(figsize=(8, 5))
    plot_trajectory(env.scenario, traj, 0, ax)
    fig.tight_layout()
    fig.savefig(config.out, dpi=110)
    print(f"wrote {config.out}")
    if config.mcap:
        from jaxnav.record import RecordError, record_episode
        from jaxnav.rollout import episodes

        ep = episodes(env, follower, jax.random.key(config.seed), 1, config.steps)
        alive = np.asarray(ep.alive[:, 0])
        try:
            record_episode(config.mcap, env.scenario, env.params.world, env.params.robot.dt, np.asarray(ep.pose[alive, 0]),
                           np.asarray(pedestrian.positions(env.params.world, ep.ped_s[alive, 0])),
                           np.asarray(ep.obs[alive, 0]),
                           np.asarray(ep.detected[alive, 0]), np.asarray(ep.reward[alive, 0]))
        except RecordError as e:
            sys.exit(f"error: --mcap: {e}")
        print(f"wrote {config.mcap}")


if __name__ == "__main__":
    main()
