"""Policies for closed-loop evaluation behind LeRobot's seam: `reset()` at episode start, then
`select_action(batch)` with the current observation only (dataset keys and flat shapes, world frame, batch
dim 1) returning a (1, 2) physical action (acceleration m/s², steering rad), or (1, K, 2|3) world-frame
waypoints that `ilkit.eval.tracker` turns into controls.

- `load_policy(path)`: a LeRobot checkpoint via `PreTrainedPolicy.from_pretrained` and its saved processors.
- `ExpertPolicy`: the privileged collection expert (reads the simulator), for the expert row and tests.
- `ConstantPolicy`: a fixed action, for tests and as a trivial baseline.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from ilkit.datasets.schema import IMAGE_KEY, flatten

CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded: missing files, bad weights, or an unregistered policy type."""


class FeatureMismatchError(ValueError):
    """The policy needs input features that the environment or dataset does not provide."""


@dataclass
class EvalPolicy:
    """What the rollout drives: a LeRobot-style policy plus optional pre/post processors."""

    name: str
    policy: Any  # has reset() and select_action(batch)
    preprocessor: Callable | None = None
    postprocessor: Callable | None = None
    input_features: dict[str, tuple[int, ...]] = field(default_factory=dict)  # empty: takes anything
    path: Path | None = None
    device: str = "cpu"

    @property
    def needs_images(self) -> bool:
        return any(k.startswith("observation.images") for k in self.input_features)


class ExpertPolicy:
    """The privileged expert behind the policy seam. `attach(env)` gives it the simulator (the rollout calls
    it before every episode); it ignores the batch."""

    def __init__(self) -> None:
        from ilkit.collectors.highway.expert import Expert

        self.expert = Expert()
        self.env = None

    def attach(self, env) -> None:
        self.env = env

    def reset(self) -> None:
        self.expert.reset(self.env)

    def select_action(self, batch: dict[str, Any]):
        import torch

        return torch.from_numpy(np.asarray(self.expert.act(self.env), np.float32)[None])


class ConstantPolicy:
    """Always returns `action` (acceleration, steering)."""

    def __init__(self, action: tuple[float, float] = (0.0, 0.0)) -> None:
        self.action = np.asarray(action, dtype=np.float32)

    def reset(self) -> None:
        pass

    def select_action(self, batch: dict[str, Any]):
        import torch

        return torch.from_numpy(self.action[None].copy())


def expert_policy() -> EvalPolicy:
    return EvalPolicy("expert", ExpertPolicy())


# ---- checkpoints ------------------------------------------------------------------------------------
def resolve_checkpoint(path: Path) -> Path:
    """The `pretrained_model` folder of a checkpoint given as that folder, a checkpoint step folder, or a
    training output folder (-> checkpoints/last/pretrained_model)."""
    path = Path(path).expanduser()
    for cand in (path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
        if (cand / CONFIG_FILE).is_file():
            return cand
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}: the path does not exist")
    raise CheckpointError(f"no checkpoint at {path}: no {CONFIG_FILE} in it, its pretrained_model/ or "
                          "checkpoints/last/pretrained_model/")


def register_ilkit_policies() -> None:
    """Import every `ilkit.policies.<method>` package so its config registers with LeRobot."""
    import ilkit.policies as pkg

    for info in pkgutil.iter_modules(pkg.__path__, pkg.__name__ + "."):
        if info.ispkg and not info.name.endswith(".features"):
            importlib.import_module(info.name)


