"""Closed-loop evaluation: metrics on hand-made trajectories, the tracker, `ilkit eval` outputs, dataset
replay, checkpoint and feature errors, and stock `lerobot-eval` on the ilkit env (offline)."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ilkit.cli import main
from ilkit.eval import metrics as M

BIN = Path(sys.executable).parent
DT = 0.1
SHORT = {"duration": 4}  # s


def straight(speeds: np.ndarray) -> np.ndarray:
    """Centre positions along +x driven with the given per-step speeds, starting at the origin."""
    return np.stack([np.concatenate([[0.0], np.cumsum(speeds) * DT]), np.zeros(len(speeds) + 1)], -1)


# ---- metrics ----------------------------------------------------------------------------------------
def test_constant_speed_straight_is_comfortable():
    xy = straight(np.full(50, 10.0))
    assert M.discomfort_share(xy) == 0.0
    passed, maxima = M.comfort_check(M.comfort_signals(xy, np.zeros(len(xy))))
    assert passed and max(maxima.values()) < 1e-9


def test_braking_spike_discomfort_share():
    xy = straight(np.r_[np.full(20, 10.0), np.full(20, 9.0)])  # one step of -10 m/s²
    assert M.discomfort_share(xy) == pytest.approx(1 / (len(xy) - 2))
    passed, maxima = M.comfort_check(M.comfort_signals(xy, np.zeros(len(xy))))
    assert not passed and maxima["lon_acc"] == pytest.approx(5.0)  # central differences halve a one-step spike
    smooth_ok, smooth_max = M.comfort_check(M.comfort_signals(xy, np.zeros(len(xy)), smooth=9))
    assert smooth_max["lon_acc"] < maxima["lon_acc"]


def test_l2_between_parallel_paths_and_common_span():
    a = straight(np.full(30, 8.0))
    b = a + np.array([0.0, 2.0])
    assert M.l2_to_reference(a, b) == pytest.approx(2.0)
    assert M.l2_to_reference(a[:10], b) == pytest.approx(2.0)
    assert math.isnan(M.l2_to_reference(a[:0], b))


def test_confidence_intervals():
    assert M.mean_ci([0.3] * 7) == (pytest.approx(0.3), 0.0)
    assert math.isnan(M.mean_ci([1.0])[1])
    mean, ci = M.mean_ci([0.0, 1.0])
    assert mean == 0.5 and ci == pytest.approx(12.706 * math.sqrt(0.5) / math.sqrt(2))
    assert M.t_quantile_975(200) == pytest.approx(1.972, abs=2e-3)
    agg = M.aggregate_runs([{k: {"mean": 0.2} for k in M.AGGREGATED}] * 3)
    assert agg["collision"] == {"mean": 0.2, "ci95": 0.0, "n": 3}


def test_route_progress():
    assert M.route_progress(np.array([100.0, 80.0, 60.0, np.nan, 70.0]), False) == pytest.approx(0.4)
    assert M.route_progress(np.array([100.0, 120.0]), False) == 0.0
    assert M.route_progress(np.array([100.0, 50.0]), True) == 1.0


# ---- tracker ----------------------------------------------------------------------------------------
def _drive(reference, position, heading, speed, steps):
    from highway_env.vehicle.kinematics import Vehicle

    from ilkit.eval.tracker import track

    veh = Vehicle(None, np.array(position, float), heading, speed)
    for _ in range(steps):
        acc, steer = track(veh.position, veh.heading, veh.speed, reference(veh.position))
        veh.act({"acceleration": float(acc), "steering": float(steer)})
        veh.step(DT)
    return veh


def test_tracker_converges_on_a_straight_line():
    def line(p, k=15, v=10.0):
        return np.stack([p[0] + v * DT * np.arange(1, k + 1), np.zeros(k)], -1)

    veh = _drive(line, [0.0, 3.0], 0.2, 3.0, 200)
    assert abs(veh.position[1]) < 0.05 and abs(veh.heading) < 0.01 and veh.speed == pytest.approx(10.0, abs=0.05)


@pytest.mark.parametrize("with_yaw", [False, True])
def test_tracker_converges_on_a_circle(with_yaw):
    radius, v = 30.0, 8.0

    def circle(p, k=15):
        th = np.arctan2(p[1], p[0]) + v / radius * DT * np.arange(1, k + 1)
        pts = np.stack([radius * np.cos(th), radius * np.sin(th)], -1)
        if not with_yaw:
            return pts
        beta = np.arcsin(2.5 / radius)  # the bicycle's slip angle on this circle
        return np.concatenate([pts, (th + np.pi / 2 - beta)[:, None]], -1)

    veh = _drive(circle, [radius + 2.0, 0.0], np.pi / 2, 5.0, 300)
    assert abs(np.linalg.norm(veh.position) - radius) < 0.1 and veh.speed == pytest.approx(v, abs=0.05)


# ---- closed-loop evaluation --------------------------------------------------------------------------
def _verify_rrd(path: Path) -> None:
    out = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_eval_writes_all_outputs(tmp_path):
    from ilkit.eval.evaluate import EvalRequest, run_eval
    from ilkit.eval.policies import ConstantPolicy, EvalPolicy

    request = EvalRequest("roundabout", tmp_path / "out", episodes=2, seed=3, expert_row=True, config=SHORT,
                          policies=[("coast", EvalPolicy("coast", ConstantPolicy((0.0, 0.0))))])
    result = run_eval(request)
    out = tmp_path / "out"
    data = json.loads((out / "metrics.json").read_text())
    assert {"header", "definitions", "scenes", "reference", "methods"} <= set(data)
    assert data["methods"].keys() == result["methods"].keys()
    assert [s["seed"] for s in data["scenes"]] == [3, 4] and data["reference"] == "expert re-simulated"
    assert list(data["methods"]) == ["expert", "coast"]
    episode = data["methods"]["coast"]["runs"][0]["episodes"][0]
    for key in ("collision", "offroad", "discomfort", "comfort_pass", "comfort_max_jerk", "l2", "success",
                "progress", "latency_ms", "latency_p95_ms", "steps", "outcome"):
        assert key in episode
    assert data["methods"]["expert"]["aggregate"]["l2"]["mean"] == 0.0  # the expert is its own reference
    assert data["methods"]["coast"]["aggregate"]["l2"]["mean"] > 0.0
    table = (out / "results.md").read_text()
    assert ("| Method | Collision % | Off-road % | Discomfort % | L2 m | Success % | Progress % | Latency ms |"
            in table)
    assert "| expert |" in table and "| coast |" in table and " ± " in table
    for png in ("trajectories.png", "metrics.png"):
        blob = (out / png).read_bytes()
        assert blob.startswith(b"\x89PNG") and len(blob) > 5000
    _verify_rrd(out / "rollouts.rrd")
    _check_rollouts_mcap(out / "rollouts.mcap", data)


def _check_rollouts_mcap(path: Path, data: dict) -> None:
    """Foxglove topics per scene and method, one pose per frame (steps + 1), decodable with the mcap readers."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        counts = reader.get_summary().statistics.channel_message_counts
        poses = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=["/roundabout_seed3/coast/ego"]):
            poses[message.log_time] = (decoded.pose.position.x, decoded.pose.position.y)
    for k, scene in enumerate(data["scenes"]):
        name = f"{scene['scenario']}_seed{scene['seed']}"
        assert counts[channels[f"/{name}/map"].id] == 1
        for method, info in data["methods"].items():
            episode = info["runs"][0]["episodes"][k]
            for topic, n in (("ego", episode["steps"] + 1), ("scene", episode["steps"] + 1),
                             ("action", episode["steps"]), ("outcome", 1)):
                assert counts[channels[f"/{name}/{method}/{topic}"].id] == n, (name, method, topic)
    times = sorted(poses)
    assert times[0] == 0 and times[1] == 100_000_000  # 10 Hz from t = 0
    assert all(np.isfinite(p).all() for p in poses.values())


