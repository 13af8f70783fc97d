"""`ilkit collect`: expert episodes into an interrupt-safe LeRobot dataset, in one or several processes.

Attempt j (0, 1, 2, ...) drives scenario `scenarios[j % len(scenarios)]` with seed `seed + j`, so a
collection is reproducible and `--resume` continues exactly where a stopped run ended. Episodes with
non-finite values are dropped (counted, warned) and the next attempt takes their place.

With `--workers N`, worker k runs attempts j = k, k + N, ... into its own shard (an interrupt-safe
dataset of its own, compacted into large files as it is written); the shards are merged with LeRobot's
`aggregate_datasets` at the end, or after a Ctrl-C, or by the next `--resume` after a kill. Merging a few
large files keeps LeRobot's append (which re-reads its growing output for every input file) linear.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import shutil
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ilkit.collectors.simulators import simulator
from ilkit.datasets.writer import shards_dir


@dataclass
class CollectRequest:
    scenarios: list[str]
    episodes: int
    root: Path
    repo_id: str
    workers: int = 1
    images: bool = True
    resume: bool = False
    seed: int = 0
    config: dict[str, Any] = field(default_factory=dict)
    student: Path | None = None  # a policy checkpoint that drives while the expert labels (DAgger)
    episode_meta: dict[str, Any] = field(default_factory=dict)  # added to every episode's log entry


@dataclass
class CollectReport:
    episodes: int = 0
    frames: int = 0
    dropped: int = 0
    seconds: float = 0.0
    t0: float = 0.0
    commits: list[float] = field(default_factory=list)  # seconds from the start to each episode's commit
    outcomes: dict[str, dict[str, int]] = field(default_factory=dict)

    def add(self, scenario: str, outcome: str, frames: int) -> None:
        self.episodes += 1
        self.frames += frames
        per = self.outcomes.setdefault(scenario, {})
        per[outcome] = per.get(outcome, 0) + 1

    def summary(self) -> str:
        lines = [f"collected {self.episodes} episodes, {self.frames} frames in {self.seconds:.1f} s "
                 f"({self.frames / max(self.seconds, 1e-9):.1f} frames/s; the last episode was committed at "
                 f"{self.commits[-1] if self.commits else 0.0:.1f} s, then the files were compacted or merged); "
                 f"dropped (non-finite): {self.dropped}"]
        for sc, per in sorted(self.outcomes.items()):
            n = sum(per.values())
            lines.append(f"  {sc}: expert success {per.get('success', 0) / n:.1%} over {n} episodes "
                         + ", ".join(f"{k} {v}" for k, v in sorted(per.items())))
        return "\n".join(lines)


def _writer(root: Path, req: CollectRequest):
    from ilkit.datasets.writer import EpisodeWriter

    sim = simulator(req.scenarios)
    expert = sim.make_expert()
    meta = {"schema_version": sim.SCHEMA_VERSION, "simulator": sim.NAME, "fps": sim.FPS, "robot_type": sim.ROBOT_TYPE,
            "scenarios": {s: sim.scenario_config(s, req.config) for s in req.scenarios},
            "expert": {"name": expert.name, "version": expert.version}, "images": req.images}
    return EpisodeWriter(root, req.repo_id, sim.features(images=req.images), sim.FPS, sim.ROBOT_TYPE,
                         use_videos=req.images, collection_meta=meta)


def _next_attempt(root: Path) -> int:
    from ilkit.datasets.writer import read_episode_log

    log = read_episode_log(root)
    return max((e["attempt"] for e in log), default=-1) + 1


def _run_worker(req: CollectRequest, root: Path, quota: int, first: int, stride: int, queue) -> None:
    """Collect `quota` more episodes into `root`, from attempt `first`, every `stride` attempts.

    A single worker commits through a writer process on a spare core; parallel workers, which already
    fill the cores, commit inline."""
    if quota <= 0:
        return
    from functools import partial

    from ilkit.datasets.writer import InlineWriter, ProcessWriter

    if req.workers == 1 and (os.cpu_count() or 1) > 1:
        writer = ProcessWriter(partial(_writer, root, req), on_commit=queue.put)
    else:
        writer = InlineWriter(_writer(root, req), on_commit=queue.put)
    try:
        _drive(req, writer, quota, first, stride, queue)
    except BaseException:
        writer.abort()
        raise
    writer.close()


def student_driver(policy, env, task: str):
    """A frame -> action callable running a loaded policy (`ilkit.eval.policies.EvalPolicy`) in `env`;
    waypoint outputs of driving policies go through the tracker."""
    from ilkit.eval.rollout import infer, to_control

    keys = set(policy.input_features) or None
    policy.policy.reset()

    def drive(frame: dict[str, Any]):
        out = infer(policy, frame, task, keys)
        return out if out.shape == (3,) else to_control(out, frame["observation.state"], env.dt)
    return drive


def _drive(req: CollectRequest, writer, quota: int, first: int, stride: int, queue) -> None:
    sim = simulator(req.scenarios)
    envs: dict[str, Any] = {}
    expert = sim.make_expert()
    student = None
    if req.student is not None:
        from ilkit.eval.policies import load_policy

        student = load_policy(req.student)
    attempt, done = first, 0
    while done < quota:
        scenario = req.scenarios[attempt % len(req.scenarios)]
        env = envs.get(scenario) or envs.setdefault(scenario, sim.make_env(scenario, req.images, req.config))
        seed = req.seed + attempt
        driver = None if student is None else student_driver(student, env, sim.description(scenario))
        ep = sim.run_episode(env, expert, seed, student=driver)
        if not ep.finite:
            warnings.warn(f"dropped episode (attempt {attempt}, {scenario}, seed {seed}): non-finite values")
            queue.put(("dropped", scenario, 0, ""))
        else:
            writer.add_episode(sim.storage(ep), task=sim.description(scenario), episode_meta={
                "attempt": attempt, "scenario": scenario, "seed": seed, "env_config": env.config,
                "expert": expert.name, "expert_version": expert.version, "outcome": ep.outcome,
                "length": len(ep.frames), "return": ep.ret, "images": req.images,
                "driver": "expert" if student is None else f"student:{req.student}", **req.episode_meta},
                msg=("episode", scenario, len(ep.frames), ep.outcome))
            done += 1
        attempt += stride


class _DirectQueue:
    def __init__(self, report: CollectReport, bar) -> None:
        self.report, self.bar = report, bar

    def put(self, msg) -> None:
        _record(msg, self.report, self.bar)


def _record(msg, report: CollectReport, bar) -> None:
    kind, scenario, frames, outcome = msg
    if kind == "dropped":
        report.dropped += 1
        return
    report.add(scenario, outcome, frames)
    report.commits.append(time.perf_counter() - report.t0)
    bar.update(1)
    bar.set_postfix(frames=report.frames, fps=f"{report.frames / max(time.perf_counter() - report.t0, 1e-9):.0f}")


def merge_shards(root: Path, repo_id: str) -> int:
    """Merge completed worker shards (after an existing dataset at `root`) into `root`. Returns episodes merged."""
    from ilkit.datasets.writer import compact, completed_shards, read_episode_log

    sdir = shards_dir(root)
    shards = completed_shards(root)
    merged = sum(len(read_episode_log(s)) for s in shards)
    if merged:
        compact(root, repo_id, sources=([root] if root.exists() else []) + shards)
    shutil.rmtree(sdir, ignore_errors=True)
    return merged


def collect(req: CollectRequest) -> CollectReport:
    from tqdm import tqdm

    sim = simulator(req.scenarios)
    for s in req.scenarios:
        sim.scenario_config(s, req.config)
    root = req.root
    if root.exists() and not req.resume:
        raise FileExistsError(f"{root} already exists; pass --resume to continue it, or choose a new --root")
    if req.resume:
        merge_shards(root, req.repo_id)
    from ilkit.datasets.writer import read_episode_log

    have = len(read_episode_log(root)) if root.exists() else 0
    todo = max(req.episodes - have, 0)
    first = _next_attempt(root) if root.exists() else 0
    report = CollectReport(t0=time.perf_counter())
    bar = tqdm(total=todo, desc=f"collect {','.join(req.scenarios)}", unit="ep")
    try:
        if req.workers <= 1:
            _run_worker(req, root, todo, first, 1, _DirectQueue(report, bar))
        else:
            _collect_parallel(req, root, todo, first, report, bar)
    finally:
        bar.close()
        if req.workers > 1:
            merge_shards(root, req.repo_id)
        report.seconds = time.perf_counter() - report.t0
    return report


def _parallel_worker(req: CollectRequest, shard: Path, quota: int, first: int, stride: int, queue) -> None:
    from ilkit.datasets.writer import die_with_parent, exit_now

    die_with_parent()
    _run_worker(req, shard, quota, first, stride, queue)
    exit_now(queue)


def _collect_parallel(req: CollectRequest, root: Path, todo: int, first: int, report: CollectReport, bar) -> None:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    w = req.workers
    quotas = [todo // w + (1 if k < todo % w else 0) for k in range(w)]
    procs = [ctx.Process(target=_parallel_worker, args=(req, shards_dir(root) / f"shard-{k}", quotas[k], first + k, w, queue))
             for k in range(w) if quotas[k] > 0]
    for p in procs:
        p.start()
    # The merge needs LeRobot, whose import (torch included) takes seconds; done while the workers run, it
    # leaves the end of the collection. The main thread mostly waits on the queue meanwhile.
    threading.Thread(target=importlib.import_module, args=("lerobot.datasets.aggregate",), daemon=True).start()
    received = 0
    try:
        while received < todo:
            try:
                msg = queue.get(timeout=1.0)
            except Exception:
                if not any(p.is_alive() for p in procs):
                    raise RuntimeError("a collection worker died; completed episodes are kept, rerun with --resume")
                continue
            _record(msg, report, bar)
            received += msg[0] == "episode"
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join()
