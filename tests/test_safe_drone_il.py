"""The safe drone IL policy (losses on known tensors, residual law, critic label), `ilkit dagger` end to end on
tiny drone and driving runs, and the tiny drone bench."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ilkit.policies.safe_drone_il.configuration_safe_drone_il import SafeDroneILConfig
from ilkit.policies.safe_drone_il.modeling_safe_drone_il import (
    altitude_command, barrier_cost, cvar, expert_residual, final_command, policy_loss, risk_target)

SHORT = {"time_limit_s": 2}  # s: 120 frames at 60 Hz
ILKIT = [sys.executable, "-m", "ilkit.cli"]
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def _batch(v=(0.5, -0.2, 0.0), goal=(3.0, 4.0, 0.1), action=(1.0, 0.0, 0.2)) -> dict[str, torch.Tensor]:
    return {"observation.state": torch.tensor([[0, 0, 1, *v]], dtype=torch.float32),
            "observation.goal_delta": torch.tensor([goal], dtype=torch.float32),
            "observation.patch": torch.full((1, 49), 2.0), "observation.lidar": torch.full((1, 360), 10.0),
            "action": torch.tensor([action], dtype=torch.float32)}


@pytest.fixture(scope="module")
def drone_dataset(tmp_path_factory) -> Path:
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("drone") / "expert"
    collect(CollectRequest(["drone-construction"], 2, root, "local/expert", images=False, config=SHORT))
    return root


def test_cvar_is_the_mean_of_the_worst_alpha_fraction():
    values = torch.arange(1.0, 21.0)[torch.randperm(20)]
    assert cvar(values, 0.1).item() == pytest.approx((20 + 19) / 2)
    assert cvar(values, 0.15).item() == pytest.approx((20 + 19 + 18) / 3)  # k = ceil(0.15 * 20) = 3
    assert cvar(values, 1.0).item() == pytest.approx(values.mean().item())
    assert cvar(torch.tensor([5.0]), 0.1).item() == 5.0  # at least one sample


def test_barrier_is_risk_times_squared_speed_with_the_risk_detached():
    risk = torch.tensor([0.5, 1.0], requires_grad=True)
    command = torch.tensor([[1.0, 0.0, 0.0], [1.0, 2.0, 2.0]], requires_grad=True)
    b = barrier_cost(risk, command)
    assert b.tolist() == pytest.approx([0.5, 9.0])
    b.sum().backward()
    assert risk.grad is None
    assert command.grad.flatten().tolist() == pytest.approx([1.0, 0, 0, 2.0, 4.0, 4.0])  # d/du r ||u||^2 = 2 r u


def test_policy_loss_terms_per_variant():
    residual, target = torch.tensor([[1.0, 0.0], [0.0, 0.0]]), torch.tensor([[0.0, 0.0], [0.0, 2.0]])
    barrier = torch.tensor([1.0, 3.0])
    bc = (1 + 4) / 2
    cfg = {v: SafeDroneILConfig(variant=v) for v in ("bc", "bc_cvar", "bc_cvar_cbf")}
    assert policy_loss(residual, target, barrier, cfg["bc"])[0].item() == pytest.approx(bc)
    assert policy_loss(residual, target, barrier, cfg["bc_cvar"])[0].item() == pytest.approx(bc + 0.05 * 3.0)
    full, terms = policy_loss(residual, target, barrier, cfg["bc_cvar_cbf"])
    assert full.item() == pytest.approx(bc + 0.01 * 2.0 + 0.05 * 3.0)
    assert terms == pytest.approx({"bc_loss": bc, "barrier_mean": 2.0, "barrier_cvar": 3.0})
    with pytest.raises(ValueError, match="variant"):
        SafeDroneILConfig(variant="dagger")


def test_residual_law_and_targets():
    cfg = SafeDroneILConfig()
    batch = _batch()
    u = final_command(batch, torch.tensor([[0.25, 0.5]]), cfg)
    assert u.tolist()[0] == pytest.approx([0.75, 0.3, 0.2])  # v_xy + residual, z = clip(2 * 0.1)
    assert altitude_command(_batch(goal=(0, 0, -1.0)), cfg).item() == pytest.approx(-0.5)  # clipped
    assert expert_residual(batch).tolist()[0] == pytest.approx([0.5, 0.2])


def test_critic_label_from_the_lidar_equals_the_dataset_risk(drone_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/expert", root=drone_dataset)
    cols = ds.hf_dataset.with_format("numpy")[:]
    batch = {"observation.lidar": torch.from_numpy(cols["observation.lidar"])}
    label = risk_target(batch, SafeDroneILConfig()).numpy()
    assert np.allclose(label, cols["risk.score"].reshape(-1), atol=1e-6)
    assert np.allclose(label, np.exp(-2 * cols["risk.d_min"].reshape(-1)), atol=1e-6)


def test_train_select_action_and_stock_lerobot_train(drone_dataset, tmp_path):
    from ilkit.eval.policies import load_policy
    from ilkit.eval.rollout import infer
    from ilkit.policies.train import train

    ckpt = train("safe_drone_il", drone_dataset, "local/expert", 5, tmp_path / "run", batch_size=16,
                 policy_overrides={"variant": "bc_cvar"})
    policy = load_policy(ckpt)
    assert policy.policy.config.variant == "bc_cvar"
    frame = {k: v[0].numpy() for k, v in _batch().items() if k != "action"}
    u = infer(policy, frame, "fly", set(policy.input_features))
    assert u.shape == (3,) and np.all(np.isfinite(u))
    assert u[2] == pytest.approx(0.2)  # the altitude controller, not learned

    out = tmp_path / "stock"
    cmd = [str(LEROBOT_TRAIN), "--policy.type=safe_drone_il", "--dataset.repo_id=local/expert",
           f"--dataset.root={drone_dataset}", "--policy.device=cpu", "--steps=3", "--batch_size=8",
           "--num_workers=0", "--wandb.enable=false", f"--output_dir={out}",
           "--policy.discover_packages_path=ilkit.policies", "--policy.variant=bc"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


def test_train_on_a_driving_dataset_names_the_missing_features(merge_dataset, tmp_path):
    root, _ = merge_dataset
    proc = subprocess.run([*ILKIT, "train", "--policy", "safe_drone_il", "--dataset", str(root), "--steps", "1",
                           "--output", str(tmp_path / "x")], capture_output=True, text=True)
    assert proc.returncode == 2 and "observation.patch" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists()


def _log(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "meta" / "ilkit_episodes.jsonl").read_text().splitlines()]


def test_one_dagger_iteration_end_to_end(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.collectors.pybullet.env import DroneConstructionEnv
    from ilkit.collectors.pybullet.expert import ChompExpert
    from ilkit.policies.dagger import DaggerRequest, dagger

    out = tmp_path / "dagger"
    req = DaggerRequest(["drone-construction"], "safe_drone_il", out, iterations=1, expert_episodes=2,
                        episodes_per_iteration=2, steps=5, batch_size=16, config=SHORT)
    ckpts = dagger(req)
    assert [c.parent.parent.parent.name for c in ckpts] == ["iter-0", "iter-1"]
    log = _log(out / "dataset")
    assert [e["dagger_iteration"] for e in log] == [0, 0, 1, 1]
    assert [e["driver"] == "expert" for e in log] == [True, True, False, False]
    assert len({e["seed"] for e in log}) == 4  # student episodes visit new scenes
    warm = json.loads((ckpts[1] / "train_config.json").read_text())["policy"]["pretrained_path"]
    assert Path(warm) == ckpts[0]

    ds = LeRobotDataset("local/dataset", root=out / "dataset")  # still a valid LeRobot dataset
    assert ds.meta.total_episodes == 4
    student = ds.hf_dataset.with_format("numpy")[:]
    first = int(np.flatnonzero(student["episode_index"] == 2)[0])
    env = DroneConstructionEnv(config=SHORT)
    env.reset(seed=log[2]["seed"])
    expert = ChompExpert()
    expert.reset(env)
    assert np.allclose(student["action"][first], expert.act(env), atol=1e-6)  # the expert's label ...
    executed = student["observation.state"][first + 1, 3:6]
    assert not np.allclose(executed, student["action"][first], atol=1e-3)  # ... not what the student flew

    again = dagger(req)  # re-running continues: nothing new
    assert again == ckpts and len(_log(out / "dataset")) == 4


def test_dagger_runs_on_a_driving_scenario(tmp_path):
    proc = subprocess.run([*ILKIT, "dagger", "--env", "merge", "--policy", "bc", "--iterations", "1",
                           "--output", str(tmp_path / "d"), "--expert-episodes", "1", "--episodes-per-iteration", "1",
                           "--steps", "3", "--batch-size", "8", "--env-set", "duration=3"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = _log(tmp_path / "d" / "dataset")
    assert [(e["dagger_iteration"], e["driver"] == "expert") for e in log] == [(0, True), (1, False)]
    assert "iteration 1:" in proc.stdout


def test_dagger_rejects_bad_requests(tmp_path):
    for args, needle in [(["--env", "moon"], "unknown scenario"), (["--env", "merge", "--policy", "nope"], "unknown policy")]:
        full = ["dagger", "--policy", "bc", "--iterations", "1", "--output", str(tmp_path / "o"), *args]
        proc = subprocess.run([*ILKIT, *full], capture_output=True, text=True)
        assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr


def test_tiny_drone_bench_writes_table_one(tmp_path):
    from ilkit.bench.drone import METHODS, DroneBenchRequest, run_drone_bench

    out = tmp_path / "bench"
    summary = run_drone_bench(DroneBenchRequest(out, "tiny", workers=1, config=SHORT, policy={"lambda2": 0.5}))
    table = (out / "drone_tables.md").read_text()
    for method in METHODS:
        assert method in table
        s = summary["all_seeds"][method]
        assert s["episodes"] == 2 and 0 <= s["success"] <= 1 and math.isfinite(s["min_clearance"])
    assert summary["checkpoints"]["BC + CVaR + CBF"].endswith("iter-0/checkpoints/last/pretrained_model")
    assert (out / "min_clearance.png").stat().st_size > 0
    for method in ("Vanilla BC", "Ours (BC + CVaR + CBF + DAgger)"):  # policy overrides reach every student
        cfg = json.loads((Path(summary["checkpoints"][method]) / "config.json").read_text())
        assert cfg["lambda2"] == 0.5 and cfg["variant"] in ("bc", "bc_cvar_cbf")
    assert summary["policy_overrides"] == {"lambda2": 0.5}
