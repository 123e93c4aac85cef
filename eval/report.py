"""The evaluation's numbers: the shared metrics per controller, the detector's figures, the
paper's Table 2 beside ours, and the fidelity of the noise model to the detector in the loop."""

from __future__ import annotations

import numpy as np

from jaxnav import stats
from jaxnav.rollout import Episodes
from train.evaluate import STATS, summarize

QUANTITIES = ("v_r", "w_r", "x_box", "d_ped")
NAMES = {"pd": "PD", "baseline": "baseline", "il": "IL", "rl": "RL"}

# The paper's Table 2: controller -> stat -> (v_r, w_r, x_box, d_ped).
PAPER_TABLE2 = {
    "pd": {"mean": (0.6923, 0.0328, 167.0698, 2.5889), "median": (0.6923, 0.0318, 167.0000, 2.6414),
           "std": (0.1782, 0.2711, 46.9139, 0.2587), "min": (0.0000, -0.5000, 83.0000, 1.9580),
           "max": (1.0000, 0.5000, 260.0000, 3.1453)},
    "il": {"mean": (0.6704, 0.0349, 172.2215, 2.0846), "median": (0.6977, 0.0093, 172.0000, 2.0737),
           "std": (0.1778, 0.3795, 34.3104, 0.1853), "min": (0.0740, -0.5000, 96.0000, 1.6653),
           "max": (1.0000, 0.5000, 255.0000, 2.6043)},
    "rl": {"mean": (0.6568, 0.0376, 171.2376, 2.0756), "median": (0.6692, 0.0279, 172.0000, 2.0696),
           "std": (0.2407, 0.3603, 27.4392, 0.1982), "min": (0.0000, -0.5000, 112.0000, 1.6754),
           "max": (1.0000, 0.5000, 253.0000, 2.7543)},
}

FIDELITY = (("success_rate", "success"), ("mean_return", "return"), ("mean_abs_e_x_px", "mean |e_x| px"),
            ("mean_abs_e_d_m", "mean |e_d| m"), ("detection_rate", "detection rate"),
            ("lost_s_per_episode", "lost s per episode"), ("std_x_box_px", "std x_box px (Table 2)"),
            ("std_d_ped_m", "std d_ped m (Table 2)"))


def metrics(episodes: Episodes, params) -> dict:
    """The shared evaluation's metrics (`train.evaluate.summarize`) plus the detection rate
    (detected steps among the episodes' steps)."""
    out = summarize(episodes, params)
    out["detection_rate"] = float(episodes.detected[episodes.alive].mean())
    out["std_x_box_px"] = out["table2"]["x_box"]["std"]
    out["std_d_ped_m"] = out["table2"]["d_ped"]["std"]
    return out


INTERVAL_FIGURES = ("success_rate", "mean_return", "mean_abs_e_x_px", "mean_abs_e_d_m", "detection_rate",
                    "lost_s_per_episode", "std_x_box_px", "std_d_ped_m")
PAIRS = (("rl", "pd"), ("rl", "baseline"), ("rl", "il"))  # paired differences reported, where both controllers ran


def bootstrap(episodes: dict, params, seed: int, resamples: int = 1000) -> dict:
    """Episode-level bootstrap 95 % intervals of each of `INTERVAL_FIGURES` per controller, and of
    the paired differences `PAIRS` (every controller ran the same starts: one resample of episode
    indices serves all, so a difference keeps its pairing).

    Args:
      episodes: controller -> `Episodes` (numpy), the same number of episodes each.
      seed: seeds the resampling (numpy's generator), so the intervals are reproducible.
    Returns:
      {"controllers": {name: {figure: [low, high]}}, "differences": {"rl-pd": {figure: [point, low, high]}}}.
    """
    names = list(episodes)
    n = len(episodes[names[0]].cause)
    rng = np.random.default_rng(seed)
    draws = {name: {f: np.empty(resamples) for f in INTERVAL_FIGURES} for name in names}
    for b, rows in enumerate(stats.resampled_rows(rng, n, resamples)):
        for name in names:
            m = metrics(episodes[name].select(rows), params)
            for f in INTERVAL_FIGURES:
                draws[name][f][b] = m[f]

    def interval(x):
        return stats.interval(x).tolist()

    point = {name: metrics(ep, params) for name, ep in episodes.items()}
    out = {"resamples": resamples, "controllers": {name: {f: interval(draws[name][f]) for f in INTERVAL_FIGURES}
                                                   for name in names}, "differences": {}}
    for a, c in PAIRS:
        if a in episodes and c in episodes:
            out["differences"][f"{a}-{c}"] = {f: [point[a][f] - point[c][f], *interval(draws[a][f] - draws[c][f])]
                                              for f in INTERVAL_FIGURES}
    return out


def interval_lines(intervals: dict) -> list[str]:
    """The intervals as text: per controller, then the paired differences."""
    lines = [f"  95 % intervals ({intervals['resamples']} episode resamples): success, return, mean |e_x| px, "
             f"mean |e_d| m"]
    fmt = ("{:.1%}", "{:.0f}", "{:.2f}", "{:.4f}")
    shown = INTERVAL_FIGURES[:4]
    for name, figs in intervals["controllers"].items():
        parts = [f"[{f.format(figs[k][0])}, {f.format(figs[k][1])}]" for k, f in zip(shown, fmt)]
        lines.append(f"  {NAMES.get(name, name):10s} " + "  ".join(parts))
    for pair, figs in intervals["differences"].items():
        a, c = (NAMES.get(x, x) for x in pair.split("-"))
        parts = [f"{f.format(figs[k][0]).lstrip()} [{f.format(figs[k][1])}, {f.format(figs[k][2])}]"
                 for k, f in zip(shown, fmt)]
        lines.append(f"  {a} - {c:6s} " + "  ".join(parts))
    return lines


