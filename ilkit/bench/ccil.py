"""`ilkit bench ccil`: CCIL against BC and BC-perturb in closed loop on highway-env, in the layout of the paper's
Tables I (main comparison), II (ablations) and IV (runtime per frame).

Protocol (fixed before any run, the same for every method; docs/RESULTS.md):
1. Data: `episodes` expert episodes, roundabout and intersection alternating, seeds 0.. (or `--dataset`).
2. Training: every method with `train_seeds` seeds through `ilkit train` (LeRobot's loop), same data.
3. Evaluation: `eval_scenes` unseen scenes per scenario (seeds 10000..), reactive IDM/MOBIL traffic,
   `ilkit eval`'s rollout, tracker and metrics (docs/METRICS.md); L2 against the expert re-simulated on the
   same scene. A row is mean +- std over training seeds of the per-run rates (the paper's reporting).
4. Ablations: CCIL variants, `ablation_seeds` seeds each; "w/o LQR" re-evaluates the main CCIL runs.
5. Runtime: one scene per method timed phase by phase (data processing, inference, control).

Every trained run is kept under OUT/runs/<label>-seed<k>; re-running the command reuses finished runs.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

SCENARIOS = ("roundabout", "intersection")
EVAL_SEED = 10_000
TRAIN_SEED = 1000
METRICS = ("collision", "offroad", "discomfort", "l2", "success")
# CPU profile of the CCIL network (docs/RESULTS.md, "departures"): 5 history tokens, flat polyline encoder,
# 2 global and 2 temporal layers; every other field is the spec's.
CCIL_CPU = {"n_history_tokens": 5, "map_encoder": "flat", "global_layers": 2, "temporal_layers": 2}

# Table II rows: label -> (CCIL config overrides, eval-only overrides, Perturb tick, Ego tick)
ABLATIONS: dict[str, tuple[dict[str, Any], dict[str, Any], bool, bool]] = {
    "w explicit ego": ({"ego_input": True}, {}, True, True),
    "w ego dropout": ({"ego_input": True, "ego_dropout": 0.5}, {}, True, True),
    "w ego coordinate": ({"frame": "ego"}, {}, True, False),
    "std=0": ({"sigma": 0.0}, {}, False, False),
    "std=1": ({"sigma": 1.0}, {}, True, False),
    "std=2 (ours)": ({}, {}, True, False),
    "std=3": ({"sigma": 3.0}, {}, True, False),
    "w/o causal Trans": ({"temporal": "mlp"}, {}, True, False),
    "w/o LQR": ({}, {"use_lqr": False}, True, False),
    "w/o regularization": ({"optimizer_weight_decay": 0.0}, {}, True, False),
    "w/o auxiliary": ({"aux_weight": 0.0}, {}, True, False),
}


@dataclass(frozen=True)
class BenchSize:
    episodes: int
    bc_steps: int
    ccil_steps: int
    bc_batch: int
    ccil_batch: int
    train_seeds: int
    eval_scenes: int
    ablations: tuple[str, ...]
    ablation_seeds: int
    ccil_overrides: dict[str, Any] = field(default_factory=dict)


SIZES = {
    # CPU: well under an hour on 2 cores (measured in docs/RESULTS.md)
    "small": BenchSize(episodes=60, bc_steps=3000, ccil_steps=2000, bc_batch=64, ccil_batch=32, train_seeds=3,
                       eval_scenes=10, ablations=("std=2 (ours)", "std=0", "w/o LQR"),
                       ablation_seeds=1, ccil_overrides=CCIL_CPU),
    # the full protocol, for a GPU: the spec's network, more data, every ablation row with 3 seeds
    "full": BenchSize(episodes=1000, bc_steps=50_000, ccil_steps=100_000, bc_batch=128, ccil_batch=128,
                      train_seeds=3, eval_scenes=100, ablations=tuple(ABLATIONS), ablation_seeds=3),
    # for tests only
    "tiny": BenchSize(episodes=2, bc_steps=5, ccil_steps=3, bc_batch=4, ccil_batch=2, train_seeds=2, eval_scenes=1,
                      ablations=("std=2 (ours)", "w/o LQR", "std=0"), ablation_seeds=1,
                      ccil_overrides={**CCIL_CPU, "n_history_tokens": 2, "horizon": 5, "d_model": 32,
                                      "n_heads": 4, "dim_feedforward": 32, "global_layers": 1,
                                      "temporal_layers": 1}),
}


@dataclass
class BenchRequest:
    output: Path
    size: str = "small"
    dataset: tuple[Path, str] | None = None
    device: str = "cpu"
    env_config: dict[str, Any] | None = None  # highway-env overrides for collection and evaluation (tests)
    ablations: tuple[str, ...] | None = None  # Table II rows to run (default: the size's)
    workers: int = 2  # processes for training runs and per-scenario evaluation (one torch thread each)


def _dataset(req: BenchRequest, size: BenchSize) -> tuple[Path, str]:
    if req.dataset is not None:
        return req.dataset
    from ilkit.collectors.collect import CollectRequest, collect

    root = req.output / "dataset"
    done = root.is_dir() and (root / "meta" / "info.json").is_file()
    report = collect(CollectRequest(list(SCENARIOS), size.episodes, root, "local/ccil-bench", workers=req.workers,
                                    images=False, resume=done, config=req.env_config or {}))
    print(report.summary())
    return root, "local/ccil-bench"


@dataclass(frozen=True)
class TrainJob:
    policy: str
    label: str
    seed: int
    steps: int
    batch: int
    overrides: tuple[tuple[str, Any], ...]

    def folder(self, output: Path) -> Path:
        return output / "runs" / f"{self.label}-seed{self.seed}"


def _finished(folder: Path) -> bool:
    return (folder / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


def _train_job(job: TrainJob, output: Path, data: tuple[Path, str], device: str, threads: int | None) -> Path:
    """Train one run (an interrupted one restarts); returns its output folder."""
    import shutil

    import torch

    from ilkit.policies.train import train

    if threads:
        torch.set_num_threads(threads)
    out = job.folder(output)
    shutil.rmtree(out, ignore_errors=True)
    train(job.policy, data[0], data[1], job.steps, out, seed=job.seed, batch_size=job.batch, device=device,
          policy_overrides=dict(job.overrides))
    return out


def _plan(size: BenchSize) -> tuple[list[TrainJob], dict[str, list[tuple[TrainJob, dict[str, Any]]]]]:
    """Every training run, and table label -> [(run, eval-time config overrides)] for every method and
    ablation row (rows without training overrides re-use the main CCIL runs)."""
    seeds = [TRAIN_SEED + k for k in range(size.train_seeds)]
    rows: dict[str, list[tuple[TrainJob, dict[str, Any]]]] = {}
    for policy in ("bc", "bc_perturb"):
        rows[policy] = [(TrainJob(policy, policy, s, size.bc_steps, size.bc_batch, ()), {}) for s in seeds]
    main = tuple(sorted(size.ccil_overrides.items()))
    rows["ccil"] = [(TrainJob("ccil", "ccil", s, size.ccil_steps, size.ccil_batch, main), {}) for s in seeds]
    for row in size.ablations:
        train_over, eval_over, _, _ = ABLATIONS[row]
        if not train_over:
            rows[f"ablation:{row}"] = [(job, eval_over) for job, _ in rows["ccil"][: size.ablation_seeds]]
            continue
        tag = "ccil-" + "-".join(f"{k}={v}" for k, v in sorted(train_over.items()))
        overrides = tuple(sorted({**size.ccil_overrides, **train_over}.items()))
        rows[f"ablation:{row}"] = [(TrainJob("ccil", tag, s, size.ccil_steps, size.ccil_batch, overrides), eval_over)
                                   for s in seeds[: size.ablation_seeds]]
    jobs = list(dict.fromkeys(job for items in rows.values() for job, _ in items))
    return jobs, rows


def _pool(workers: int):
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(workers, maxtasksperchild=1)


def _runs(req: BenchRequest, size: BenchSize, data) -> dict[str, list[tuple[Path, dict[str, Any]]]]:
    """Train every run not finished yet (in `req.workers` processes); table label -> [(run folder, eval overrides)]."""
    jobs, rows = _plan(size)
    todo = [job for job in jobs if not _finished(job.folder(req.output))]
    todo.sort(key=lambda j: -j.steps * j.batch * (20 if j.policy == "ccil" else 1))  # longest first
    if req.workers > 1 and len(todo) > 1:
        with _pool(req.workers) as pool:
            pending = [pool.apply_async(_train_job, (job, req.output, data, req.device, 1)) for job in todo]
            for p in pending:
                p.get()
    else:
        for job in todo:
            _train_job(job, req.output, data, req.device, None)
    return {label: [(job.folder(req.output), over) for job, over in items] for label, items in rows.items()}


def _load(path: Path, label: str, device: str, eval_overrides: dict[str, Any]):
    from ilkit.eval.policies import load_policy

    policy = load_policy(path, device, name=label)
    for key, value in eval_overrides.items():
        setattr(policy.policy.config, key, value)
    return policy


def _evaluate_scenario(scenario: str, runs, req: BenchRequest, size: BenchSize, threads: int | None) -> dict:
    import torch

    from ilkit.eval.evaluate import EvalRequest, run_eval

    if threads:
        torch.set_num_threads(threads)
    policies = [(label, _load(path, label, req.device, over)) for label, items in runs.items() for path, over in items]
    request = EvalRequest(scenario, req.output / f"eval-{scenario}", episodes=size.eval_scenes, seed=EVAL_SEED,
                          expert_row=True, device=req.device, config=req.env_config, policies=policies)
    return run_eval(request)


def _evaluate(req: BenchRequest, size: BenchSize, runs) -> dict[str, dict[str, Any]]:
    """scenario -> ilkit eval's result (every label's runs on the same scenes), one process per scenario."""
    if req.workers > 1:
        with _pool(min(req.workers, len(SCENARIOS))) as pool:
            pending = {s: pool.apply_async(_evaluate_scenario, (s, runs, req, size, 1)) for s in SCENARIOS}
            return {s: p.get() for s, p in pending.items()}
    return {s: _evaluate_scenario(s, runs, req, size, None) for s in SCENARIOS}


def _per_run(results: dict[str, dict[str, Any]], label: str, scenarios: tuple[str, ...]) -> dict[str, list[float]]:
    """metric -> one value per training run: the run's mean over the scenes of `scenarios`."""
    out: dict[str, list[float]] = {m: [] for m in METRICS}
    runs = [results[s]["methods"][label]["runs"] for s in scenarios]
    for k in range(len(runs[0])):
        episodes = [e for r in runs for e in r[k]["episodes"]]
        for m in METRICS:
            v = np.asarray([e[m] for e in episodes], dtype=np.float64)
            v = v[np.isfinite(v)]
            out[m].append(float(v.mean()) if len(v) else float("nan"))
    return out


