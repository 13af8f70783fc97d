"""Collection scaling with `--workers`: wall clock, speed-up, CPU time per episode and busy cores, in one run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/workers.py --env highway --episodes 48 --workers 1 2

Each worker count runs `ilkit collect --no-images` as its own process on the same seeds; its CPU time is the
process's and all its children's (writer process, workers), from `getrusage(RUSAGE_CHILDREN)`. The worker counts run one after
the other, in reverse order on every second repetition, because this machine's speed drifts within minutes.

If the CPU time per episode stays flat as workers are added, the collection does no extra work in parallel,
and its speed-up is bounded by the cores it can keep busy: a single worker already keeps more than one core
busy, since its writer process commits on another core while it simulates.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run_collect(env: str, episodes: int, duration: float, workers: int, root: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one `ilkit collect`, its children included."""
    cmd = [sys.executable, "-m", "ilkit.cli", "collect", "--env", env, "--episodes", str(episodes), "--no-images",
           "--workers", str(workers), "--root", str(root), "--set", f"duration={duration}"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"ilkit collect --workers {workers} failed (exit {done.returncode}): {' '.join(cmd)}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="highway")
    parser.add_argument("--episodes", type=int, default=48)
    parser.add_argument("--duration", type=float, default=20.0, help="episode duration (s)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("SVT_LOG", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from ilkit.datasets.writer import read_episode_log

    tmp = Path(tempfile.mkdtemp(prefix="ilkit-bench-workers-"))
    os.environ["HF_DATASETS_CACHE"] = str(tmp / "cache")
    results: dict[int, list[tuple[float, float]]] = {w: [] for w in args.workers}
    try:
        for rep in range(args.repeats):
            for w in args.workers if rep % 2 == 0 else args.workers[::-1]:
                root = tmp / f"w{w}-r{rep}"
                wall, cpu = run_collect(args.env, args.episodes, args.duration, w, root)
                assert len(read_episode_log(root)) == args.episodes, f"{root}: wrong episode count"
                results[w].append((wall, cpu))
                shutil.rmtree(root)
                print(f"repetition {rep + 1}, {w} worker(s): {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    base = results[args.workers[0]]
    print(f"\n{args.env}: {args.episodes} episodes of <= {args.duration:.0f} s, no images, {os.cpu_count()} cores, "
          f"{args.repeats} repetition(s) (cells: one per repetition)\n")
    print(f"| workers | wall clock (s) | speed-up over {args.workers[0]} | CPU s per episode | cores busy |")
    print("|---|---|---|---|---|")
    for w, rs in results.items():
        columns = ([f"{wall:.1f}" for wall, _ in rs], [f"{b[0] / wall:.2f}" for (wall, _), b in zip(rs, base)],
                   [f"{cpu / args.episodes:.2f}" for _, cpu in rs], [f"{cpu / wall:.2f}" for wall, cpu in rs])
        print(f"| {w} | {' | '.join(' / '.join(c) for c in columns)} |")


if __name__ == "__main__":
    main()
