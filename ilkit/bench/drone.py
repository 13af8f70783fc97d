"""`ilkit bench drone`: the safe drone IL paper's Table 1 (../shared/specs/safe_drone_il.md, Sec. 7).

Protocol, fixed before any run:
1. expert data: `expert_episodes` CHOMP-teacher episodes on seeds 0, 1, ... (`ilkit collect`);
2. static methods on that data: Vanilla BC, BC + CVaR, BC + CVaR + CBF (`safe_drone_il`, `variant`),
   `steps` training steps each, the same seed;
3. DAgger: the full loss, `iterations` x `episodes_per_iteration` student episodes labelled by the teacher,
   warm-started retraining of `steps` steps each (`ilkit.policies.dagger`); its iteration 0 is step 2's
   BC + CVaR + CBF run (same data, variant, seed and steps), so that run is shared;
4. evaluation: every method, and the teacher, on the same held-out seeds 100000 + i, i < `eval_episodes`
   (never used for data). Table 1 uses the first 15 as the paper; the full set gives 95 % intervals;
5. timing: the teacher's compute per step against the student's inference per step (one CPU thread).

Re-running with the same output reuses finished datasets, training runs and evaluations.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

EVAL_SEED = 100_000
PAPER_EPISODES = 15
METHODS = ("Teacher (CHOMP)", "Vanilla BC", "BC + CVaR", "BC + CVaR + CBF", "Ours (BC + CVaR + CBF + DAgger)")
PAPER = {  # Table 1: success, jerk (m/s^3), min clearance (m)
    "Teacher (CHOMP)": (1.0, 42.4, 0.06), "Vanilla BC": (0.133, 4.3, 0.55), "BC + CVaR": (0.067, 4.8, 0.69),
    "BC + CVaR + CBF": (0.067, 7.8, 0.34), "Ours (BC + CVaR + CBF + DAgger)": (0.80, 30.2, 0.07),
}
VARIANT_OF = {"Vanilla BC": "bc", "BC + CVaR": "bc_cvar"}


@dataclass(frozen=True)
class DroneBenchSize:
    expert_episodes: int
    steps: int
    iterations: int
    episodes_per_iteration: int
    eval_episodes: int
    batch_size: int = 256


SIZES = {
    "small": DroneBenchSize(expert_episodes=50, steps=2000, iterations=4, episodes_per_iteration=10, eval_episodes=50),
    "full": DroneBenchSize(expert_episodes=50, steps=6000, iterations=8, episodes_per_iteration=20, eval_episodes=100),
    "tiny": DroneBenchSize(expert_episodes=2, steps=20, iterations=1, episodes_per_iteration=1, eval_episodes=2,
                           batch_size=32),
}


@dataclass
class DroneBenchRequest:
    output: Path
    size: str = "small"
    workers: int = 2
    seed: int = 0
    config: dict[str, Any] | None = None  # scenario overrides (tests shorten episodes)
    policy: dict[str, Any] | None = None  # policy config overrides for every student (e.g. lambda2)


def _threads_one() -> None:
    import torch

    torch.set_num_threads(1)


def _train_static(args: tuple) -> str:
    variant, root, run, size, seed, policy = args
    _threads_one()
    from ilkit.policies.dagger import _finished
    from ilkit.policies.train import train

    done = _finished(Path(run))
    if done is not None:
        return str(done)
    shutil.rmtree(run, ignore_errors=True)
    return str(train("safe_drone_il", Path(root), f"local/{Path(root).name}", size.steps, Path(run), seed=seed,
                     batch_size=size.batch_size, policy_overrides={**policy, "variant": variant}))


def _dagger(req: DroneBenchRequest, size: DroneBenchSize, expert: Path) -> list[Path]:
    from ilkit.policies.dagger import DaggerRequest, dagger

    out = req.output / "dagger"
    if not (out / "dataset").exists():
        out.mkdir(parents=True, exist_ok=True)
        shutil.copytree(expert, out / "dataset")
    return dagger(DaggerRequest(["drone-construction"], "safe_drone_il", out, size.iterations, size.expert_episodes,
                                size.episodes_per_iteration, size.steps, req.seed, size.batch_size, req.workers,
                                config=dict(req.config or {}),
                                policy_overrides={**(req.policy or {}), "variant": "bc_cvar_cbf"}))


def _evaluate_chunk(args: tuple) -> list[dict[str, Any]]:
    method, checkpoint, seeds, config = args
    _threads_one()
    from ilkit.collectors.pybullet.env import DroneConstructionEnv
    from ilkit.eval.drone_rollout import ExpertActor, PolicyActor, run_drone_episode
    from ilkit.eval.policies import load_policy

    actor = ExpertActor() if checkpoint is None else PolicyActor(load_policy(Path(checkpoint)), method)
    env = DroneConstructionEnv(config=config)
    out = []
    for seed in seeds:
        ep = run_drone_episode(env, actor, seed)
        out.append({"seed": seed, "outcome": ep.outcome, "jerk": ep.jerk(env.dt), "min_clearance": ep.min_clearance,
                    "latency_s": ep.latency_s.tolist(), "positions": ep.positions.tolist()})
    env.close()
    return out


def _evaluate(req: DroneBenchRequest, size: DroneBenchSize, checkpoints: dict[str, Path | None]) -> dict[str, list]:
    cache = req.output / "eval.json"
    results = json.loads(cache.read_text()) if cache.exists() else {}
    seeds = [EVAL_SEED + i for i in range(size.eval_episodes)]
    todo = [m for m in checkpoints if len(results.get(m, [])) != len(seeds)]
    chunks = max(1, req.workers)
    jobs = [(m, None if checkpoints[m] is None else str(checkpoints[m]), seeds[k::chunks], req.config)
            for m in todo for k in range(chunks) if seeds[k::chunks]]
    with mp.get_context("spawn").Pool(max(1, req.workers), maxtasksperchild=1) as pool:
        for (method, *_), episodes in zip(jobs, pool.imap(_evaluate_chunk, jobs)):
            results.setdefault(method, [])
            results[method] = [e for e in results[method] if e["seed"] not in {x["seed"] for x in episodes}] + episodes
    for m in results:
        results[m].sort(key=lambda e: e["seed"])
    cache.write_text(json.dumps(results))
    return results


def _summaries(results: dict[str, list], dt: float, first: int | None) -> dict[str, dict[str, Any]]:
    import numpy as np

    from ilkit.eval.drone_rollout import DroneEpisode, summarise

    out = {}
    for m, eps in results.items():
        eps = eps[:first] if first else eps
        out[m] = summarise([DroneEpisode(e["seed"], m, np.asarray(e["positions"]), e["outcome"], e["min_clearance"],
                                         np.asarray(e["latency_s"])) for e in eps], dt)
    return out


def _tables(paper15: dict, full: dict, n: int) -> str:
    lines = [f"## Table 1 ({PAPER_EPISODES} held-out seeds, as the paper)", "",
             "| Method | Success | Jerk (m/s³) | Min clearance (m) | paper: Success | Jerk | Min clearance |",
             "|---|---|---|---|---|---|---|"]
    for m in METHODS:
        s, p = paper15[m], PAPER[m]
        lines.append(f"| {m} | {s['success']:.1%} | {s['jerk']:.1f} | {s['min_clearance']:.2f} | "
                     f"{p[0]:.1%} | {p[1]} | {p[2]} |")
    lines += ["", f"## All {n} held-out seeds, with 95 % intervals", "",
              "| Method | Success [95 % CI] | Collision | Timeout | Jerk (m/s³) [95 % CI] | Min clearance (m) [95 % CI] |",
              "|---|---|---|---|---|---|"]
    for m in METHODS:
        s = full[m]
        lines.append(f"| {m} | {s['success']:.1%} [{s['success_ci95'][0]:.1%}, {s['success_ci95'][1]:.1%}] | "
                     f"{s['collision']:.1%} | {s['timeout']:.1%} | {s['jerk']:.1f} [{s['jerk_ci95'][0]:.1f}, "
                     f"{s['jerk_ci95'][1]:.1f}] | {s['min_clearance']:.3f} [{s['min_clearance_ci95'][0]:.3f}, "
                     f"{s['min_clearance_ci95'][1]:.3f}] |")
    lines += ["", "## Compute per control step (closed loop, one CPU thread; 60 Hz needs < 16.7 ms)", "",
              "| Method | median (ms) | p95 (ms) | max rate at the median (Hz) |", "|---|---|---|---|"]
    for m in METHODS:
        s = full[m]
        lines.append(f"| {m} | {s['latency_median_ms']:.3f} | {s['latency_p95_ms']:.3f} | "
                     f"{1e3 / max(s['latency_median_ms'], 1e-9):,.0f} |")
    lines.append("\nThe teacher's time is its optimiser; a student's is LeRobot's pre-processor, the MLP and the "
                 "post-processor. Sensing (the LiDAR ray batch, ~1.5 ms) is common to both and not included.")
    return "\n".join(lines) + "\n"


def _clearance_plot(results: dict[str, list], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    data = [[e["min_clearance"] for e in results[m]] for m in METHODS]
    ax.boxplot(data, showfliers=True)
    for i, d in enumerate(data, 1):
        ax.scatter([i + (j % 7 - 3) * 0.03 for j in range(len(d))], d, s=8, alpha=0.5)
    ax.set_xticks(range(1, len(METHODS) + 1), [m.replace(" (", "\n(") for m in METHODS], fontsize=7)
    ax.set_ylabel("per-episode min clearance (m)")
    ax.set_title(f"Min clearance over {len(data[0])} held-out seeds (a collision reads <= 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_drone_bench(req: DroneBenchRequest) -> dict[str, Any]:
    from ilkit.collectors.collect import CollectRequest, collect
    from ilkit.collectors.pybullet.env import DroneConstructionEnv

    if req.size not in SIZES:
        raise ValueError(f"unknown --size {req.size!r}; choose from: {', '.join(SIZES)}")
    size = SIZES[req.size]
    req.output.mkdir(parents=True, exist_ok=True)
    expert = req.output / "expert"
    collect(CollectRequest(["drone-construction"], size.expert_episodes, expert, "local/expert", req.workers,
                               images=False, resume=expert.exists(), seed=req.seed, config=dict(req.config or {}),
                           episode_meta={"dagger_iteration": 0}))
    runs = req.output / "runs"
    jobs = [(VARIANT_OF[m], str(expert), str(runs / VARIANT_OF[m]), size, req.seed, dict(req.policy or {}))
            for m in VARIANT_OF]
    with mp.get_context("spawn").Pool(max(1, min(req.workers, len(jobs))), maxtasksperchild=1) as pool:
        static = dict(zip(VARIANT_OF, map(Path, pool.map(_train_static, jobs))))
    dagger_ckpts = _dagger(req, size, expert)
    checkpoints = {"Teacher (CHOMP)": None, **static, "BC + CVaR + CBF": dagger_ckpts[0],
                   "Ours (BC + CVaR + CBF + DAgger)": dagger_ckpts[-1]}
    results = _evaluate(req, size, checkpoints)
    dt = DroneConstructionEnv(config=req.config).dt
    paper15 = _summaries(results, dt, PAPER_EPISODES)
    full = _summaries(results, dt, None)
    (req.output / "drone_tables.md").write_text(_tables(paper15, full, size.eval_episodes))
    summary = {"size": asdict(size), "policy_overrides": req.policy or {}, "checkpoints": {m: str(c) for m, c in checkpoints.items()},
               "table1_first15": paper15, "all_seeds": full, "paper": PAPER}
    (req.output / "drone_results.json").write_text(json.dumps(summary, indent=2))
    _clearance_plot(results, req.output / "min_clearance.png")
    return summary
