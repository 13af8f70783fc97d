"""BC and BC-perturb as LeRobot policy plugins: registration, training, round trip, closed loop, CLI, stock
lerobot-train."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import SHORT

REPO = "local/bc"
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("bc") / "ds"
    collect(CollectRequest(["roundabout"], 2, root, REPO, images=False, config=SHORT))
    return root


def _policy(policy_type: str, root: Path):
    """A fresh policy, its processors and a preprocessed batch of 16 from ilkit's fast loader."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import ilkit.policies.bc  # noqa: F401
    import ilkit.policies.bc_perturb  # noqa: F401
    from ilkit.policies.features.windows import VectorWindows

    meta = LeRobotDatasetMetadata(REPO, root=root)
    cfg = PreTrainedConfig.get_choice_class(policy_type)(device="cpu")
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    delta_timestamps, keys = cfg.vector_windows(meta.fps)
    windows = VectorWindows(REPO, root, delta_timestamps, keys=keys)
    batch = pre({k: torch.from_numpy(v) for k, v in windows.get_batch(np.arange(16)).items()})
    return policy, pre, post, batch


def test_registration():
    from lerobot.configs import PreTrainedConfig

    import ilkit.policies.bc
    import ilkit.policies.bc_perturb

    assert PreTrainedConfig.get_choice_class("bc") is ilkit.policies.bc.BCConfig
    assert PreTrainedConfig.get_choice_class("bc_perturb") is ilkit.policies.bc_perturb.BCPerturbConfig
    cfg = ilkit.policies.bc.BCConfig(device="cpu")
    assert cfg.push_to_hub is False
    assert cfg.observation_delta_indices == [-4, -3, -2, -1, 0] and cfg.action_delta_indices == [0]


@pytest.mark.parametrize("policy_type", ["bc", "bc_perturb"])
def test_forward_backward_and_loss_decreases(dataset, policy_type):
    torch.manual_seed(0)
    policy, _, _, batch = _policy(policy_type, dataset)
    assert "observation.agents_id" not in policy.config.input_features
    loss, info = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and all(p.grad is not None for p in policy.parameters())
    policy.eval()  # fixed batch: no perturbation sampling, so the loss must fall
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    first = policy.forward(batch)[0].item()
    for _ in range(50):
        opt.zero_grad()
        loss = policy.forward(batch)[0]
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_perturb_batch_recipe(dataset):
    from ilkit.policies.bc_perturb import BCPerturbConfig, perturb_batch

    policy, _, _, batch = _policy("bc_perturb", dataset)
    cfg = BCPerturbConfig(device="cpu", perturb_prob=1.0, heading_sigma=0.0)
    new, chosen = perturb_batch(batch, cfg, policy.action_mean, policy.action_std, torch.Generator().manual_seed(0))
    assert chosen.all()
    s0, s1 = batch["observation.state"], new["observation.state"]
    assert torch.allclose(s1[:, 0], s0[:, 0])  # the oldest history frame stays on the recorded path
    shift = s1[:, -1, :2] - s0[:, -1, :2]
    right = torch.stack([-s0[:, -1, 2].sin(), s0[:, -1, 2].cos()], -1)
    lateral = (shift * right).sum(-1)
    assert lateral.abs().max() > 0.1 and lateral.abs().max() <= cfg.lateral_max + 1e-5
    steer = lambda a: a[:, 0, 1] * policy.action_std[1] + policy.action_mean[1]  # noqa: E731
    change = steer(new["action"]) - steer(batch["action"])
    unclipped = steer(new["action"]).abs() < cfg.steering_limit - 1e-4
    # displaced to the right (lateral > 0) -> steer left (negative), and vice versa
    assert (torch.sign(change[unclipped]) == -torch.sign(lateral[unclipped])).all()
    assert torch.equal(new["action"][..., 0], batch["action"][..., 0])


