"""CCIL: frame transform, masks, loss terms, LQR, ablation switches, training through ilkit and stock LeRobot,
and closed-loop evaluation."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import SHORT

REPO = "local/ccil"
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
TINY = dict(n_history_tokens=3, token_stride=2, horizon=5, d_model=32, n_heads=4, dim_feedforward=32,
            map_layers=1, global_layers=1, temporal_layers=1)
TINY_CLI = [f"--set={k}={v}" for k, v in TINY.items()]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("ccil") / "ds"
    collect(CollectRequest(["roundabout"], 2, root, REPO, images=False, config=SHORT))
    return root


def _policy(root: Path, **overrides):
    """A fresh tiny CCIL policy and a batch of 8 from ilkit's fast loader."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from ilkit.policies.ccil import CCILConfig
    from ilkit.policies.features.windows import VectorWindows

    meta = LeRobotDatasetMetadata(REPO, root=root)
    cfg = CCILConfig(device="cpu", **{**TINY, **overrides})
    policy = make_policy(cfg, ds_meta=meta)
    delta_timestamps, keys = cfg.vector_windows(meta.fps)
    windows = VectorWindows(REPO, root, delta_timestamps, keys=keys)
    batch = {k: torch.from_numpy(v) for k, v in windows.get_batch(np.arange(0, 40, 5)).items()}
    return policy, batch


# ---- frame ------------------------------------------------------------------------------------------
def _state(xy, heading=0.0):
    s = torch.zeros(*xy.shape[:-1], 11, dtype=torch.float64)
    s[..., 0:2], s[..., 2] = xy, heading
    return s


def test_goal_frame_axes_point_at_the_goal():
    from ilkit.policies.ccil import CCILConfig
    from ilkit.policies.ccil.modeling_ccil import token_frames
    from ilkit.policies.features.frames import to_frame

    cfg = CCILConfig(device="cpu")
    ego = torch.tensor([[10.0, -4.0], [-3.0, 7.0]], dtype=torch.float64)
    goal = torch.tensor([[13.0, 0.0], [-3.0, -13.0]], dtype=torch.float64)
    frame = token_frames(_state(ego, heading=1.0), goal, cfg, training=False)
    assert torch.equal(frame.origin, ego)  # no noise at inference
    gxy, _, _ = to_frame(goal, None, frame)
    assert torch.allclose(gxy, torch.tensor([[5.0, 0.0], [20.0, 0.0]], dtype=torch.float64), atol=1e-9)
    assert torch.allclose(frame.heading, torch.tensor([math.atan2(4, 3), -math.pi / 2], dtype=torch.float64))


def test_perturbation_statistics():
    from ilkit.policies.ccil import CCILConfig
    from ilkit.policies.ccil.modeling_ccil import token_frames
    from ilkit.policies.features.frames import to_frame

    torch.manual_seed(0)
    n, H = 20000, 3
    ego = torch.zeros(n, H, 2, dtype=torch.float64) + torch.tensor([50.0, -20.0], dtype=torch.float64)
    goal = ego + torch.tensor([100.0, 0.0], dtype=torch.float64)
    for sigma in (1.0, 2.0):
        frame = token_frames(_state(ego), goal, CCILConfig(device="cpu", sigma=sigma), training=True)
        eps = (frame.origin - ego).reshape(-1, 2)
        assert eps.mean(0).abs().max() < 0.05 * sigma
        assert torch.allclose(eps.std(0), torch.full((2,), sigma, dtype=torch.float64), rtol=0.03)
        corr = torch.corrcoef(torch.stack([(frame.origin - ego)[:, 0, 0], (frame.origin - ego)[:, 1, 0]]))[0, 1]
        assert abs(corr) < 0.05  # independent noise per token
        gxy, _, _ = to_frame(goal, None, frame)  # the x-axis still points at the goal from the noisy origin
        assert gxy[..., 1].abs().max() < 1e-9 and (gxy[..., 0] > 0).all()
    assert torch.equal(token_frames(_state(ego), goal, CCILConfig(device="cpu", sigma=0.0), True).origin, ego)

    ego_cfg = CCILConfig(device="cpu", frame="ego", sigma=0.0)
    frame = token_frames(_state(ego, heading=0.5), goal, ego_cfg, training=True)
    noise = frame.heading - 0.5
    assert noise.abs().max() <= math.pi / 3 + 1e-9 and noise.abs().max() > 0.95 * math.pi / 3
    assert abs(noise.std().item() - (math.pi / 3) / math.sqrt(3)) < 0.02  # U(-a, a) has std a / sqrt(3)
    assert torch.equal(token_frames(_state(ego, 0.5), goal, ego_cfg, False).heading,
                       torch.full((n, H), 0.5, dtype=torch.float64))