def _cell(values: list[float], scale: float) -> str:
    v = np.asarray(values, dtype=np.float64) * scale
    v = v[np.isfinite(v)]
    if not len(v):
        return "n/a"
    return f"{v.mean():.2f}" if len(v) == 1 else f"{v.mean():.2f} ± {v.std(ddof=1):.2f}"


def _params(path: Path) -> int:
    from ilkit.cli import count_parameters
    from ilkit.eval.policies import resolve_checkpoint

    return count_parameters(resolve_checkpoint(path))


def table_one(results, runs) -> tuple[str, dict[str, Any]]:
    names = {"expert": "Expert (privileged)", "bc": "BC", "bc_perturb": "BC-perturb", "ccil": "**CCIL**"}
    lines = ["| Data | Model | Params | Runs | Collision % | Off-road % | Discomfort % | L2 m | Success % |",
             "|---|---|---|---|---|---|---|---|---|"]
    data: dict[str, Any] = {}
    for block in (*SCENARIOS, "both"):
        scen = SCENARIOS if block == "both" else (block,)
        for label in names:
            vals = _per_run(results, label, scen)
            data.setdefault(block, {})[label] = vals
            params = "-" if label == "expert" else f"{_params(runs[label][0][0]) / 1e6:.2f}M"
            n = 1 if label == "expert" else len(runs[label])
            lines.append(f"| {block} | {names[label]} | {params} | {n} | {_cell(vals['collision'], 100)} | "
                         f"{_cell(vals['offroad'], 100)} | {_cell(vals['discomfort'], 100)} | {_cell(vals['l2'], 1)} | "
                         f"{_cell(vals['success'], 100)} |")
    return "\n".join(lines), data


