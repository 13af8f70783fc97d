"""Evaluation outputs: `results.md` (papers' table layout), matplotlib plots (Agg, headless)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ilkit.eval.metrics import NUPLAN_COMFORT
from ilkit.eval.rollout import EpisodeLog

# (metric key, column title, scale to the shown unit)
TABLE_COLUMNS = (("collision", "Collision %", 100.0), ("offroad", "Off-road %", 100.0),
                 ("discomfort", "Discomfort %", 100.0), ("l2", "L2 m", 1.0), ("success", "Success %", 100.0),
                 ("progress", "Progress %", 100.0), ("latency_ms", "Latency ms", 1.0))


def fmt(stat: dict[str, float], scale: float = 1.0) -> str:
    """`mean ± ci` with two decimals; the CI is omitted where it is undefined (one sample)."""
    mean, ci = stat["mean"], stat["ci95"]
    if not math.isfinite(mean):
        return "–"
    return f"{mean * scale:.2f}" + (f" ± {ci * scale:.2f}" if math.isfinite(ci) else "")


def results_markdown(methods: dict[str, dict[str, Any]], header: dict[str, Any]) -> str:
    """Rows = methods, columns as in the papers' closed-loop tables, each `mean ± 95 % CI`."""
    lines = [f"# Closed-loop evaluation: {header['scenario']}", "",
             f"{header['episodes']} scenes ({header['scenes']}); reactive highway-env traffic; "
             f"± is the 95 % Student-t CI over {header['ci_over']}. Metric definitions: docs/METRICS.md.", "",
             "| Method | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |",
             "|---|" + "---|" * len(TABLE_COLUMNS)]
    for name, m in methods.items():
        agg = m["aggregate"]
        runs = f" ({len(m['runs'])} runs)" if len(m["runs"]) > 1 else ""
        lines.append(f"| {name}{runs} | " + " | ".join(fmt(agg[k], s) for k, _, s in TABLE_COLUMNS) + " |")
    lines += ["", "## Comfort (nuPlan bounds)", "",
              "| Method | Comfort pass % | " + " | ".join(f"max \\|{k}\\|" for k in NUPLAN_COMFORT) + " |",
              "|---|---|" + "---|" * len(NUPLAN_COMFORT)]
    for name, m in methods.items():
        agg = m["aggregate"]
        lines.append(f"| {name} | {fmt(agg['comfort_pass'], 100)} | "
                     + " | ".join(fmt(agg[f"comfort_max_{k}"]) for k in NUPLAN_COMFORT) + " |")
    multi = {n: m for n, m in methods.items() if len(m["runs"]) > 1}
    if multi:
        lines += ["", "## Per training run (± over episodes)", "",
                  "| Method | Checkpoint | " + " | ".join(c[1] for c in TABLE_COLUMNS) + " |",
                  "|---|---|" + "---|" * len(TABLE_COLUMNS)]
        for name, m in multi.items():
            for run in m["runs"]:
                lines.append(f"| {name} | {run['checkpoint']} | "
                             + " | ".join(fmt(run["aggregate"][k], s) for k, _, s in TABLE_COLUMNS) + " |")
    lines += ["", "## Timing", "", "| Run | Steps | Eval steps/s | Env step ms | Latency ms (mean / p95) |",
              "|---|---|---|---|---|"]
    for name, m in methods.items():
        for run in m["runs"]:
            t = run["timing"]
            lines.append(f"| {name} {run['checkpoint'] or ''} | {t['steps']} | {t['eval_steps_per_s']:.1f} | "
                         f"{t['env_step_ms']:.2f} | {t['latency_ms']:.2f} / {t['latency_p95_ms']:.2f} |")
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(path: Path, runs: dict[str, list[EpisodeLog]], references: dict[tuple, np.ndarray],
                      max_scenes: int = 3) -> None:
    """Lanes, route and goal of the first scenes, with each method's path and the expert's."""
    plt = _pyplot()
    first = next(iter(runs.values()))[:max_scenes]
    fig, axes = plt.subplots(1, len(first), figsize=(5 * len(first), 5), squeeze=False)
    for ax, log in zip(axes[0], first):
        for lane in log.lanes:
            ax.plot(lane[:, 0], lane[:, 1], color="0.75", lw=0.8)
        ax.plot(log.route[:, 0], log.route[:, 1], color="tab:blue", lw=4, alpha=0.2, label="route")
        ax.plot(*log.goal, "rx", ms=10, label="goal")
        ref = references.get(log.scene.key)
        if ref is not None:
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.5, label="expert")
        for k, (method, logs) in enumerate(runs.items()):
            match = next((m for m in logs if m.scene.key == log.scene.key), None)
            if match is not None:
                ax.plot(match.xy[:, 0], match.xy[:, 1], color=f"C{k}", lw=1.5, label=f"{method} ({match.outcome})")
        paths = [m.xy for logs in runs.values() for m in logs if m.scene.key == log.scene.key]
        pts = np.vstack([log.goal[None], *paths] + ([ref] if ref is not None else []))
        lo, hi = pts.min(0) - 25.0, pts.max(0) + 25.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_title(f"{log.scene.scenario}, seed {log.scene.seed}")
        ax.set_aspect("equal")
        ax.invert_yaxis()  # highway-env's y points down on screen
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m, down)")
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_metric_bars(path: Path, methods: dict[str, dict[str, Any]]) -> None:
    """One panel per table column: a bar per method with its 95 % CI."""
    plt = _pyplot()
    names = list(methods)
    fig, axes = plt.subplots(1, len(TABLE_COLUMNS), figsize=(2.6 * len(TABLE_COLUMNS), 3.2))
    for ax, (key, title, scale) in zip(axes, TABLE_COLUMNS):
        means = [methods[n]["aggregate"][key]["mean"] * scale for n in names]
        cis = [methods[n]["aggregate"][key]["ci95"] * scale for n in names]
        ax.bar(range(len(names)), np.nan_to_num(means), yerr=[c if math.isfinite(c) else 0 for c in cis],
               color=[f"C{i}" for i in range(len(names))], capsize=4)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
