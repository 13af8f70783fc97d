"""Collection throughput against raw stepping of the same episodes, measured in one run.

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

This machine is shared, and its speed drifts by tens of percent within minutes, so every ratio compares
things measured close together: the in-process stages run episode by episode, interleaved; each collection
runs between two raw passes over the same 2N episodes, and its reference is their mean on its episodes. The
collections run `--repeats` times (default 2) and each repetition is reported.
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
    ap.add_argument("--repeats", type=int, default=2)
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

    def run_collect(name: str, episodes: int = n, **kw) -> tuple[float, list[float], Path]:
        root = tmp / f"{name.replace(' ', '_').replace(',', '')}-{time.monotonic_ns()}"
        t0 = time.perf_counter()
        report = collect(CollectRequest([args.env], episodes, root, f"local/{root.name}", config=cfg, **kw))
        return time.perf_counter() - t0, report.commits, root

    *_, root = run_collect("collect, no images, twice the episodes", **collects["collect, no images, twice the episodes"])
    log = read_episode_log(root)
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    actions = np.asarray(ds.hf_dataset.with_format("numpy")["action"])
    episode_of = np.asarray(ds.hf_dataset.with_format("numpy")["episode_index"])
    per_episode = [actions[episode_of == i] for i in range(len(log))]
    lengths = np.array([len(a) for a in per_episode])

    env = DrivingEnv(args.env, images=False, config=cfg, deferred=True)
    eager_env = DrivingEnv(args.env, images=False, config=cfg)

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

    def timed(fn, e, acts) -> float:
        t0 = time.perf_counter()
        fn(e["seed"], acts)
        return time.perf_counter() - t0

    stage_s = {name: 0.0 for name in stages}
    for e, acts in zip(log, per_episode):  # episode by episode, so drift hits every stage alike
        for name, fn in stages.items():
            stage_s[name] += timed(fn, e, acts)

    def raw_pass() -> np.ndarray:
        return np.array([timed(raw, e, acts) for e, acts in zip(log, per_episode)])

    every, first, rest, window = slice(0, 2 * n), slice(0, n), slice(n, 2 * n), slice(5, 2 * n)

    def frames(episodes: slice) -> int:
        return int(lengths[episodes].sum())

    runs: dict[str, list[tuple[float, int, float]]] = {}  # row -> (seconds, frames, raw seconds) per repetition
    before = raw_pass()
    for _ in range(args.repeats):
        measured = {}
        for name, kw in collects.items():
            t, commits, _ = run_collect(name, **kw)
            after = raw_pass()
            ref = (before + after) / 2
            before = after
            episodes = every if kw.get("episodes") == 2 * n else first
            runs.setdefault(name, []).append((t, frames(episodes), float(ref[episodes].sum())))
            measured[name] = (t, commits, ref)
        t8, t16 = measured["collect, no images"][0], measured["collect, no images, twice the episodes"][0]
        _, commits, ref = measured["collect, no images, twice the episodes"]
        runs.setdefault("collect, no images, steady state", []).append((t16 - t8, frames(rest), float(ref[rest].sum())))
        runs.setdefault("collect, no images, steady state, committed", []).append(
            (commits[-1] - commits[3], frames(window), float(ref[window].sum())))

    print(f"\n{args.env}: {n} and {2 * n} episodes of <= {args.duration:.0f} s, {os.cpu_count()} cores, "
          f"{args.repeats} repetitions of the collections\n")
    print("| stage | frames | seconds | frames/s | × raw (same episodes, measured alongside) |")
    print("|---|---|---|---|---|")
    for name, t in stage_s.items():
        print(f"| {name} | {frames(every)} | {t:.1f} | {frames(every) / t:.1f} | {stage_s['raw highway-env'] / t:.2f} |")
    order = ["collect, no images", "collect, no images, twice the episodes", "collect, no images, steady state",
             "collect, no images, steady state, committed", "collect, images", "collect, no images, 2 workers"]
    for name in order:
        rs = runs[name]
        print(f"| {name} | {rs[0][1]} | {' / '.join(f'{t:.1f}' for t, _, _ in rs)} | "
              f"{' / '.join(f'{f / t:.1f}' for t, f, _ in rs)} | {' / '.join(f'{r / t:.2f}' for t, _, r in rs)} |")
    two = [a[0] / b[0] for a, b in zip(runs["collect, no images"], runs["collect, no images, 2 workers"])]
    print(f"\n2-worker speed-up over 1 worker (no images, {n} episodes): {' / '.join(f'{x:.2f}' for x in two)}×")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
