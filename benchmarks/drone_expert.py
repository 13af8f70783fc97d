"""The drone teacher's quality on seeded episodes: success, collisions, jerk (60 Hz), min clearance and its
compute per step. Usage: python benchmarks/drone_expert.py [FIRST_SEED] [N] [WORKERS] (default 0 100 2).

Seeds 0..N-1 are the seeds `ilkit collect --env drone-construction` uses for its first N episodes."""

from __future__ import annotations

import multiprocessing as mp
import sys

import numpy as np


def _run(seeds: list[int]) -> list[tuple]:
    from ilkit.collectors.pybullet.env import DroneConstructionEnv
    from ilkit.eval.drone_rollout import ExpertActor, run_drone_episode

    env, actor = DroneConstructionEnv(), ExpertActor()
    out = []
    for seed in seeds:
        ep = run_drone_episode(env, actor, seed)
        out.append((seed, ep.outcome, ep.jerk(env.dt), ep.min_clearance, ep.latency_s))
    return out


def main(first: int = 0, n: int = 100, workers: int = 2) -> None:
    from ilkit.eval.drone_rollout import mean_ci, wilson

    seeds = list(range(first, first + n))
    with mp.get_context("spawn").Pool(workers) as pool:
        rows = [r for chunk in pool.map(_run, [seeds[k::workers] for k in range(workers)]) for r in chunk]
    rows.sort()
    outcomes = [r[1] for r in rows]
    succ = outcomes.count("success")
    jerk, clear = np.array([r[2] for r in rows]), np.array([r[3] for r in rows])
    lat = np.concatenate([r[4] for r in rows]) * 1e3
    lo, hi = wilson(succ, n)
    print(f"seeds {first}..{first + n - 1}: success {succ}/{n} = {succ / n:.1%} [95% CI {lo:.1%}, {hi:.1%}], "
          f"collisions {outcomes.count('collision')}, timeouts {outcomes.count('timeout')}")
    print(f"jerk (60 Hz) mean {jerk.mean():.1f} m/s^3 {mean_ci(jerk)}; min clearance mean {clear.mean():.3f} m "
          f"(worst {clear.min():.3f}) {mean_ci(clear)}")
    print(f"teacher compute per step: median {np.median(lat):.2f} ms, p95 {np.percentile(lat, 95):.2f} ms, "
          f"max {lat.max():.1f} ms")
    print("failures:", [(r[0], r[1]) for r in rows if r[1] != "success"])


if __name__ == "__main__":
    main(*map(int, sys.argv[1:]))
