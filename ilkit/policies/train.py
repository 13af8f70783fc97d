"""`ilkit train`: LeRobot 0.6's own training loop (`lerobot.scripts.lerobot_train.train`) on an ilkit dataset.

The `TrainPipelineConfig` is built in code (CPU, no workers, wandb and the Hub off), so the optimiser preset,
logging, progress bar, checkpoints (`checkpoints/<step>/pretrained_model`, `last`) and resume are LeRobot's.

Data: by default (`loader="vector"`) the windows come from ilkit's in-memory `VectorWindows`, which returns
the same samples as LeRobot's `delta_timestamps` path for the keys the policy reads (tested in
tests/test_feature_layer.py) but much faster. LeRobot's `train()` has no dataset argument, so this needs
one patch: `lerobot_train.make_train_eval_datasets` is replaced for the duration of the call. The stock
path (`loader="lerobot"`, every observation.* key windowed, images decoded) stays available.
"""

from __future__ import annotations

import dataclasses
import sys
from contextlib import ExitStack
from pathlib import Path
from unittest import mock

POLICY_TYPES = ("bc", "bc_perturb", "ccil", "safe_drone_il")


class TrainError(Exception):
    """A bad training request (unknown policy, dataset lacking features, output folder clash, ...)."""


def _register_policies() -> None:
    import ilkit.policies.bc  # noqa: F401  (registers "bc")
    import ilkit.policies.bc_perturb  # noqa: F401  (registers "bc_perturb")
    import ilkit.policies.ccil  # noqa: F401  (registers "ccil")
    import ilkit.policies.safe_drone_il  # noqa: F401  (registers "safe_drone_il")


class TrainingWindows:
    """A `VectorWindows` dataset with the attributes LeRobot's training loop reads from a `LeRobotDataset`."""

    def __init__(self, repo_id: str, root: Path, policy_cfg) -> None:
        from lerobot.datasets.io_utils import load_info

        from ilkit.policies.features.windows import VectorWindows

        delta_timestamps, keys = policy_cfg.vector_windows(load_info(root).fps)
        self.windows = VectorWindows(repo_id, root, delta_timestamps, keys=keys)
        self.meta = self.windows.meta
        self.episodes = None
        self.absolute_to_relative_idx = None
        self.num_frames = len(self.windows)
        self.num_episodes = self.meta.total_episodes

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, idx: int):
        return self.windows[idx]


def _check_features(policy_type: str, root: Path, repo_id: str) -> None:
    import json

    from lerobot.configs import PreTrainedConfig

    info = root / "meta" / "info.json"
    if not info.is_file():
        raise TrainError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    features = json.loads(info.read_text())["features"]
    cfg_cls = PreTrainedConfig.get_choice_class(policy_type)
    missing = cfg_cls.missing_inputs(features) + ([] if "action" in features else ["action"])
    if missing:
        raise TrainError(f"dataset {repo_id} ({root}) lacks features the {policy_type} policy needs: "
                         f"{', '.join(missing)}")


def build_config(policy_type: str, root: Path, repo_id: str, steps: int, output: Path, seed: int = 1000,
                 batch_size: int = 64, log_freq: int | None = None, save_freq: int = 0, device: str = "cpu",
                 policy_overrides: dict | None = None):
    """A `TrainPipelineConfig` for a fresh run (LeRobot's defaults except where ilkit needs otherwise)."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.configs.default import DatasetConfig, WandBConfig
    from lerobot.configs.train import TrainPipelineConfig

    cfg_cls = PreTrainedConfig.get_choice_class(policy_type)
    overrides = dict(policy_overrides or {})
    known = {f.name for f in dataclasses.fields(cfg_cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TrainError(f"the {policy_type} policy has no config field {', '.join(unknown)}")
    try:
        policy = cfg_cls(device=device, push_to_hub=False, **overrides)
    except (TypeError, ValueError) as e:
        raise TrainError(f"bad {policy_type} policy setting: {e}") from None
    return TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=repo_id, root=str(root)),
        policy=policy,
        output_dir=output,
        seed=seed,
        num_workers=0,
        batch_size=batch_size,
        steps=steps,
        log_freq=log_freq if log_freq is not None else max(1, min(200, steps // 10)),
        save_freq=save_freq,
        env_eval_freq=0,
        wandb=WandBConfig(enable=False),
    )


def train(policy_type: str, root: Path, repo_id: str, steps: int, output: Path, *, seed: int = 1000,
          batch_size: int = 64, resume: bool = False, loader: str = "vector", save_freq: int = 0,
          log_freq: int | None = None, device: str = "cpu", policy_overrides: dict | None = None) -> Path:
    """Train (or resume) `policy_type` on the dataset at `root`; returns the last checkpoint's model folder.

    `steps` is the total number of optimiser steps (a resumed run continues up to it).
    """
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.scripts import lerobot_train
    from lerobot.utils.constants import PRETRAINED_MODEL_DIR

    _register_policies()
    if policy_type not in POLICY_TYPES:
        raise TrainError(f"unknown policy {policy_type!r}; choose from {', '.join(POLICY_TYPES)}")
    if loader not in ("vector", "lerobot"):
        raise TrainError(f"unknown loader {loader!r}; choose 'vector' or 'lerobot'")
    root, output = Path(root), Path(output)
    _check_features(policy_type, root, repo_id)
    last = output / "checkpoints" / "last" / PRETRAINED_MODEL_DIR
    argv = [sys.argv[0]]
    if resume:
        config_path = last / "train_config.json"
        if not config_path.is_file():
            raise TrainError(f"nothing to resume: {config_path} does not exist")
        cfg = TrainPipelineConfig.from_pretrained(
            config_path, cli_args=["--resume=true", f"--steps={steps}", f"--dataset.repo_id={repo_id}",
                                   f"--dataset.root={root}", f"--output_dir={output}"])
        if cfg.policy.type != policy_type:
            raise TrainError(f"{output} holds a {cfg.policy.type} run, not {policy_type}")
        argv.append(f"--config_path={config_path}")  # LeRobot's resume reads it from the command line
    else:
        if output.exists():
            raise TrainError(f"output folder {output} already exists; pass --resume to continue it, "
                             "or choose a new --output")
        cfg = build_config(policy_type, root, repo_id, steps, output, seed=seed, batch_size=batch_size,
                           log_freq=log_freq, save_freq=save_freq, device=device,
                           policy_overrides=policy_overrides)

    with ExitStack() as stack:
        stack.enter_context(mock.patch.object(sys, "argv", argv))
        if loader == "vector":
            def datasets(c):
                return TrainingWindows(c.dataset.repo_id, Path(c.dataset.root), c.policy), None
            stack.enter_context(mock.patch.object(lerobot_train, "make_train_eval_datasets", datasets))
        lerobot_train.train(cfg)
    return last
