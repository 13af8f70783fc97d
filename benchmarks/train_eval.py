"""Training and evaluation throughput, measured in one run on the same dataset and policy.

    .venv/bin/python benchmarks/train_eval.py --dataset runs/baselines/dataset --policy bc

- training samples/s of `ilkit train` (fast windows) and of stock `lerobot-train` (LeRobot's
  delta_timestamps loader), each as the steady-state rate between a short and a longer run, so start-up
  (imports, dataset loading) cancels out;
- evaluation steps/s of `ilkit eval` against raw `DrivingEnv` steps/s (the same scenes driven by constant
  actions), and the per-step inference latency, from the trained checkpoint.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")
BIN = Path(sys.executable).parent


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def steady_rate(make_cmd, short: int, long: int, batch: int) -> float:
    """Samples/s between a `short`- and a `long`-step run (start-up cancels)."""
    t_short, t_long = _run(make_cmd(short, "short")), _run(make_cmd(long, "long"))
    return (long - short) * batch / max(t_long - t_short, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="dataset folder")
    ap.add_argument("--policy", default="bc")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--env", default="roundabout")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args()
    root = Path(args.dataset).resolve()
    repo_id = f"local/{root.name}"
    tmp = Path(tempfile.mkdtemp(prefix="ilkit-bench-"))
    os.environ["HF_DATASETS_CACHE"] = str(tmp / "cache")
    b = args.batch_size

    def ilkit_cmd(steps: int, tag: str) -> list[str]:
        return [str(BIN / "ilkit"), "train", "--policy", args.policy, "--dataset", str(root), "--steps", str(steps),
                "--batch-size", str(b), "--output", str(tmp / f"ilkit-{tag}")]

    def stock_cmd(steps: int, tag: str) -> list[str]:
        return [str(BIN / "lerobot-train"), f"--policy.type={args.policy}", f"--dataset.repo_id={repo_id}",
                f"--dataset.root={root}", "--policy.device=cpu", "--policy.push_to_hub=false", f"--steps={steps}",
                f"--batch_size={b}", "--num_workers=0", "--wandb.enable=false", "--save_checkpoint=false",
                f"--output_dir={tmp / f'stock-{tag}'}", "--policy.discover_packages_path=ilkit.policies"]

    ilkit_rate = steady_rate(ilkit_cmd, 50, 450, b)
    stock_rate = steady_rate(stock_cmd, 2, 8, b)

    from ilkit.collectors.highway.env import DrivingEnv

    env = DrivingEnv(args.env, images=False)
    steps, t0 = 0, time.perf_counter()
    for k in range(args.episodes):
        env.reset(seed=10000 + k)
        done = False
        while not done:
            _, _, term, trunc, _ = env.step(np.array([0.5, 0.0], np.float32))
            done, steps = term or trunc, steps + 1
    raw_rate = steps / (time.perf_counter() - t0)

    out = tmp / "eval"
    _run([str(BIN / "ilkit"), "eval", "--policy-path", f"{args.policy}={tmp / 'ilkit-long'}", "--env", args.env,
          "--episodes", str(args.episodes), "--seed", "10000", "--output", str(out)])
    timing = json.loads((out / "metrics.json").read_text())["methods"][args.policy]["runs"][0]["timing"]

    print(f"\n{args.policy} on {root.name}, batch {b}, {os.cpu_count()} cores\n")
    print("| measure | value | ratio |")
    print("|---|---|---|")
    print(f"| training samples/s, stock lerobot-train | {stock_rate:.1f} | 1.00 |")
    print(f"| training samples/s, ilkit train | {ilkit_rate:.1f} | {ilkit_rate / stock_rate:.0f}× |")
    print(f"| raw DrivingEnv steps/s ({args.env}) | {raw_rate:.1f} | 1.00 |")
    print(f"| ilkit eval steps/s ({args.policy}) | {timing['eval_steps_per_s']:.1f} | "
          f"{timing['eval_steps_per_s'] / raw_rate:.2f} |")
    print(f"| inference latency per step, mean / p95 (ms) | {timing['latency_ms']:.2f} / "
          f"{timing['latency_p95_ms']:.2f} | |")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