def test_save_load_round_trip(dataset, tmp_path):
    from ilkit.policies.bc import BCPolicy
    from ilkit.policies.bc_perturb import BCPerturbPolicy

    for policy_type, cls in (("bc", BCPolicy), ("bc_perturb", BCPerturbPolicy)):
        policy, _, _, batch = _policy(policy_type, dataset)
        policy.eval()
        policy.save_pretrained(tmp_path / policy_type)
        loaded = cls.from_pretrained(tmp_path / policy_type)
        assert torch.equal(policy.predict(batch), loaded.predict(batch))
        if policy_type == "bc_perturb":
            assert torch.equal(policy.action_std, loaded.action_std)


def test_select_action_closed_loop(dataset):
    from ilkit.collectors.highway.env import DrivingEnv
    from ilkit.datasets.schema import flatten

    policy, pre, post, _ = _policy("bc", dataset)
    env = DrivingEnv("roundabout", images=False, config=SHORT)
    obs, _ = env.reset(seed=3)
    policy.reset()
    for _ in range(5):
        batch = pre({k: torch.from_numpy(np.asarray(v))[None] for k, v in flatten(obs).items()})
        action = post(policy.select_action(batch))
        assert action.shape == (1, 2) and torch.isfinite(action).all()
        assert len(policy._states) == policy.config.n_obs_steps
        obs, _, terminated, truncated, _ = env.step(action[0].numpy())
        if terminated or truncated:
            break
    policy.reset()
    assert not policy._states


@pytest.mark.parametrize("policy_type", ["bc", "bc_perturb"])
def test_cli_train_and_resume(dataset, tmp_path, capsys, policy_type):
    from ilkit.cli import main

    out = tmp_path / "run"
    assert main(["train", "--policy", policy_type, "--dataset", str(dataset), "--steps", "20", "--output", str(out),
                 "--batch-size", "8"]) == 0
    model = out / "checkpoints" / "last" / "pretrained_model"
    names = {p.name for p in model.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json"} <= names
    assert any(n.startswith("policy_preprocessor") for n in names)
    assert any(n.startswith("policy_postprocessor") for n in names)
    with pytest.raises(SystemExit) as e:  # output exists without --resume
        main(["train", "--policy", policy_type, "--dataset", str(dataset), "--steps", "20", "--output", str(out)])
    assert e.value.code == 2 and "--resume" in capsys.readouterr().err
    assert main(["train", "--policy", policy_type, "--dataset", str(dataset), "--steps", "30", "--output", str(out),
                 "--resume"]) == 0
    assert (out / "checkpoints" / "000030").is_dir()
    assert (out / "checkpoints" / "last").resolve().name == "000030"


def test_missing_features_error(tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.cli import main

    root = tmp_path / "thin"
    features = {"observation.state": {"dtype": "float32", "shape": (11,), "names": None},
                "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = LeRobotDataset.create("local/thin", fps=10, features=features, root=root, use_videos=False)
    for _ in range(3):
        ds.add_frame({"observation.state": np.zeros(11, np.float32), "action": np.zeros(2, np.float32),
                      "task": "t"})
    ds.save_episode()
    ds.finalize()
    with pytest.raises(SystemExit) as e:
        main(["train", "--policy", "bc", "--dataset", str(root), "--steps", "2", "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "observation.agents" in err and "observation.command" in err


@pytest.mark.parametrize("policy_type", ["bc", "bc_perturb"])
def test_stock_lerobot_train(dataset, tmp_path, policy_type):
    out = tmp_path / "stock"
    cmd = [str(LEROBOT_TRAIN), f"--policy.type={policy_type}", f"--dataset.repo_id={REPO}", f"--dataset.root={dataset}",
           "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=10", "--batch_size=4", "--num_workers=0",
           "--wandb.enable=false", f"--output_dir={out}", "--policy.discover_packages_path=ilkit.policies"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert (model / "model.safetensors").is_file() and (model / "config.json").is_file()
    shutil.rmtree(out)
