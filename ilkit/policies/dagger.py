"""`ilkit dagger`: DAgger (Ross et al. 2011) on LeRobot's pieces, for any registered policy and any scenario
whose simulator has an expert.

    1. collect `expert_episodes` expert episodes (`ilkit collect`'s machinery);      iteration 0
    2. train the policy (`ilkit train`, LeRobot's training loop);
    3. roll the student out for `episodes_per_iteration` episodes while the expert labels every state it
       visits (the student's command is executed, the expert's goes into `action`; beta = 0);
    4. aggregate: the episodes are appended to the same LeRobot dataset, each with `dagger_iteration` and
       `driver` in its log entry (meta/ilkit_episodes.jsonl);
    5. retrain on the whole dataset, warm-started from the previous checkpoint (LeRobot's
       `policy.pretrained_path`), for `steps` more steps; repeat from 3.

Everything lands in `output/`: `dataset/` and `iter-<k>/` training runs. Re-running the same command
continues: finished iterations are kept, a half-aggregated iteration resumes its collection.
Student episodes take the seeds after the expert's (attempt numbering continues), so they never repeat a
scene; keep evaluation seeds elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm


@dataclass
class DaggerRequest:
    scenarios: list[str]
    policy_type: str
    output: Path
    iterations: int = 8
    expert_episodes: int = 50
    episodes_per_iteration: int = 20
    steps: int = 2000
    seed: int = 0
    batch_size: int = 256
    workers: int = 1
    images: bool = False
    warm_start: bool = True
    config: dict[str, Any] = field(default_factory=dict)
    policy_overrides: dict[str, Any] = field(default_factory=dict)


def _finished(run: Path) -> Path | None:
    last = run / "checkpoints" / "last" / "pretrained_model"
    return last if (last / "model.safetensors").is_file() else None


def _train(req: DaggerRequest, root: Path, run: Path, init: Path | None, seed: int) -> Path:
    from ilkit.policies.train import train

    done = _finished(run)
    if done is not None:
        return done
    if run.exists():
        import shutil

        shutil.rmtree(run)  # an interrupted run: start it again
    overrides = dict(req.policy_overrides)
    if init is not None and req.warm_start:
        overrides["pretrained_path"] = str(init)
    return train(req.policy_type, root, f"local/{root.name}", req.steps, run, seed=seed,
                 batch_size=req.batch_size, policy_overrides=overrides)


def dagger(req: DaggerRequest) -> list[Path]:
    """Run (or continue) the loop; returns the checkpoint of every iteration, 0 (expert data only) first."""
    from ilkit.collectors.collect import CollectRequest, collect

    if req.iterations < 0 or req.expert_episodes < 1 or req.episodes_per_iteration < 1 or req.steps < 1:
        raise ValueError("need iterations >= 0, expert_episodes >= 1, episodes_per_iteration >= 1, steps >= 1")
    root = req.output / "dataset"
    repo_id = f"local/{root.name}"
    base = dict(scenarios=req.scenarios, root=root, repo_id=repo_id, workers=req.workers, images=req.images,
                seed=req.seed, config=req.config)
    collect(CollectRequest(episodes=req.expert_episodes, resume=root.exists(),
                           episode_meta={"dagger_iteration": 0}, **base))
    checkpoints = [_train(req, root, req.output / "iter-0", None, req.seed)]
    for k in tqdm(range(1, req.iterations + 1), desc="dagger", unit="iter"):
        collect(CollectRequest(episodes=req.expert_episodes + k * req.episodes_per_iteration, resume=True,
                               student=checkpoints[-1], episode_meta={"dagger_iteration": k}, **base))
        checkpoints.append(_train(req, root, req.output / f"iter-{k}", checkpoints[-1], req.seed + k))
    return checkpoints
