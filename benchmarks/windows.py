"""Windowed loading throughput: LeRobot's `delta_timestamps` path against ilkit's `VectorWindows`.

    .venv/bin/python benchmarks/windows.py                      # collects a small dataset first
    .venv/bin/python benchmarks/windows.py --root DIR --repo-id local/x

Both read the same dataset and windows: 5 past frames (0.4 s) of `observation.state`, `observation.agents`
and `observation.lanes`, and 15 future `action`s. Rows: single samples in random order, and batches of 64
collated to torch tensors (LeRobot: 64 `__getitem__` calls and `default_collate`, as a DataLoader with
`num_workers=0` does). LeRobot also decodes the sample's other columns; that is part of its path.
Prints a markdown table; the ratio is VectorWindows over LeRobot in the same run.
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

HISTORY = [-0.4, -0.3, -0.2, -0.1, 0.0]
DELTA_TIMESTAMPS = {
    **{k: HISTORY for k in ("observation.state", "observation.agents", "observation.lanes")},
    "action": [round(0.1 * k, 1) for k in range(1, 16)],
}


def _rate(fn, items: list, per_item: int) -> float:
    """Samples per second of `fn` over `items`, after one warm-up call."""
    fn(items[0])
    t0 = time.perf_counter()
    for item in items:
        fn(item)
    return len(items) * per_item / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, help="an existing dataset (default: collect one)")
    ap.add_argument("--repo-id", default="local/bench-windows")
    ap.add_argument("--env", default="roundabout,intersection")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--samples", type=int, default=400, help="single samples timed per loader")
    ap.add_argument("--batches", type=int, default=8, help="batches of 64 timed per loader")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="ilkit-bench-windows-"))
    os.environ.setdefault("HF_DATASETS_CACHE", str(tmp / "cache"))
    import datasets
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torch.utils.data import default_collate

    from ilkit.policies.features.windows import VectorWindows

    datasets.disable_progress_bars()
    root = args.root
    if root is None:
        from ilkit.collectors.collect import CollectRequest, collect

        root = tmp / "ds"
        collect(CollectRequest(args.env.split(","), args.episodes, root, args.repo_id, images=False,
                               config={"duration": args.duration}))

    t0 = time.perf_counter()
    lerobot = LeRobotDataset(args.repo_id, root=root, delta_timestamps=DELTA_TIMESTAMPS)
    t_lerobot = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = VectorWindows(args.repo_id, root, DELTA_TIMESTAMPS)
    t_fast = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    singles = rng.integers(0, len(fast), args.samples).tolist()
    batches = [rng.integers(0, len(fast), 64) for _ in range(args.batches)]

    def fast_batch(idx: np.ndarray) -> dict:
        return {k: torch.from_numpy(v) for k, v in fast.get_batch(idx).items()}

    lerobot_batches = _rate(lambda b: default_collate([lerobot[i] for i in b]), batches, 64)
    rows = [
        ("single samples", _rate(lambda i: lerobot[i], singles, 1), _rate(lambda i: fast[i], singles, 1)),
        ("batches of 64 (`get_batch`)", lerobot_batches, _rate(fast_batch, batches, 64)),
        ("batches of 64 (64 `__getitem__` + collate)", lerobot_batches,
         _rate(lambda b: default_collate([fast[i] for i in b]), batches, 64)),
    ]
    print(f"\n{len(fast)} frames ({root}), {os.cpu_count()} cores, torch {torch.__version__}; "
          f"windows: {', '.join(f'{k} x{len(v)}' for k, v in DELTA_TIMESTAMPS.items())}")
    print(f"load time: LeRobotDataset {t_lerobot:.2f} s, VectorWindows {t_fast:.2f} s\n")
    print("| access | LeRobot samples/s | VectorWindows samples/s | ratio |")
    print("|---|---|---|---|")
    for name, slow, quick in rows:
        print(f"| {name} | {slow:,.0f} | {quick:,.0f} | {quick / slow:,.0f}× |")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
