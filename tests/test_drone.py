"""The drone construction site (PyBullet): `ilkit viz` of a drone dataset, the stock LeRobot env, the
site, sensors and env rules against hand-placed geometry, and the CLI's scenario errors (offline)."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from ilkit.cli import main

BIN = Path(sys.executable).parent
SHORT = {"time_limit_s": 2}  # s: 120 frames at 60 Hz


@pytest.fixture(scope="module")
def drone_dataset(tmp_path_factory) -> tuple[Path, str]:
    """2 short drone episodes without images, collected once for this module."""
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("drone-ds") / "drone"
    collect(CollectRequest(["drone-construction"], 2, root, "local/drone", images=False, config=SHORT, seed=3))
    return root, "local/drone"


# ---- ilkit viz ----------------------------------------------------------------------------------------
def _chunks(rrd: Path) -> dict[str, dict]:
    """Per entity path: rows, whether all its chunks are static, its timelines, and its chunks."""
    from rerun.experimental import RrdReader

    out: dict[str, dict] = defaultdict(lambda: {"rows": 0, "static": True, "timelines": set(), "chunks": []})
    for c in RrdReader(rrd).store().stream().to_chunks():
        e = out[c.entity_path]
        e["rows"] += c.num_rows
        e["static"] &= c.is_static
        e["timelines"].update(c.timeline_names)
        e["chunks"].append(c)
    return dict(out)


def test_viz_save_of_a_drone_episode(drone_dataset, tmp_path, capsys):
    from ilkit.collectors.pybullet.drone import DIRECTIONS, LIDAR_RANGE
    from ilkit.collectors.pybullet.site import generate_site
    from ilkit.datasets.writer import read_episode_log
    from ilkit.eval.drone_viz import is_drone_dataset

    root, _ = drone_dataset
    assert is_drone_dataset(root)
    rrd = tmp_path / "drone1.rrd"
    assert main(["viz", str(root), "--episode", "1", "--save", str(rrd)]) == 0
    assert f"wrote {rrd}" in capsys.readouterr().out
    verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            timeout=60)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    entry = read_episode_log(root)[1]
    frames = entry["length"]
    chunks = _chunks(rrd)

    # the site: one static mesh, exactly the episode's generate_site(seed) vertices and triangles
    site = chunks["/world/site"]
    assert site["static"] and site["rows"] == 1 and not site["timelines"]
    batch = site["chunks"][0].to_record_batch()
    layout = generate_site(entry["seed"])
    positions = np.asarray(batch.column("Mesh3D:vertex_positions").to_pylist()[0])
    triangles = np.asarray(batch.column("Mesh3D:triangle_indices").to_pylist()[0])
    assert positions.shape == layout.vertices.shape and np.allclose(positions, layout.vertices, atol=1e-5)
    assert np.array_equal(triangles.ravel(), layout.indices)
    for static in ("/world/ground", "/world/goal", "/world/start"):
        assert chunks[static]["static"], static

    # per-frame entities, one row per frame on the frame and time timelines
    for path in ("/world/drone", "/world/lidar", "/world/patch", "/plots/risk/score", "/plots/risk/d_min",
                 "/plots/speed", "/plots/command/vx", "/plots/command/vy", "/plots/command/vz",
                 "/plots/goal_distance"):
        assert path in chunks, path
        assert not chunks[path]["static"] and chunks[path]["rows"] == frames, path
        assert {"frame", "time"} <= chunks[path]["timelines"], path
    path_rows = sum(v["rows"] for k, v in chunks.items() if k.startswith("/world/path/"))
    assert path_rows == frames and "/world/path/1" in chunks  # 120 frames: two growing strips

    # the first frame's LiDAR points are the dataset's returns, starting at the drone position
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/drone", root=root, episodes=[1])
    state, lidar = (ds.hf_dataset.with_format("numpy")[0][k] for k in ("observation.state", "observation.lidar"))
    first = min(chunks["/world/lidar"]["chunks"], key=lambda c: c.to_record_batch().column("frame")[0].as_py())
    points = np.asarray(first.to_record_batch().column("Points3D:positions").to_pylist()[0])
    hit = lidar < LIDAR_RANGE
    assert np.allclose(points, state[:3] + DIRECTIONS[hit] * lidar[hit, None], atol=1e-4)


def test_viz_drone_episode_out_of_range(drone_dataset, capsys):
    with pytest.raises(SystemExit) as e:
        main(["viz", str(drone_dataset[0]), "--episode", "7", "--save", "unused.rrd"])
    assert e.value.code == 2 and "out of range" in capsys.readouterr().err


# ---- stock LeRobot env (lerobot-eval --env.type=ilkit_drone) ---------------------------------------------
def _dataset_observation_shapes(images: bool = False) -> dict[str, tuple[int, ...]]:
    from ilkit.collectors.pybullet.collector import features

    out = {}
    for k, ft in features(images=images).items():
        if k.startswith("observation.images."):
            h, w, c = ft["shape"]
            out[k] = (c, h, w)  # LeRobot hands images to policies channel-first
        elif k.startswith("observation."):
            out[k] = tuple(ft["shape"])
    return out


def test_lerobot_factory_builds_the_drone_env_with_dataset_features():
    import torch
    from lerobot.envs.factory import make_env, make_env_config
    from lerobot.envs.utils import preprocess_observation

    import ilkit.eval.lerobot_drone_env as lde
    from ilkit.collectors.pybullet.collector import observation_frame
    from ilkit.collectors.pybullet.env import DroneConstructionEnv

    cfg = make_env_config(lde.ENV_TYPE, episode_length=40)
    assert isinstance(cfg, lde.IlkitDroneEnvConfig) and cfg.gym_id == "ilkit/drone-construction"
    vec = make_env(cfg, n_envs=1)[lde.ENV_TYPE][0]
    try:
        assert vec.call("_max_episode_steps")[0] == 40
        assert vec.call("task_description")[0].startswith("fly the drone")
        obs, info = vec.reset(seed=[5])
        assert "is_success" in info
        batch = preprocess_observation(obs)
        shapes = _dataset_observation_shapes()
        assert {k: tuple(v.shape[1:]) for k, v in batch.items()} == shapes
        assert all(v.dtype == torch.float32 and v.shape[0] == 1 for v in batch.values())
        # the same values the dataset stores for this scene
        ref = DroneConstructionEnv()
        try:
            frame = observation_frame(ref.reset(seed=5)[0])
        finally:
            ref.close()
        for k in shapes:
            assert np.array_equal(batch[k][0].numpy(), np.asarray(frame[k], np.float32)), k
        u = np.array([[0.6, -0.3, 0.0]], np.float32)
        for _ in range(3):
            obs, reward, terminated, truncated, info = vec.step(u)
            assert "is_success" in info and info["is_success"].shape == (1,)
        assert not terminated[0] or info["collision"][0]
        assert np.allclose(obs["agent_pos"][0, 3:], u[0]) and np.allclose(obs["agent_pos"][0, :3],
                                                                           frame["observation.state"][:3] + 3 * u[0] / 60,
                                                                           atol=1e-5)
        assert {k: v.shape[1:] for k, v in preprocess_observation(obs).items()} == shapes
    finally:
        vec.close()
    images = lde.IlkitDroneEnvConfig(images=True)
    assert images.features["pixels/onboard"].shape == (64, 64, 3)
    assert images.features_map["pixels/onboard"] == "observation.images.onboard"
    assert cfg.features_map["agent_pos"] == "observation.state" and cfg.features["action"].shape == (3,)
    with pytest.raises(ValueError, match="unknown ilkit drone scenario"):
        lde.IlkitDroneEnvConfig(task="moon")


def test_lerobot_rollout_drives_the_drone_env():
    """LeRobot's own evaluation loop (`lerobot_eval.rollout`) on the drone env, with a constant policy."""
    import torch
    from lerobot.envs.factory import make_env, make_env_config, make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout

    class Constant(torch.nn.Module):
        def reset(self) -> None:
            pass

        def select_action(self, batch: dict) -> torch.Tensor:
            return torch.tensor([[0.3, 0.2, 0.0]]).expand(len(batch["observation.state"]), 3).clone()

    cfg = make_env_config("ilkit_drone", images=True, episode_length=12)
    vec = make_env(cfg, n_envs=1)["ilkit_drone"][0]
    env_pre, env_post = make_env_pre_post_processors(cfg, None)
    try:
        out = rollout(vec, Constant(), env_pre, env_post, lambda b: b, lambda a: a, seeds=[2],
                      return_observations=True)
    finally:
        vec.close()
    assert out["action"].shape == (1, 12, 3) and bool(out["done"][0, -1])
    assert not out["success"].any()
    obs = out["observation"]
    assert {k: tuple(v.shape[2:]) for k, v in obs.items() if k != "task"} == _dataset_observation_shapes(images=True)
    assert obs["observation.images.onboard"].max() <= 1.0 and obs["observation.images.onboard"].max() > 0


