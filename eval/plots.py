"""The evaluation's pictures: trajectories on the map (paper Fig. 7), time series (Fig. 8), and a
video of the SAE frames with the detected and true boxes and a top-down inset."""

from __future__ import annotations

import pathlib

from jaxnav import extras

try:
    import cv2
except ImportError as e:
    raise extras.missing(e, __name__) from None
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from eval.report import NAMES  # noqa: E402
from jaxnav import pedestrian  # noqa: E402
from jaxnav.plot import draw_map  # noqa: E402
from jaxnav.reward import Cause  # noqa: E402


def pedestrian_xy(params, ped_s: np.ndarray) -> np.ndarray:
    """(..., 2) positions on the path for arc lengths `ped_s` (...)."""
    return np.asarray(pedestrian.positions(params.world, ped_s))


def trajectories(path: pathlib.Path, scenario, params, runs: dict) -> None:
    """One panel per controller: every episode's robot path (the first bold) and the first
    episode's pedestrian."""
    fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 4.6), squeeze=False)
    for ax, (name, ep) in zip(axes[0], runs.items()):
        draw_map(scenario, ax)
        for i in range(ep.alive.shape[1]):
            steps = ep.alive[:, i]
            xy = ep.pose[steps, i, :2]
            ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", lw=2 if i == 0 else 0.8, alpha=1 if i == 0 else 0.5,
                    label="robot" if i == 0 else None)
        steps = ep.alive[:, 0]
        ped = pedestrian_xy(params, ep.ped_s[steps, 0])
        ax.plot(ped[:, 0], ped[:, 1], color="tab:red", lw=1.5, label="pedestrian (episode 1)")
        causes = ", ".join(Cause(int(c)).name.lower() for c in ep.cause)
        ax.set_title(f"{NAMES.get(name, name)}: {ep.alive.shape[1]} episodes ({causes})", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def timeseries(path: pathlib.Path, name: str, params, ep) -> None:
    """v_r, w_r, x_box, d_ped of the first episode over time, with the targets and bands."""
    steps = ep.alive[:, 0]
    t = params.robot.dt * (np.flatnonzero(steps) + 1)
    obs = ep.obs[steps, 0]
    detected = ep.detected[steps, 0]
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    robot, task = params.robot, params.task
    rows = (("v_r [m/s]", 0, None, (robot.v_min, robot.v_max)), ("w_r [rad/s]", 1, 0.0, (-robot.w_max, robot.w_max)),
            ("x_box [px]", 2, task.x_target, (0, params.camera.davis.width)),
            ("d_ped [m]", 3, task.d_target, (task.d_ped_min, task.d_ped_max)))
    for ax, (label, i, target, band) in zip(axes, rows):
        ax.plot(t, obs[:, i], lw=1, color="tab:blue")
        if i >= 2:
            ax.plot(t[~detected], obs[~detected, i], ".", ms=2, color="tab:red", label="held (no detection)")
        if target is not None:
            ax.axhline(target, color="k", lw=0.8, ls="--", label="target")
        ax.axhspan(band[0], band[1], color="0.9", zorder=-1)
        ax.set_ylabel(label)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"{NAMES.get(name, name)}, episode 1: ended {Cause(int(ep.cause[0])).name.lower()} after "
                      f"{t[-1]:.1f} s")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


class Video:
    """An MP4 of one episode: the SAE composite (2x), the true box (green) and the detected one
    (red), and a top-down inset of the map with robot and pedestrian. With a crowd also the
    others' true boxes (yellow) and positions (grey), and the robot's box centre (a magenta line)
    with whom it is on."""

    SCALE, INSET = 2, 200

    def __init__(self, path: pathlib.Path, scenario, fps: float = 10.0):
        self.scenario = scenario
        self.width, self.height = 346 * self.SCALE, 260 * self.SCALE
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (self.width, self.height))
        if not self.writer.isOpened():
            raise OSError(f"{path}: cannot open an MP4 writer (OpenCV's mp4v)")
        self.frames = 0
        sx, sy = scenario.size
        self.m_per_px = max(sx, sy) / self.INSET
        self.inset = np.full((int(sy / self.m_per_px) + 1, self.INSET, 3), 255, np.uint8)
        for x0, y0, x1, y1 in scenario.walls:
            cv2.line(self.inset, self._px(x0, y0), self._px(x1, y1), (0, 0, 0), 1)
        for x0, y0, x1, y1 in scenario.boxes:
            cv2.rectangle(self.inset, self._px(x0, y0), self._px(x1, y1), (140, 140, 140), -1)
        for x, y, r in scenario.circles:
            cv2.circle(self.inset, self._px(x, y), max(1, int(r / self.m_per_px)), (140, 140, 140), -1)

    def _px(self, x, y):
        return int(x / self.m_per_px), int(self.inset.shape[0] - 1 - y / self.m_per_px)

    def add(self, sae_frame: np.ndarray, true_box, det_box, pose, ped_xy, people=None) -> None:
        """One frame; `people`: the row's `eval.loop.People`, or None."""
        gray = np.clip(0.5 * sae_frame[0] + 0.5 * sae_frame[1], 0, 255).astype(np.uint8)
        image = cv2.cvtColor(cv2.resize(gray, (self.width, self.height), interpolation=cv2.INTER_NEAREST),
                             cv2.COLOR_GRAY2BGR)
        s = self.SCALE
        if true_box[0] >= 0:
            cv2.rectangle(image, (int(s * true_box[0]), int(s * true_box[1])), (int(s * true_box[2]), int(s * true_box[3])),
                          (0, 200, 0), 1)
        if np.isfinite(det_box[0]):
            cv2.rectangle(image, (int(s * det_box[0]), int(s * det_box[1])), (int(s * det_box[2]), int(s * det_box[3])),
                          (0, 0, 255), 2)
        inset = self.inset.copy()
        if people is not None and people.others_xy is not None:
            for box in people.others_box:
                if box[0] >= 0:
                    cv2.rectangle(image, (int(s * box[0]), int(s * box[1])), (int(s * box[2]), int(s * box[3])),
                                  (0, 220, 220), 1)
            for xy in people.others_xy:
                cv2.circle(inset, self._px(*xy), 3, (120, 120, 120), -1)
            x = int(s * people.x_box)
            cv2.line(image, (x, 0), (x, self.height - 1), (255, 0, 255), 1)
            on = int(people.box_on)
            label = "on the followed person" if on == 0 else (f"on other {on}" if on > 0 else "on no one")
            cv2.putText(image, f"box {label}", (8, 44), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 0, 255), 1)
        cv2.circle(inset, self._px(*ped_xy), 3, (0, 0, 220), -1)
        cv2.circle(inset, self._px(pose[0], pose[1]), 3, (220, 80, 0), -1)
        tip = (pose[0] + 0.8 * np.cos(pose[2]), pose[1] + 0.8 * np.sin(pose[2]))
        cv2.line(inset, self._px(pose[0], pose[1]), self._px(*tip), (220, 80, 0), 1)
        h, w = inset.shape[:2]
        image[:h, -w:] = inset
        cv2.putText(image, f"{self.frames / 10:5.1f} s", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1)
        self.writer.write(image)
        self.frames += 1

    def close(self) -> None:
        self.writer.release()