def detector_figures(episodes: Episodes, record, params, detector_s: float, calls: int, batches: int) -> dict:
    """What the detector did: rate on steps with the person in view, false positives (a box with
    nobody in view, or whose centre is outside the person's true box), lost time, calls, time."""
    alive = episodes.alive
    true, det = record.true_box, record.det_box
    in_view = (true[..., 0] >= 0) & (true[..., 2] - true[..., 0] >= 4) & alive
    found = np.isfinite(det[..., 0]) & alive
    centre = 0.5 * (det[..., 0] + det[..., 2])
    on_person = found & in_view & (centre >= true[..., 0]) & (centre <= true[..., 2])
    steps = int(alive.sum())
    return {
        "steps": steps,
        "steps_in_view": int(in_view.sum()),
        "detection_rate_in_view": float((found & in_view).sum() / max(in_view.sum(), 1)),
        "on_person_rate_in_view": float(on_person.sum() / max(in_view.sum(), 1)),
        "false_positives_per_step": float((found & ~on_person).sum() / max(steps, 1)),
        "lost_s_per_episode": float(((~episodes.detected) & alive).sum(0).mean() * params.robot.dt),
        "detector_calls": int(calls),
        "calls_saved": float(1.0 - calls / max(steps, 1)),
        "detector_ms_per_call": float(1e3 * detector_s / max(calls, 1)),
        "detector_ms_per_batch": float(1e3 * detector_s / max(batches, 1)),
    }


def table2(results: dict) -> str:
    """Markdown in the paper's Table 2 layout: per controller and statistic, ours | paper."""
    lines = ["| controller | stat | " + " | ".join(f"{q} ours | {q} paper" for q in QUANTITIES) + " |",
             "| --- | --- | " + " | ".join("---: | ---:" for _ in QUANTITIES) + " |"]
    for name, m in results.items():
        for i, stat in enumerate(STATS):
            ours = [m["table2"][q][stat] for q in QUANTITIES]
            paper = PAPER_TABLE2.get(name, {}).get(stat)
            cells = [f"{o:.4f} | {paper[j]:.4f}" if paper else f"{o:.4f} | -" for j, o in enumerate(ours)]
            lines.append(f"| {NAMES.get(name, name)} | {stat} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def relative(a: float, b: float) -> float:
    """(a - b) / |b|, 0 when both are 0, inf when only b is."""
    if b == 0:
        return 0.0 if a == 0 else float("inf")
    return (a - b) / abs(b)


def order(names) -> str:
    """A ranking as text, best first: "RL > IL > PD"."""
    return " > ".join(NAMES.get(n, n) for n in names)


def fidelity(loop: dict, model: dict, loop_ci: dict | None = None, model_ci: dict | None = None,
             tolerance: float = 0.1) -> tuple[str, dict]:
    """Per controller, the noise model's figures beside the detector-in-the-loop ones (each with its
    95 % interval where `loop_ci` / `model_ci`, `bootstrap`'s, are given), the relative difference
    (model - loop) / |loop| and whether it is within `tolerance`; then the controllers' ranking by
    return under each. As markdown and data."""
    def num(x):
        return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.4g}"

    def ci(intervals, name, key):
        x = (intervals or {}).get("controllers", {}).get(name, {}).get(key)
        return f" [{num(x[0])}, {num(x[1])}]" if x else ""

    lines = ["| controller | metric | detector in the loop [95 %] | noise model [95 %] | difference | within 10% |",
             "| --- | --- | ---: | ---: | ---: | --- |"]
    data = {}
    names = [n for n in loop if n in model]
    for name in names:
        data[name] = {}
        for key, label in FIDELITY:
            a, b = loop[name][key], model[name][key]
            diff = relative(b, a)
            ok = abs(diff) <= tolerance
            data[name][key] = {"loop": a, "model": b, "relative": diff, "within": ok}
            lines.append(f"| {NAMES.get(name, name)} | {label} | {num(a)}{ci(loop_ci, name, key)} | "
                         f"{num(b)}{ci(model_ci, name, key)} | {100 * diff:+.1f}% | {'yes' if ok else 'no'} |")
    within = sum(f["within"] for d in data.values() for f in d.values())
    ranks = {title: sorted(names, key=lambda n, r=r: -r[n]["mean_return"]) for title, r in
             (("loop", loop), ("model", model))}
    data["_ranking"] = {**ranks, "same": ranks["loop"] == ranks["model"], "within": within,
                        "figures": sum(len(d) for k, d in data.items() if not k.startswith("_"))}
    lines += ["", f"{within} of {data['_ranking']['figures']} figures within 10 %. Ranking by return: in the loop "
              f"{order(ranks['loop'])}; under the noise model {order(ranks['model'])} "
              f"({'the same' if data['_ranking']['same'] else 'not the same'})."]
    return "\n".join(lines) + "\n", data
