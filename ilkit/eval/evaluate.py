"""`ilkit eval`: closed-loop evaluation of checkpoints, writing metrics.json, results.md, plots, an .rrd and an .mcap.

Checkpoints given with the same label (the policy type unless `LABEL=PATH` is used) are training runs of one
method: its row is the mean ± CI over runs of their per-run episode means; a method with one run reports the
CI over episodes. The L2 reference of a scene is the expert's path: read from the dataset with `--dataset`,
else the expert re-simulated on the same scene.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ilkit.eval import metrics as M
from ilkit.eval.policies import (EvalPolicy, check_features, env_features, expert_policy, load_policy,
                                 resolve_checkpoint)
from ilkit.eval.rollout import EpisodeLog, Scene, dataset_scenes, run_scenes, seed_scenes

EXPERT_LABEL = "expert"


@dataclass
class EvalRequest:
    scenario: str | None
    output: Path
    policy_paths: list[str] = field(default_factory=list)  # PATH or LABEL=PATH
    episodes: int | None = 10
    seed: int = 0
    dataset: tuple[Path, str] | None = None  # (root, repo_id)
    expert_row: bool = False
    device: str = "cpu"
    config: dict[str, Any] | None = None  # highway-env overrides (seed scenes only)
    policies: list[tuple[str, EvalPolicy]] = field(default_factory=list)  # programmatic (label, policy)
    plot_scenes: int = 3
    comfort_smoothing: int = 0


def parse_policy_arg(text: str) -> tuple[str | None, Path]:
    label, sep, path = text.partition("=")
    if sep and label and not Path(text).exists():
        return label, Path(path)
    return None, Path(text)


def _label_of(path: Path) -> str:
    ckpt = resolve_checkpoint(path)
    try:
        return str(json.loads((ckpt / "config.json").read_text()).get("type") or ckpt.name)
    except (json.JSONDecodeError, OSError):
        return ckpt.name


def load_policies(request: EvalRequest) -> dict[str, list[EvalPolicy]]:
    """Method label -> its runs, loaded and checked against the environment's features."""
    groups: dict[str, list[EvalPolicy]] = {}
    for label, policy in request.policies:
        groups.setdefault(label, []).append(policy)
    for text in request.policy_paths:
        label, path = parse_policy_arg(text)
        label = label or _label_of(path)
        policy = load_policy(path, request.device, name=label)
        check_features(policy, env_features(images=True), "environment")
        groups.setdefault(label, []).append(policy)
    return groups


def _scenes(request: EvalRequest) -> list[Scene]:
    if request.dataset is not None:
        return dataset_scenes(*request.dataset, episodes=request.episodes, scenario=request.scenario)
    return seed_scenes(request.scenario, request.episodes or 10, request.seed, request.config)


def _episode_metrics(log: EpisodeLog, reference: np.ndarray | None, smooth: int) -> dict[str, Any]:
    m = M.episode_metrics(log.xy, log.states[:, 2], collision=log.collision, offroad=log.offroad,
                          success=log.success, route_dist=log.route_dist, goal_reached=log.goal_reached,
                          latency_s=log.latency_s, reference_xy=reference, smooth=smooth)
    return {"scenario": log.scene.scenario, "seed": log.scene.seed, "dataset_episode": log.scene.episode_index,
            "outcome": log.outcome, **m}


def _run_record(checkpoint: str | None, logs: list[EpisodeLog], refs: dict, wall: float, smooth: int) -> dict:
    episodes = [_episode_metrics(log, refs.get(log.scene.key), smooth) for log in logs]
    lat = np.concatenate([log.latency_s for log in logs])
    steps = int(len(lat))
    mean, p95 = M.latency_stats(lat)
    timing = {"steps": steps, "wall_s": wall, "eval_steps_per_s": steps / wall if wall > 0 else float("nan"),
              "env_step_ms": float(np.mean(np.concatenate([log.env_step_s for log in logs])) * 1e3),
              "latency_ms": mean, "latency_p95_ms": p95}
    return {"checkpoint": checkpoint, "episodes": episodes, "aggregate": M.aggregate(episodes), "timing": timing}