def test_future_targets_in_each_tokens_frame():
    from ilkit.policies.ccil import CCILConfig
    from ilkit.policies.ccil.modeling_ccil import future_targets, token_frames

    cfg = CCILConfig(device="cpu", n_history_tokens=3, token_stride=2, horizon=4)
    S = len(cfg.observation_delta_indices)
    assert cfg.observation_delta_indices == list(range(-4, 5)) and cfg.token_offsets == [-4, -2, 0]
    t = torch.arange(S, dtype=torch.float64)
    state = _state(torch.stack([2.0 * t, torch.zeros(S, dtype=torch.float64)], -1))[None]  # 2 m/frame along +x
    pad = torch.zeros(1, S, dtype=torch.bool)
    pad[0, :1] = True  # the oldest frame is before the episode start
    pad[0, -2:] = True  # the last two frames are past its end
    goal = torch.tensor([[[1000.0, 0.0]] * 3], dtype=torch.float64)
    frames = token_frames(state[:, [0, 2, 4]], goal, cfg, training=False)
    target, valid = future_targets(state.float(), pad, frames, cfg)
    assert target.shape == (1, 3, 4, 3)
    expected = torch.tensor([2.0, 4.0, 6.0, 8.0])
    assert torch.allclose(target[0, 1, :, 0], expected) and torch.allclose(target[0, 2, :, 0], expected)
    assert target[..., 1:].abs().max() < 1e-6
    assert not valid[0, 0].any()  # a padded token has no targets
    assert valid[0, 1].all() and valid[0, 2].tolist() == [True, True, False, False]


# ---- masks ------------------------------------------------------------------------------------------
def test_masks(dataset):
    policy, batch = _policy(dataset, dropout=0.0)
    policy.eval()
    model = policy.model
    d = policy.config.d_model
    z = torch.randn(2, 3, d)
    pad = torch.tensor([[True, False, False], [False, False, False]])
    out = model.predict(z, pad)
    assert torch.isfinite(out).all()
    z2 = z.clone()
    z2[0, 0] += 100.0  # a padded token cannot change any valid token's prediction
    assert torch.allclose(model.predict(z2, pad)[0, 1:], out[0, 1:], atol=1e-5)
    z3 = z.clone()
    z3[:, 2] += 100.0  # causal: the current token cannot change past tokens' predictions
    assert torch.allclose(model.predict(z3, pad)[:, :2], out[:, :2], atol=1e-5)
    assert not torch.allclose(model.predict(z3, pad)[:, 2], out[:, 2])

    from ilkit.policies.ccil.modeling_ccil import frame_inputs, token_context, token_frames

    ctx = {k: v[:, -1] for k, v in token_context(batch, policy.config).items()}
    state = batch["observation.state"][:, policy.config.token_offsets[-1] - policy.config.token_offsets[0]]
    frame = token_frames(state, ctx["observation.goal"], policy.config, training=False)
    x = frame_inputs(ctx, frame, policy.config)
    assert x["lanes"].shape[-1] == 13 and x["agents"].shape[-1] == 9 * policy.config.agent_history
    ref = model.encode_frames(x)
    y = {k: v.clone() for k, v in x.items()}
    y["agents"][~y["agents_valid"]] = 123.0  # masked (absent) agents and lane vectors are ignored
    y["lanes"][~y["lanes_valid"]] = -55.0
    assert (~x["agents_valid"]).any() and (~x["lanes_valid"]).any()
    assert torch.allclose(model.encode_frames(y), ref, atol=1e-5)