def table_two(results, size: BenchSize) -> tuple[str, dict[str, Any]]:
    lines = ["| Variant | Perturb | Ego | Runs | Coll % | Off-road % | Discomf % | L2 m | Success % |",
             "|---|---|---|---|---|---|---|---|---|"]
    data = {}
    for row, (_, _, perturb, ego) in ABLATIONS.items():
        ticks = f"| {row} | {'x' if perturb else ''} | {'x' if ego else ''} |"
        if row not in size.ablations:
            lines.append(f"{ticks} – | not run at this size (CPU budget) | | | | |")
            continue
        vals = _per_run(results, f"ablation:{row}", SCENARIOS)
        data[row] = vals
        lines.append(f"{ticks} {len(vals['collision'])} | {_cell(vals['collision'], 100)} | "
                     f"{_cell(vals['offroad'], 100)} | {_cell(vals['discomfort'], 100)} | {_cell(vals['l2'], 1)} | "
                     f"{_cell(vals['success'], 100)} |")
    return "\n".join(lines), data


def runtime(runs, req: BenchRequest, frames: int = 150) -> tuple[str, dict[str, Any]]:
    """Table IV: ms per frame of data processing (observation -> preprocessed batch), inference (network)
    and control (CCIL: LQR + frame change; every method: the waypoint tracker or none), on one scene."""
    import torch

    from ilkit.collectors.highway.env import DrivingEnv
    from ilkit.eval.policies import make_batch
    from ilkit.eval.rollout import to_control

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # per-frame latency of one closed-loop agent, not of a batch
    names = {"bc": "BC", "bc_perturb": "BC-perturb", "ccil": "CCIL"}
    lines = ["| Model | Data | Inference | Control | Total |", "|---|---|---|---|---|"]
    data = {}
    for label, name in names.items():
        policy = _load(runs[label][0][0], label, req.device, {})
        env = DrivingEnv(SCENARIOS[0], images=False, config=req.env_config)
        obs, _ = env.reset(seed=EVAL_SEED)
        policy.policy.reset()
        keys = set(policy.input_features)
        phases = {"data": [], "inference": [], "control": []}
        for _ in range(frames):
            t0 = time.perf_counter()
            batch = policy.preprocessor(make_batch(obs, env.spec_.description, keys))
            t1 = time.perf_counter()
            with torch.inference_mode():
                if label == "ccil":
                    pred, frame = policy.policy.predict_poses(batch)
                    t2 = time.perf_counter()
                    out = policy.policy.finish_chunk(pred, frame, batch)
                else:
                    out = policy.policy.select_action(batch)
                    t2 = time.perf_counter()
                control = to_control(policy.postprocessor(out).numpy()[0], obs["observation.state"], env.dt)
            t3 = time.perf_counter()
            for key, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2)):
                phases[key].append(dt * 1e3)
            obs, _, terminated, truncated, _ = env.step(control)
            if terminated or truncated:
                obs, _ = env.reset(seed=EVAL_SEED)
                policy.policy.reset()
        env.close()
        total = np.sum([phases[k] for k in phases], axis=0)
        data[label] = {k: (float(np.mean(v)), float(np.std(v))) for k, v in {**phases, "total": total}.items()}
        cells = [f"{m:.2f} ± {s:.2f}" for m, s in data[label].values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    torch.set_num_threads(threads)
    return "\n".join(lines), data


def run_bench(req: BenchRequest) -> dict[str, Any]:
    """Run (or resume) the whole benchmark; writes OUT/ccil_tables.md and OUT/ccil_results.json."""
    if req.size not in SIZES:
        raise ValueError(f"unknown size {req.size!r}; choose from {', '.join(SIZES)}")
    size = SIZES[req.size]
    if req.ablations is not None:
        unknown = [r for r in req.ablations if r not in ABLATIONS]
        if unknown:
            raise ValueError(f"unknown ablation row(s) {unknown}; choose from: {', '.join(ABLATIONS)}")
        size = replace(size, ablations=tuple(req.ablations))
    req.output.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = _dataset(req, size)
    runs = _runs(req, size, data)
    t_train = time.perf_counter()
    results = _evaluate(req, size, runs)
    t_eval = time.perf_counter()
    t1, d1 = table_one(results, runs)
    t2, d2 = table_two(results, size)
    t4, d4 = runtime(runs, req)
    wall = {"data_and_training_s": t_train - t0, "evaluation_s": t_eval - t_train,
            "total_s": time.perf_counter() - t0}
    header = (f"size `{req.size}`{' with the ablation rows asked for' if req.ablations is not None else ''}: {size.episodes} expert episodes ({', '.join(SCENARIOS)}), {size.train_seeds} training "
              f"seeds (BC {size.bc_steps} steps x {size.bc_batch}, CCIL {size.ccil_steps} steps x {size.ccil_batch}), "
              f"{size.eval_scenes} unseen scenes per scenario (seeds {EVAL_SEED}..), reactive traffic; mean ± std over "
              f"training seeds; wall time {wall['total_s'] / 60:.1f} min")
    md = (f"# CCIL benchmark\n\n{header}\n\n## Table I: closed loop\n\n{t1}\n\n## Table II: ablations "
          f"(both scenarios)\n\n{t2}\n\n## Table IV: runtime per frame (ms, this CPU, one thread)\n\n{t4}\n")
    (req.output / "ccil_tables.md").write_text(md)
    out = {"size": asdict(size), "table1": d1, "table2": d2, "table4": d4, "wall": wall,
           "runs": {k: [str(p) for p, _ in v] for k, v in runs.items()}}
    (req.output / "ccil_results.json").write_text(json.dumps(out, indent=1, default=lambda o: None if
                                                             isinstance(o, float) and not math.isfinite(o) else str(o)))
    return out