def _timed(policy: EvalPolicy, scenes: list[Scene]) -> tuple[list[EpisodeLog], float]:
    t0 = time.perf_counter()
    logs = run_scenes(policy, scenes)
    return logs, time.perf_counter() - t0


def run_eval(request: EvalRequest) -> dict[str, Any]:
    """Evaluate every method on the same scenes and write all outputs to `request.output`."""
    import torch  # noqa: F401  (imported before timing so the first step's latency excludes it)

    groups = load_policies(request)
    if not groups and not request.expert_row:
        raise ValueError("nothing to evaluate: give --policy-path CKPT and/or --expert-row")
    scenes = _scenes(request)
    out = Path(request.output)
    out.mkdir(parents=True, exist_ok=True)

    expert_logs, expert_wall = None, 0.0
    if request.dataset is not None:
        refs = {s.key: s.reference_xy for s in scenes}
    else:
        expert_logs, expert_wall = _timed(expert_policy(), scenes)
        refs = {log.scene.key: log.xy for log in expert_logs}
    if request.expert_row and expert_logs is None:
        expert_logs, expert_wall = _timed(expert_policy(), scenes)

    methods: dict[str, dict[str, Any]] = {}
    rollouts: dict[str, list[EpisodeLog]] = {}
    if request.expert_row:
        methods[EXPERT_LABEL] = {"runs": [_run_record(None, expert_logs, refs, expert_wall, request.comfort_smoothing)]}
        rollouts[EXPERT_LABEL] = expert_logs
    for label, runs in groups.items():
        records = []
        for k, policy in enumerate(runs):
            logs, wall = _timed(policy, scenes)
            name = str(policy.path) if policy.path else None
            records.append(_run_record(name, logs, refs, wall, request.comfort_smoothing))
            rollouts[label if len(runs) == 1 else f"{label}/run{k}"] = logs
        methods[label] = {"runs": records}
    for m in methods.values():
        runs = m["runs"]
        m["aggregate"] = runs[0]["aggregate"] if len(runs) == 1 else M.aggregate_runs([r["aggregate"] for r in runs])
        m["ci_over"] = "episodes" if len(runs) == 1 else "training runs"

    ci_over = sorted({m["ci_over"] for m in methods.values()})
    header = {"scenario": ", ".join(sorted({s.scenario for s in scenes})), "episodes": len(scenes),
              "scenes": (f"dataset {request.dataset[0].name}, episodes "
                         f"{', '.join(str(s.episode_index) for s in scenes)}" if request.dataset is not None
                         else f"seeds {scenes[0].seed}..{scenes[-1].seed}"),
              "ci_over": " / ".join(ci_over)}
    result = {"header": header, "definitions": "docs/METRICS.md",
              "scenes": [{"scenario": s.scenario, "seed": s.seed, "dataset_episode": s.episode_index} for s in scenes],
              "reference": "dataset" if request.dataset is not None else "expert re-simulated",
              "comfort_smoothing": request.comfort_smoothing, "methods": methods}
    (out / "metrics.json").write_text(json.dumps(_finite(result), indent=1, default=_json_default, allow_nan=False))

    from ilkit.eval.report import plot_metric_bars, plot_trajectories, results_markdown
    from ilkit.collectors.highway.scenarios import FPS
    from ilkit.eval.rollout_mcap import save_rollouts_mcap
    from ilkit.eval.rollout_viz import save_rollouts

    (out / "results.md").write_text(results_markdown(methods, header))
    plot_trajectories(out / "trajectories.png", rollouts, refs, request.plot_scenes)
    plot_metric_bars(out / "metrics.png", methods)
    save_rollouts(out / "rollouts.rrd", rollouts, refs)
    save_rollouts_mcap(out / "rollouts.mcap", rollouts, refs, FPS)
    return result


def _finite(obj: Any) -> Any:
    """NaN/inf (undefined CIs, missing references) become null, so metrics.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(type(obj).__name__)
