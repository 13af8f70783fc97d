"""Collection throughput, all measured in one run on the same scenario and seeds.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/collect.py --env highway --episodes 8 --duration 20

N = --episodes. Rows:
- raw: the scenario's highway-env env stepping the expert's recorded actions (nothing else);
- scene records: the collection env (`DrivingEnv(deferred=True)`) stepping the same actions: it adds the
  per-frame scene records, from which the writer process later builds the context features;
- expert: the collection env driven by the expert, nothing written: the simulating loop of a collection;
- expert, features in the loop: the same with the context features built in the loop (`DrivingEnv` as
  evaluation uses it), for comparison;
- collect: `ilkit collect` of N and of 2N episodes without images, N with images, and N without images on
  2 workers (LeRobot writing, atomic per-episode commits and the final compaction; wall clock, start-up
  included);
- collect, steady state: the extra frames over the extra seconds of the 2N-episode collection against the
  N-episode one, so the fixed costs (writer start-up, the last commit) cancel;
- collect, steady state, committed: within the 2N-episode collection, the time from the 4th to the last
  commit, without start-up and the final compaction (every committed episode is already a readable part of
  the dataset). The collector registers episode k's commit when it hands over a later episode, so this
  window holds the simulation of episodes 6 to 2N and the last commit; the row counts those episodes' frames.

Every row runs twice, the two runs interleaved, and keeps the faster (this machine is shared and noisy).
The in-process stages time each of the 2N episodes; a row's raw reference is the raw stage on the same
episodes, so each ratio compares the same seeds.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="highway")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    if args.episodes < 4:
        ap.error("--episodes must be at least 4 (the committed window starts at the 4th commit)")

    import datasets

    datasets.disable_progress_bars()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.collectors.collect import CollectRequest, collect
    from ilkit.collectors.highway.collector import run_episode
    from ilkit.collectors.highway.ego import to_normalized
    from ilkit.collectors.highway.env import DrivingEnv
    from ilkit.collectors.highway.expert import Expert
    from ilkit.datasets.writer import read_episode_log

    tmp = Path(tempfile.mkdtemp(prefix="ilkit-bench-"))
    os.environ["HF_DATASETS_CACHE"] = str(tmp / "cache")
    cfg = {"duration": args.duration}
    n = args.episodes
    collects = {"collect, no images": dict(images=False), "collect, no images, twice the episodes":
                dict(images=False, episodes=2 * n), "collect, images": dict(images=True),
                "collect, no images, 2 workers": dict(images=False, workers=2)}
    best: dict[str, tuple[float, list[float]]] = {}  # collect row -> (seconds, commit times) of its faster run

    def run_collect(name: str, episodes: int = n, **kw) -> Path:
        root = tmp / f"{name.replace(' ', '_').replace(',', '')}-{len(best)}-{time.monotonic_ns()}"
        t0 = time.perf_counter()
        report = collect(CollectRequest([args.env], episodes, root, f"local/{root.name}", config=cfg, **kw))
        t = time.perf_counter() - t0
        if name not in best or t < best[name][0]:
            best[name] = (t, report.commits)
        return root

    root = run_collect("collect, no images, twice the episodes", **collects["collect, no images, twice the episodes"])
    log = read_episode_log(root)
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    actions = np.asarray(ds.hf_dataset.with_format("numpy")["action"])
    episode_of = np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"])
    per_episode = [actions[episode_of == i] for i in range(len(log))]
    lengths = np.array([len(a) for a in per_episode])

    env = DrivingEnv(args.env, images=False, config=cfg, deferred=True)
    eager_env = DrivingEnv(args.env, images=False, config=cfg)

    def each(step_episode) -> list[float]:
        times = []
        for e, acts in zip(log, per_episode):
            t0 = time.perf_counter()
            step_episode(e["seed"], acts)
            times.append(time.perf_counter() - t0)
        return times

    def raw(seed: int, acts) -> None:
        env.sim.reset(seed=seed)
        for a in acts:
            env.sim.step(to_normalized(a))

    def records(seed: int, acts) -> None:
        env.reset(seed=seed)
        for a in acts:
            env.step(a)

    ex = Expert()
    stages = {"raw highway-env": raw, "+ scene records": records,
              "+ expert": lambda seed, _: run_episode(env, ex, seed),
              "+ expert, features in the loop": lambda seed, _: run_episode(eager_env, ex, seed)}
    passes: dict[str, list[np.ndarray]] = {name: [] for name in stages}
    for k in range(2):
        for name, fn in stages.items():
            passes[name].append(np.array(each(fn)))
        for name, kw in collects.items():
            if not (k == 0 and name == "collect, no images, twice the episodes"):
                run_collect(name, **kw)

    def stage_seconds(name: str, episodes: slice) -> float:
        return min(float(p[episodes].sum()) for p in passes[name])

    def frames(episodes: slice) -> int:
        return int(lengths[episodes].sum())

    def raw_fps(episodes: slice) -> float:
        return frames(episodes) / stage_seconds("raw highway-env", episodes)

    every, first, rest = slice(0, 2 * n), slice(0, n), slice(n, 2 * n)
    rows = [(name, stage_seconds(name, every), frames(every), raw_fps(every)) for name in stages]
    rows.append(("collect, no images", best["collect, no images"][0], frames(first), raw_fps(first)))
    rows.append(("collect, no images, twice the episodes", best["collect, no images, twice the episodes"][0],
                 frames(every), raw_fps(every)))
    rows.append(("collect, no images, steady state", best["collect, no images, twice the episodes"][0]
                 - best["collect, no images"][0], frames(rest), raw_fps(rest)))
    commits = best["collect, no images, twice the episodes"][1]
    window = slice(5, 2 * n)
    rows.append(("collect, no images, steady state, committed", commits[-1] - commits[3], frames(window), raw_fps(window)))
    for name in ("collect, images", "collect, no images, 2 workers"):
        rows.append((name, best[name][0], frames(first), raw_fps(first)))

    print(f"\n{args.env}: {n} and {2 * n} episodes of <= {args.duration:.0f} s, {os.cpu_count()} cores\n")
    print("| stage | frames | seconds | frames/s | × raw (same episodes) |")
    print("|---|---|---|---|---|")
    for name, t, f, ref in rows:
        print(f"| {name} | {f} | {t:.1f} | {f / t:.1f} | {f / t / ref:.2f} |")
    two = best["collect, no images"][0] / best["collect, no images, 2 workers"][0]
    print(f"\n2-worker speed-up over 1 worker (no images, {n} episodes): {two:.2f}×")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