# ---- loss -------------------------------------------------------------------------------------------
def test_loss_terms():
    from ilkit.policies.ccil import ccil_loss

    target = torch.zeros(1, 2, 2, 3)
    pred = torch.zeros(1, 2, 2, 3)
    pred[0, 1, 0] = torch.tensor([3.0, 0.0, 0.0])  # current token, step 1: L1 mean over (x, y, yaw) = 1
    pred[0, 1, 1] = torch.tensor([0.0, 0.0, 2 * math.pi])  # a full turn of yaw error is no error
    pred[0, 0, 0] = torch.tensor([0.0, 6.0, 0.0])  # past token: 2
    pred[0, 0, 1] = torch.tensor([9.0, 9.0, 9.0])  # invalid target: ignored
    valid = torch.tensor([[[True, False], [True, True]]])
    loss, main, aux = ccil_loss(pred, target, valid, aux_weight=0.3)
    assert main.item() == pytest.approx(0.5) and aux.item() == pytest.approx(2.0)
    assert loss.item() == pytest.approx(0.5 + 0.3 * 2.0)
    loss0, _, _ = ccil_loss(pred, target, valid, aux_weight=0.0)
    assert loss0.item() == pytest.approx(0.5)
    only_last, _, aux1 = ccil_loss(pred[:, 1:], target, valid, aux_weight=0.3)  # the MLP ablation
    assert only_last.item() == pytest.approx(0.5) and aux1.item() == 0.0


def test_regularisation_is_adamw_weight_decay():
    from ilkit.policies.ccil import CCILConfig

    assert CCILConfig(device="cpu").get_optimizer_preset().weight_decay == 1e-4
    assert CCILConfig(device="cpu", optimizer_weight_decay=0.0).get_optimizer_preset().weight_decay == 0.0


# ---- LQR --------------------------------------------------------------------------------------------
def test_lqr_hand_solvable_one_step():
    """T = 1, start at rest, target x = 1: J = (dt^3 u - 1)^2 + w_a (dt u)^2 + w_j u^2 (the velocity is not
    penalised), so u* = dt^3 / (dt^6 + w_a dt^2 + w_j)."""
    from ilkit.policies.ccil.lqr import LQRWeights, lqr_smooth

    dt, w = 0.1, LQRWeights()
    s = lqr_smooth(np.array([[1.0, 0.0, 0.0]]), np.zeros(9), dt, w)
    u = dt**3 / (dt**6 + w.w_acc * dt**2 + w.w_jerk)
    assert s[0, 0] == pytest.approx(dt**3 * u) and s[0, 3] == pytest.approx(dt**2 * u)
    assert s[0, 6] == pytest.approx(dt * u)
    assert np.abs(s[0, [1, 2, 4, 5, 7, 8]]).max() < 1e-12


def test_lqr_exact_on_a_feasible_straight_line():
    """Targets a constant-velocity line from x0 reaches with zero cost: the optimum reproduces them exactly."""
    from ilkit.policies.ccil.lqr import lqr_smooth

    v, T = 8.0, 15
    t = np.arange(1, T + 1) * 0.1
    targets = np.stack([3.0 + v * t, np.full(T, -1.0), np.full(T, 0.2)], -1)
    x0 = np.array([3.0, -1.0, 0.2, v, 0.0, 0.0, 0.0, 0.0, 0.0])
    s = lqr_smooth(targets, x0)
    assert np.allclose(s[:, :3], targets, atol=1e-9) and np.allclose(s[:, 3], v)


