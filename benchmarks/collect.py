"""Collection throughput, all measured in one run on the same scenario and seeds.

    .venv/bin/python benchmarks/collect.py --env highway --episodes 6 --duration 15

Rows:
- raw: the scenario's highway-env env stepping the expert's recorded actions (nothing else);
- scene records: the collection env (`DrivingEnv(deferred=True)`) stepping the same actions: it adds the
  per-frame scene records, from which the writer process later builds the context features;
- expert: the collection env driven by the expert, nothing written: the simulating loop of a collection;
- expert, features in the loop: the same with the context features built in the loop (`DrivingEnv` as
  evaluation uses it), for comparison;
- collect: `ilkit collect` without images, with images, and without images on 2 workers (adds LeRobot
  writing, atomic per-episode commits and the final compaction; wall clock, start-up included);
- collect, steady state: the extra frames over the extra seconds of a collection of twice as many
  episodes, so the fixed costs (writer start-up, the last commit) cancel; the final compaction into
  LeRobot's large files grows with the episodes and stays in;
- collect, steady state, committed: within the longer collection, the time from the 4th to the last commit,
  without start-up and the final compaction (every committed episode is already a readable part of the
  dataset). The collector registers episode k's commit when it hands over episode k+1, so this window holds
  the simulation of episodes 6 to the last and the last commit; the row counts those episodes' frames.
The in-process stages run twice, interleaved, and keep the faster run (this machine is shared and noisy).
Prints a markdown table; ratios are relative to the raw row of the same run.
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


def _timed(fn) -> tuple[float, int]:
    t0 = time.perf_counter()
    frames = fn()
    return time.perf_counter() - t0, frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="highway")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--duration", type=float, default=15.0)
    args = ap.parse_args()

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
    rows: list[tuple[str, float, int]] = []
    committed: dict[str, tuple[list[float], list[int]]] = {}

    def run_collect(name: str, episodes: int = args.episodes, **kw) -> Path:
        root = tmp / name.replace(" ", "_").replace(",", "")
        t0 = time.perf_counter()
        report = collect(CollectRequest([args.env], episodes, root, f"local/{root.name}", config=cfg, **kw))
        rows.append((name, time.perf_counter() - t0, sum(e["length"] for e in read_episode_log(root))))
        committed[name] = (report.commits, [e["length"] for e in read_episode_log(root)])
        return root

    root = run_collect("collect, no images", images=False)
    log = read_episode_log(root)
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    actions = np.asarray(ds.hf_dataset.with_format("numpy")["action"])
    episode_of = np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"])
    per_episode = [actions[episode_of == i] for i in range(len(log))]

    env = DrivingEnv(args.env, images=False, config=cfg, deferred=True)
    eager_env = DrivingEnv(args.env, images=False, config=cfg)

    def raw() -> int:
        n = 0
        for e, acts in zip(log, per_episode):
            env.sim.reset(seed=e["seed"])
            for a in acts:
                env.sim.step(to_normalized(a))
                n += 1
        return n

    def records() -> int:
        n = 0
        for e, acts in zip(log, per_episode):
            env.reset(seed=e["seed"])
            for a in acts:
                env.step(a)
                n += 1
        return n

    def expert(on=env) -> int:
        ex = Expert()
        return sum(len(run_episode(on, ex, e["seed"]).frames) for e in log)

    stages = (("raw highway-env", raw), ("+ scene records", records), ("+ expert", expert),
              ("+ expert, features in the loop", lambda: expert(eager_env)))
    best: dict[str, tuple[float, int]] = {}
    for _ in range(2):
        for name, fn in stages:
            t, n = _timed(fn)
            best[name] = min(best.get(name, (t, n)), (t, n))
    rows[:0] = [(name, *best[name]) for name, _ in stages]
    run_collect("collect, no images, twice the episodes", images=False, episodes=2 * args.episodes)
    (_, t1, n1), (b, t2, n2) = (r for r in rows if r[0].startswith("collect, no images") and "workers" not in r[0])
    rows.append(("collect, no images, steady state", t2 - t1, n2 - n1))
    commits, lengths = committed[b]
    rows.append(("collect, no images, steady state, committed", commits[-1] - commits[3], sum(lengths[5:])))
    run_collect("collect, images", images=True)
    run_collect("collect, no images, 2 workers", images=False, workers=2)

    raw_fps = rows[0][2] / rows[0][1]
    print(f"\n{args.env}: {args.episodes} episodes of <= {args.duration:.0f} s, {os.cpu_count()} cores\n")
    print("| stage | frames | seconds | frames/s | × raw |")
    print("|---|---|---|---|---|")
    for name, t, n in rows:
        print(f"| {name} | {n} | {t:.1f} | {n / t:.1f} | {n / t / raw_fps:.2f} |")
    fps = {name: n / t for name, t, n in rows}
    print(f"\ncollection over the expert driving the same env, nothing written (steady state): "
          f"{fps['collect, no images, steady state'] / fps['+ expert']:.2f}×")
    two = fps["collect, no images, 2 workers"] / fps["collect, no images"]
    print(f"2-worker speed-up over 1 worker (no images): {two:.2f}×")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
