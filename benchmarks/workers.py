"""Collection scaling with `--workers`: wall clock, speed-up, CPU time per episode and busy cores, in one run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/workers.py --env highway --episodes 48 --workers 1 2
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/workers.py --workers 1@1 1 2@2   # W@C: W workers on C cores

Each worker count runs `ilkit collect --no-images` as its own process on the same seeds; its CPU time is the
process's and all its children's (writer process, workers), from `getrusage(RUSAGE_CHILDREN)`. The worker counts run one after
the other, in reverse order on every second repetition, because this machine's speed drifts within minutes.
`W@C` runs W workers on the first C cores only (CPU affinity, inherited by every child process), which
measures scaling with the core count on a machine with few cores: `1@1` against `2@2` is one worker per core.

If the CPU time per episode stays flat as workers are added, the collection does no extra work in parallel,
and its speed-up is bounded by the cores it can keep busy: a single worker already keeps more than one core
busy, since its writer process commits on another core while it simulates.
"""

from __future__ import annotations

import argparse
import functools
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def parse_run(item: str) -> tuple[int, int | None]:
    """`W` or `W@C` -> (workers, cores or None for all)."""
    workers, _, cores = item.partition("@")
    try:
        run = int(workers), int(cores) if cores else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected W or W@C (workers, cores), got {item!r}") from None
    if run[0] < 1 or (run[1] is not None and not 1 <= run[1] <= os.cpu_count()):
        raise argparse.ArgumentTypeError(f"{item!r}: need >= 1 worker and 1..{os.cpu_count()} cores")
    return run


def label(run: tuple[int, int | None]) -> str:
    workers, cores = run
    return f"{workers}" if cores is None else f"{workers} on {cores} core{'s' * (cores > 1)}"


def run_collect(env: str, episodes: int, duration: float, run: tuple[int, int | None],
                root: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one `ilkit collect`, its children included."""
    workers, cores = run
    cmd = [sys.executable, "-m", "ilkit.cli", "collect", "--env", env, "--episodes", str(episodes), "--no-images",
           "--workers", str(workers), "--root", str(root), "--set", f"duration={duration}"]
    pin = None if cores is None else functools.partial(os.sched_setaffinity, 0, set(range(cores)))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=pin)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"ilkit collect ({label(run)}) failed (exit {done.returncode}): {' '.join(cmd)}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="highway")
    parser.add_argument("--episodes", type=int, default=48)
    parser.add_argument("--duration", type=float, default=20.0, help="episode duration (s)")
    parser.add_argument("--workers", type=parse_run, nargs="+", default=[(1, None), (2, None)],
                        metavar="W[@C]", help="worker counts, each optionally pinned to its first C cores")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("SVT_LOG", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from ilkit.datasets.writer import read_episode_log

    tmp = Path(tempfile.mkdtemp(prefix="ilkit-bench-workers-"))
    os.environ["HF_DATASETS_CACHE"] = str(tmp / "cache")
    results: dict[tuple[int, int | None], list[tuple[float, float]]] = {r: [] for r in args.workers}
    try:
        for rep in range(args.repeats):
            for k, run in enumerate(args.workers if rep % 2 == 0 else args.workers[::-1]):
                root = tmp / f"run{k}-r{rep}"
                wall, cpu = run_collect(args.env, args.episodes, args.duration, run, root)
                assert len(read_episode_log(root)) == args.episodes, f"{root}: wrong episode count"
                results[run].append((wall, cpu))
                shutil.rmtree(root)
                print(f"repetition {rep + 1}, workers {label(run)}: {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    base = results[args.workers[0]]
    print(f"\n{args.env}: {args.episodes} episodes of <= {args.duration:.0f} s, no images, {os.cpu_count()} cores, "
          f"{args.repeats} repetition(s) (cells: one per repetition)\n")
    print(f"| workers | wall clock (s) | speed-up over {label(args.workers[0])} | CPU s per episode | cores busy |")
    print("|---|---|---|---|---|")
    for run, rs in results.items():
        columns = ([f"{wall:.1f}" for wall, _ in rs], [f"{b[0] / wall:.2f}" for (wall, _), b in zip(rs, base)],
                   [f"{cpu / args.episodes:.2f}" for _, cpu in rs], [f"{cpu / wall:.2f}" for wall, cpu in rs])
        print(f"| {label(run)} | {' | '.join(' / '.join(c) for c in columns)} |")


if __name__ == "__main__":
    main()