def test_lqr_matches_dense_least_squares():
    from ilkit.policies.ccil.lqr import LQRWeights, lqr_costs, lqr_matrices, lqr_smooth

    rng = np.random.default_rng(0)
    T, dt = 6, 0.1
    targets, x0 = rng.normal(size=(3, T, 3)), rng.normal(size=(3, 9))
    smooth = lqr_smooth(targets, x0, dt)
    A, B = lqr_matrices(dt)
    Q, R = lqr_costs(LQRWeights())
    for b in range(3):
        Phi, c = np.zeros((T * 9, T * 3)), np.zeros(T * 9)
        for t in range(1, T + 1):
            c[(t - 1) * 9:t * 9] = np.linalg.matrix_power(A, t) @ x0[b]
            for k in range(t):
                Phi[(t - 1) * 9:t * 9, k * 3:(k + 1) * 3] = np.linalg.matrix_power(A, t - 1 - k) @ B
        ref = np.zeros((T, 9))
        ref[:, :3] = targets[b]
        Qb, Rb = np.kron(np.eye(T), Q), np.kron(np.eye(T), R)
        u = np.linalg.solve(Phi.T @ Qb @ Phi + Rb, Phi.T @ Qb @ (ref.ravel() - c))
        assert np.allclose((c + Phi @ u).reshape(T, 9), smooth[b], atol=1e-9)
    with pytest.raises(ValueError):
        lqr_smooth(targets, x0[:2])


def test_lqr_initial_state_from_finite_differences():
    """x0 differences the last 3 positions: exact for constant acceleration, and it ignores the simulator's
    velocity field (which points along the heading, not along the slip-affected motion)."""
    from ilkit.policies.ccil.modeling_ccil import lqr_initial_state
    from ilkit.policies.features.frames import Frame

    dt, v, a = 0.1, np.array([8.0, 1.0]), np.array([0.5, -2.0])
    t = np.array([-2 * dt, -dt, 0.0])
    states = np.zeros((3, 11))
    states[:, 0:2] = np.array([10.0, 5.0]) + v * t[:, None] + 0.5 * a * t[:, None] ** 2
    states[:, 2] = 0.3 + 0.4 * t  # yaw rate 0.4 rad/s
    states[:, 3:5] = [100.0, 100.0]  # a wrong velocity field must not be used
    frame = Frame(states[-1, 0:2], np.float64(0.3))
    x0 = lqr_initial_state(states, frame, dt)
    c, s = np.cos(-0.3), np.sin(-0.3)
    rot = np.array([[c, -s], [s, c]])
    assert np.allclose(x0[0:3], [0.0, 0.0, 0.0], atol=1e-12)
    assert np.allclose(x0[3:5], rot @ v) and x0[5] == pytest.approx(0.4)
    assert np.allclose(x0[6:8], rot @ a) and abs(x0[8]) < 1e-9
    first = lqr_initial_state(states[-1:], frame, dt)  # episode start: the simulator's velocity, no acceleration
    assert np.allclose(first[3:5], rot @ [100.0, 100.0]) and np.allclose(first[6:9], 0.0)


# ---- ablations, training, evaluation ----------------------------------------------------------------
@pytest.mark.parametrize("overrides", [
    {}, {"ego_input": True}, {"ego_input": True, "ego_dropout": 0.5}, {"frame": "ego"}, {"sigma": 0.0},
    {"temporal": "mlp"}, {"aux_weight": 0.0}, {"map_encoder": "flat"},
])
def test_ablation_variants_train(dataset, overrides):
    torch.manual_seed(0)
    policy, batch = _policy(dataset, **overrides)
    loss, info = policy.forward(batch)
    loss.backward()
    assert torch.isfinite(loss) and all(p.grad is not None for p in policy.parameters())
    assert info["aux_l1"] == 0.0 if overrides.get("temporal") == "mlp" else info["aux_l1"] > 0
    policy.eval()
    policy.config.sigma = 0.0
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    first = policy.forward(batch)[0].item()
    for _ in range(40):
        opt.zero_grad()
        loss = policy.forward(batch)[0]
        loss.backward()
        opt.step()
    assert loss.item() < 0.6 * first