def _check_files(ckpt: Path) -> str:
    missing = [f for f in (CONFIG_FILE, MODEL_FILE, PREPROCESSOR_FILE, POSTPROCESSOR_FILE) if not (ckpt / f).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {ckpt} is incomplete: missing {', '.join(missing)}")
    try:
        policy_type = json.loads((ckpt / CONFIG_FILE).read_text()).get("type")
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {ckpt}: {CONFIG_FILE} is not a JSON object ({e})") from None
    if not policy_type:
        raise CheckpointError(f"checkpoint {ckpt}: {CONFIG_FILE} has no policy 'type'")
    return policy_type


@contextmanager
def _scratch_tempdir() -> Iterator[None]:
    """Point `tempfile` at a folder removed on exit: LeRobot's `PreTrainedConfig.from_pretrained` leaves a
    copy of the config as a temp JSON file on every load."""
    with tempfile.TemporaryDirectory(prefix="ilkit-load-") as scratch:
        previous, tempfile.tempdir = tempfile.tempdir, scratch
        try:
            yield
        finally:
            tempfile.tempdir = previous


def load_policy(path: Path, device: str = "cpu", name: str | None = None) -> EvalPolicy:
    """Load a LeRobot checkpoint (weights strictly matched) with its saved pre/post processors."""
    ckpt = resolve_checkpoint(path)
    policy_type = _check_files(ckpt)
    register_ilkit_policies()
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    known = sorted(PreTrainedConfig.get_known_choices())
    if policy_type not in known:
        raise CheckpointError(f"checkpoint {ckpt}: policy type {policy_type!r} is not registered; "
                              f"known types: {', '.join(known)}")
    try:
        with _scratch_tempdir():
            cfg = PreTrainedConfig.from_pretrained(ckpt)
        cfg.device = device
        policy = get_policy_class(policy_type).from_pretrained(ckpt, config=cfg, strict=True)
        pre, post = make_pre_post_processors(cfg, pretrained_path=str(ckpt),
                                             preprocessor_overrides={"device_processor": {"device": device}})
    except CheckpointError:
        raise
    except Exception as e:  # safetensors, draccus and torch raise many types for a corrupt checkpoint
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"checkpoint {ckpt} cannot be loaded ({type(e).__name__}: {first})") from None
    policy.eval()
    feats = {k: tuple(ft.shape) for k, ft in cfg.input_features.items()}
    return EvalPolicy(name or policy_type, policy, pre, post, feats, ckpt, device)


# ---- observations -----------------------------------------------------------------------------------
def check_features(policy: EvalPolicy, available: dict[str, tuple[int, ...]], source: str) -> None:
    """Raise FeatureMismatchError naming the policy inputs that `available` lacks or shapes differently."""
    missing = sorted(set(policy.input_features) - set(available))
    if missing:
        raise FeatureMismatchError(f"policy {policy.name} needs input features that the {source} lacks: "
                                   f"{', '.join(missing)}")
    wrong = [f"{k} (policy {shape}, {source} {available[k]})" for k, shape in policy.input_features.items()
             if k != IMAGE_KEY and not k.startswith("observation.images") and tuple(available[k]) != tuple(shape)]
    if wrong:
        raise FeatureMismatchError(f"policy {policy.name} expects other shapes than the {source}: {'; '.join(wrong)}")


def env_features(images: bool = True) -> dict[str, tuple[int, ...]]:
    """Flat shapes of the observation features `DrivingEnv` provides (images as CHW, as policies see them)."""
    from ilkit.datasets.schema import driving_features

    out = {}
    for k, ft in driving_features(images=images).items():
        if k.startswith("observation."):
            out[k] = (ft["shape"][2], ft["shape"][0], ft["shape"][1]) if ft["dtype"] in ("video", "image") \
                else tuple(ft["shape"])
    return out


def make_batch(obs: dict[str, np.ndarray], task: str, keys: set[str] | None = None) -> dict[str, Any]:
    """One env observation as a LeRobot batch: flat tensors with a batch dim of 1, images (1, 3, H, W) float
    in [0, 1] as LeRobot's dataset returns them, plus the task string."""
    import torch

    batch: dict[str, Any] = {}
    for k, v in flatten(obs).items():
        if keys is not None and k not in keys:
            continue
        if k.startswith("observation.images"):
            batch[k] = torch.from_numpy(np.ascontiguousarray(v.transpose(2, 0, 1))).float().div_(255.0)[None]
        else:
            batch[k] = torch.from_numpy(np.ascontiguousarray(v))[None]
    batch["task"] = [task]
    return batch


__all__ = ["CheckpointError", "ConstantPolicy", "EvalPolicy", "ExpertPolicy", "FeatureMismatchError", "check_features",
           "env_features", "expert_policy", "load_policy", "make_batch", "resolve_checkpoint"]