@pytest.fixture(scope="module")
def roundabout_dataset(tmp_path_factory) -> tuple[Path, str]:
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("eval-ds") / "roundabout"
    collect(CollectRequest(["roundabout"], 2, root, "local/roundabout", images=False, config=SHORT, seed=11))
    return root, "local/roundabout"


def test_dataset_replay_uses_the_dataset_scenes(roundabout_dataset, tmp_path, capsys):
    from ilkit.datasets.writer import read_episode_log

    root, _ = roundabout_dataset
    assert main(["eval", "--dataset", str(root), "--expert-row", "--output", str(tmp_path / "o")]) == 0
    data = json.loads((tmp_path / "o" / "metrics.json").read_text())
    log = read_episode_log(root)
    assert [s["seed"] for s in data["scenes"]] == [e["seed"] for e in log]
    assert data["reference"] == "dataset"
    episodes = data["methods"]["expert"]["runs"][0]["episodes"]
    # the expert re-driven on the dataset's scene reproduces the recorded path exactly
    assert all(e["l2"] == 0.0 for e in episodes)
    assert [e["outcome"] for e in episodes] == [e["outcome"] for e in log]
    assert "| expert |" in capsys.readouterr().out


# ---- errors -----------------------------------------------------------------------------------------
def _fails(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_unknown_scenario_lists_choices(tmp_path, capsys):
    err = _fails(["eval", "--env", "moon", "--expert-row", "--output", str(tmp_path)], capsys)
    assert "unknown scenario 'moon'" in err and "roundabout" in err and "intersection" in err


def test_missing_and_incomplete_checkpoints(tmp_path, capsys):
    err = _fails(["eval", "--env", "roundabout", "--policy-path", str(tmp_path / "nope"), "--output",
                  str(tmp_path / "o")], capsys)
    assert "does not exist" in err
    ckpt = tmp_path / "ckpt" / "pretrained_model"
    ckpt.mkdir(parents=True)
    (ckpt / "config.json").write_text(json.dumps({"type": "bc"}))
    err = _fails(["eval", "--env", "roundabout", "--policy-path", str(tmp_path / "ckpt"), "--output",
                  str(tmp_path / "o")], capsys)
    assert "incomplete" in err and "model.safetensors" in err and "policy_preprocessor.json" in err


def test_feature_mismatch_names_missing_features():
    from ilkit.eval.policies import (ConstantPolicy, EvalPolicy, FeatureMismatchError, check_features,
                                     env_features)

    policy = EvalPolicy("p", ConstantPolicy(), input_features={"observation.state": (11,),
                                                               "observation.lidar": (64,)})
    with pytest.raises(FeatureMismatchError, match="observation.lidar") as exc:
        check_features(policy, env_features(), "environment")
    assert "observation.state" not in str(exc.value)
    policy = EvalPolicy("p", ConstantPolicy(), input_features={"observation.state": (12,)})
    with pytest.raises(FeatureMismatchError, match=r"observation.state \(policy \(12,\)"):
        check_features(policy, env_features(), "environment")


# ---- a trained policy: ilkit eval and stock lerobot-eval ----------------------------------------------
@pytest.fixture(scope="module")
def bc_checkpoint(roundabout_dataset, tmp_path_factory) -> Path:
    try:
        from ilkit.policies.train import train
    except ImportError as e:
        pytest.skip(f"BC training is not available yet (ilkit.policies.train: {e})")
    root, repo_id = roundabout_dataset
    out = tmp_path_factory.mktemp("bc") / "run"
    train("bc", root, repo_id, 5, out, batch_size=8)
    return out


def test_eval_of_a_trained_checkpoint(bc_checkpoint, tmp_path, capsys):
    assert main(["eval", "--env", "roundabout", "--episodes", "1", "--set", "duration=2", "--policy-path",
                 str(bc_checkpoint), "--output", str(tmp_path / "o")]) == 0
    data = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert list(data["methods"]) == ["bc"] and data["methods"]["bc"]["runs"][0]["timing"]["steps"] > 0
    capsys.readouterr()


def test_loading_a_checkpoint_leaves_no_temp_files(bc_checkpoint):
    from ilkit.eval.policies import load_policy

    before = set(Path(tempfile.gettempdir()).iterdir())
    assert load_policy(bc_checkpoint).name == "bc"
    assert set(Path(tempfile.gettempdir()).iterdir()) == before


def test_corrupt_checkpoints(bc_checkpoint, tmp_path, capsys):
    good = bc_checkpoint / "checkpoints" / "last" / "pretrained_model"
    bad = tmp_path / "bad"
    shutil.copytree(good, bad)
    (bad / "model.safetensors").write_bytes(b"not a safetensors file")
    err = _fails(["eval", "--env", "roundabout", "--policy-path", str(bad), "--output", str(tmp_path / "o")], capsys)
    assert "cannot be loaded" in err
    shutil.copy(good / "model.safetensors", bad / "model.safetensors")
    cfg = json.loads((bad / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**cfg, "type": "no_such_policy"}))
    err = _fails(["eval", "--env", "roundabout", "--policy-path", str(bad), "--output", str(tmp_path / "o")], capsys)
    assert "'no_such_policy' is not registered" in err and "bc" in err


def test_stock_lerobot_eval_runs_an_ilkit_policy(bc_checkpoint, tmp_path):
    out = tmp_path / "lerobot-eval"
    cmd = [str(BIN / "lerobot-eval"), "--env.discover_packages_path=ilkit.eval", "--env.type=ilkit_highway",
           "--env.task=roundabout", "--env.episode_length=15",
           f"--policy.path={bc_checkpoint / 'checkpoints' / 'last' / 'pretrained_model'}", "--policy.device=cpu",
           "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ})
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def test_waypoint_outputs_are_tracked():
    from ilkit.eval.rollout import to_control

    state = np.array([0, 0, 0, 5, 0, 5, 0, 0, 0, 5, 2], np.float32)
    ahead = np.stack([np.arange(1, 11) * 1.0, np.full(10, 1.0)], -1)  # 10 m/s, 1 m to the right (y down)
    acc, steer = to_control(ahead, state, DT)
    assert acc > 0 and steer > 0
    assert to_control(np.array([0.5, -0.1]), state, DT).tolist() == pytest.approx([0.5, -0.1])
    with pytest.raises(ValueError, match="controls or"):
        to_control(np.zeros(3), state, DT)