def test_env_plugin_import_is_light():
    code = ("import sys\nfrom lerobot.configs.parser import load_plugin\nload_plugin('ilkit.eval')\n"
            "import gymnasium as gym\nfrom lerobot.envs.configs import EnvConfig\n"
            "assert EnvConfig.get_choice_class('ilkit_drone').__name__ == 'IlkitDroneEnvConfig'\n"
            "assert 'ilkit/drone-construction' in gym.registry\n"
            "heavy = [m for m in ('pybullet', 'rerun') if m in sys.modules]\nassert not heavy, heavy\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]


def test_stock_lerobot_eval_on_the_drone_env(drone_dataset, tmp_path):
    """`lerobot-eval --env.type=ilkit_drone` end to end, with a few-step drone policy checkpoint."""
    import json
    import os

    try:
        from ilkit.policies.train import POLICY_TYPES, train
    except ImportError as e:
        pytest.skip(f"training is not available ({e})")
    if "safe_drone_il" not in POLICY_TYPES:
        pytest.skip("no drone policy registered")
    root, repo_id = drone_dataset
    run = tmp_path / "run"
    train("safe_drone_il", root, repo_id, 2, run, batch_size=8)
    out = tmp_path / "lerobot-eval"
    cmd = [str(BIN / "lerobot-eval"), "--env.discover_packages_path=ilkit.eval", "--env.type=ilkit_drone",
           "--env.episode_length=10", f"--policy.path={run / 'checkpoints' / 'last' / 'pretrained_model'}",
           "--policy.device=cpu", "--eval.n_episodes=1", "--eval.batch_size=1", "--eval.use_async_envs=false",
           f"--output_dir={out}"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env={**os.environ})
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1 and "pc_success" in info["overall"]