def test_spec_size_parameter_count():
    from ilkit.policies.ccil import CCILConfig, CCILPolicy
    from lerobot.configs import FeatureType, PolicyFeature

    from ilkit.datasets.schema import driving_features

    feats = {k: PolicyFeature(type=FeatureType.STATE, shape=tuple(v["shape"]))
             for k, v in driving_features(images=False).items() if k.startswith("observation.")}
    cfg = CCILConfig(device="cpu", input_features=feats,
                     output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(2,))})
    n = sum(p.numel() for p in CCILPolicy(cfg).parameters())
    assert 1.0e6 < n < 1.6e6  # the paper's model has 1.5 M (ours has no polygon encoder: no crosswalks)


def test_closed_loop_waypoints_start_at_the_true_ego(dataset):
    from ilkit.collectors.highway.env import DrivingEnv
    from ilkit.datasets.schema import flatten

    for use_lqr in (True, False):
        policy, _ = _policy(dataset, use_lqr=use_lqr)
        policy.eval()
        env = DrivingEnv("roundabout", images=False, config=SHORT)
        obs, _ = env.reset(seed=3)
        policy.reset()
        for step in range(6):
            batch = {k: torch.from_numpy(np.asarray(v))[None] for k, v in flatten(obs).items()}
            wp = policy.select_action(batch)
            assert wp.shape == (1, policy.config.horizon, 3) and torch.isfinite(wp).all()
            assert len(policy._embeddings) == min(step + 1, 5)
            if use_lqr:  # the smoothed trajectory starts from the true ego state: one step ahead of it
                state = obs["observation.state"]
                gap = np.linalg.norm(wp[0, 0, :2].numpy() - (state[:2] + 0.1 * state[3:5]))
                assert gap < 1.0
            obs, *_ = env.step(np.array([0.0, 0.0], np.float32))
        env.close()


def test_cli_train_eval_and_bad_settings(dataset, tmp_path, capsys):
    import json

    from ilkit.cli import main

    out = tmp_path / "run"
    assert main(["train", "--policy", "ccil", "--dataset", str(dataset), "--steps", "5", "--batch-size", "4",
                 "--output", str(out), *TINY_CLI, "--set", "sigma=1"]) == 0
    assert "parameters" in capsys.readouterr().out
    cfg = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert cfg["type"] == "ccil" and cfg["sigma"] == 1 and cfg["n_history_tokens"] == 3
    with pytest.raises(SystemExit) as e:
        main(["train", "--policy", "ccil", "--dataset", str(dataset), "--steps", "5", "--output",
              str(tmp_path / "bad"), "--set", "temporal=lstm"])
    assert e.value.code == 2 and "temporal" in capsys.readouterr().err
    evald = tmp_path / "eval"
    assert main(["eval", "--policy-path", f"ccil={out}", "--env", "roundabout", "--episodes", "1",
                 "--output", str(evald), "--set", "duration=2"]) == 0
    metrics = json.loads((evald / "metrics.json").read_text())
    assert "ccil" in json.dumps(metrics) and (evald / "rollouts.rrd").is_file()


def test_stock_lerobot_train(dataset, tmp_path):
    out = tmp_path / "stock"
    cmd = [str(LEROBOT_TRAIN), "--policy.type=ccil", f"--dataset.repo_id={REPO}", f"--dataset.root={dataset}",
           "--policy.device=cpu", "--steps=3", "--batch_size=2", "--num_workers=0", "--wandb.enable=false",
           f"--output_dir={out}", "--policy.discover_packages_path=ilkit.policies",
           *[f"--policy.{k}={v}" for k, v in TINY.items()]]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy(), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
