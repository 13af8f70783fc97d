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


def test_info_and_dataset_card_of_a_drone_dataset(drone_dataset, capsys):
    from ilkit.datasets.hub import dataset_card

    root, repo_id = drone_dataset
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "observation.lidar" in out and "(360,)" in out and "drone-construction: 2 episodes" in out
    card = str(dataset_card(root, "someone/drone"))
    assert "PyBullet construction site" in card and "- drone" in card and "highway-env" not in card
    assert "| `observation.patch` | float32 | (49,) |" in card and "| drone-construction | 2 |" in card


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


# ---- the site, sensors and env rules ---------------------------------------------------------------------
def test_site_and_spawns_are_deterministic_by_seed():
    from ilkit.collectors.pybullet.env import DroneConstructionEnv
    from ilkit.collectors.pybullet.site import generate_site

    a, b, c = generate_site(7), generate_site(7), generate_site(8)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.indices, b.indices)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    env1, env2 = DroneConstructionEnv(), DroneConstructionEnv()
    try:
        o1, _ = env1.reset(seed=7)
        o2, _ = env2.reset(seed=7)
        assert env1.site_seed == env2.site_seed == 7
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)  # start, goal and every sensor reading
        o3, _ = env2.reset(seed=8)
        assert not np.array_equal(o1["position"], o3["position"]) and not np.array_equal(o1["goal"], o3["goal"])
        o4, _ = env2.reset(seed=7)  # back to the first scene in a used env
        assert all(np.array_equal(o1[k], o4[k]) for k in o1)
    finally:
        env1.close()
        env2.close()


def _layout(parts):
    """A hand-made site: `parts` merged into one mesh as `generate_site` does."""
    from ilkit.collectors.pybullet.site import merge_parts

    return merge_parts(-1, parts)


@pytest.fixture(scope="module")
def sim():
    from ilkit.collectors.pybullet.drone import DroneSim

    s = DroneSim()
    yield s
    s.close()


def _ray(elevation_deg: float, azimuth_deg: float) -> int:
    """Index of a LiDAR ray (elevation-major: 72 azimuths of 5 deg per elevation)."""
    from ilkit.collectors.pybullet.drone import ELEVATIONS_DEG

    return ELEVATIONS_DEG.index(elevation_deg) * 72 + int(round(azimuth_deg / 5)) % 72


def test_lidar_layout_and_batch_limit():
    from ilkit.collectors.pybullet import drone as D

    assert D.N_RAYS == 72 * 5 == len(D.DIRECTIONS) and D.N_RAYS <= 16_383  # rayTestBatch's silent limit
    assert np.allclose(np.linalg.norm(D.DIRECTIONS, axis=1), 1.0)
    el = np.rad2deg(np.arcsin(D.DIRECTIONS[:, 2]))
    az = np.rad2deg(np.arctan2(D.DIRECTIONS[:, 1], D.DIRECTIONS[:, 0])) % 360
    k = np.arange(D.N_RAYS)
    assert np.allclose(el, np.asarray(D.ELEVATIONS_DEG)[k // 72], atol=1e-9)
    assert np.allclose((az - (k % 72) * 5 + 180) % 360 - 180, 0, atol=1e-9)


def test_lidar_against_a_wall_a_cylinder_and_the_ground(sim):
    from ilkit.collectors.pybullet.drone import DRONE_RADIUS, LIDAR_RANGE, lidar_d_min, risk_label
    from ilkit.collectors.pybullet.site import Part

    wall = Part("beam", np.array([2.25, 0.0, 1.0]), np.array([0.25, 3.0, 1.0]))  # face at x = 2, 0 <= z <= 2
    drum = Part("cylinder", np.array([0.0, 3.0, 1.0]), np.array([0.5, 0.5, 1.0]))  # upright, r 0.5 at (0, 3)
    sim.load(_layout([wall, drum]))
    p = np.array([0.0, 0.0, 1.0])
    sim.place(p)
    r = sim.lidar(p)
    assert r.shape == (360,) and r.dtype == np.float32
    assert r[_ray(0, 0)] == pytest.approx(2.0, abs=0.01)  # +x: the wall, measured from the drone centre
    assert r[_ray(10, 0)] == pytest.approx(2.0 / np.cos(np.deg2rad(10)), abs=0.01)
    assert r[_ray(0, 90)] == pytest.approx(2.5, abs=0.01)  # +y: the drum (a ring vertex faces the drone)
    assert r[_ray(0, 180)] == LIDAR_RANGE and r[_ray(20, 270)] == LIDAR_RANGE  # misses read 10 m
    assert r[_ray(-20, 180)] == pytest.approx(1.0 / np.sin(np.deg2rad(20)), abs=0.01)  # the ground plane
    assert lidar_d_min(r) == pytest.approx(2.0 - DRONE_RADIUS, abs=0.01)
    assert lidar_d_min(np.array([0.1, 5.0])) == 0.0  # clipped at 0 inside the radius
    assert float(risk_label(lidar_d_min(r))) == pytest.approx(np.exp(-2 * (2.0 - DRONE_RADIUS)), rel=0.03)
    assert float(risk_label(0.0)) == 1.0
    d = np.linspace(0, 10, 101)
    risk = risk_label(d)
    assert np.all((risk >= 0) & (risk <= 1)) and np.all(np.diff(risk) < 0)
    assert risk_label(0.5) == pytest.approx(np.exp(-1.0))


def test_patch_holds_horizontal_distances_to_the_slice_returns(sim):
    from ilkit.collectors.pybullet.drone import PATCH_CAP, distance_patch, hit_points
    from ilkit.collectors.pybullet.site import Part

    # a wall whose face is the plane y = 1 (|x| <= 3, 0 <= z <= 2); the drone 1 m south of it at z = 1
    sim.load(_layout([Part("beam", np.array([0.0, 1.25, 1.0]), np.array([3.0, 0.25, 1.0]))]))
    p = np.array([0.0, 0.0, 1.0])
    sim.place(p)
    patch = distance_patch(p, hit_points(p, sim.lidar(p).astype(np.float64)))
    assert patch.shape == (49,) and patch.dtype == np.float32
    # by hand: every ray that reaches the slice |dz| <= 0.25 hits the face at (cot(az), 1), az = 5, 10, ... deg
    az = np.deg2rad(np.arange(5, 180, 5))
    returns = np.stack([np.cos(az) / np.sin(az), np.ones_like(az)], -1)
    returns = returns[np.abs(returns[:, 0]) <= 3.0]
    offsets = (np.arange(7) - 3) * 0.25
    expected = np.empty((7, 7))
    for row, cy in enumerate(offsets):  # row-major, rows = y offset, columns = x offset
        for col, cx in enumerate(offsets):
            expected[row, col] = min(np.hypot(returns[:, 0] - cx, returns[:, 1] - cy).min(), PATCH_CAP)
    assert np.allclose(patch.reshape(7, 7), expected, atol=2e-3)
    assert np.allclose(patch.reshape(7, 7)[:, 3], 1.0 - offsets, atol=2e-3)  # straight north of each cell
    assert np.all(np.diff(patch.reshape(7, 7)[:, 3]) < 0)  # rows run south to north
    # nothing in the slice: every cell reads the cap
    far = np.array([0.0, -5.0, 1.0])
    assert np.all(distance_patch(far, np.zeros((0, 3))) == PATCH_CAP)
    assert np.all(distance_patch(far, np.array([[0.0, -4.5, 1.6]])) == PATCH_CAP)  # 0.6 m above: outside


def test_clearance_and_collision_against_a_known_box(sim):
    from ilkit.collectors.pybullet.drone import DRONE_RADIUS
    from ilkit.collectors.pybullet.site import Part

    sim.load(_layout([Part("beam", np.array([2.25, 0.0, 1.0]), np.array([0.25, 3.0, 1.0]))]))  # face at x = 2
    for x in (1.0, 1.5, 1.7, 1.79):
        q = np.array([x, 0.0, 1.0])
        assert sim.clearance(q) == pytest.approx(2.0 - x - DRONE_RADIUS, abs=0.005)
        assert not sim.collides(q)
    assert sim.clearance(np.array([-1.0, 0.0, 1.5])) == 1.0  # wall 2.82 m, ground 1.32 m: beyond the 1 m cap
    assert sim.clearance(np.array([1.5, 0.0, 0.4])) == pytest.approx(0.4 - DRONE_RADIUS, abs=0.005)  # ground
    inside = np.array([1.9, 0.0, 1.0])
    assert sim.collides(inside) and sim.clearance(inside) == pytest.approx(0.1 - DRONE_RADIUS, abs=0.005)
    near = np.array([1.7, 0.0, 1.0])  # 0.12 m from the surface
    assert sim.collides(near, margin=0.15) and not sim.collides(near, margin=0.1)


def test_altitude_controller_sign_and_clip():
    from ilkit.collectors.pybullet.env import ALTITUDE_KP, ALTITUDE_V_MAX, altitude_pid

    assert altitude_pid(1.0, 1.1) == pytest.approx(ALTITUDE_KP * 0.1) and altitude_pid(1.0, 1.1) > 0
    assert altitude_pid(1.1, 1.0) == pytest.approx(-ALTITUDE_KP * 0.1)
    assert altitude_pid(1.0, 1.0) == 0.0
    assert altitude_pid(0.0, 5.0) == ALTITUDE_V_MAX and altitude_pid(5.0, 0.0) == -ALTITUDE_V_MAX
    assert altitude_pid(1.0, 1.5, kp=1.0, v_max=0.3) == pytest.approx(0.3)


@pytest.fixture(scope="module")
def env():
    from ilkit.collectors.pybullet.env import DroneConstructionEnv

    e = DroneConstructionEnv()
    yield e
    e.close()


def test_step_kinematics_and_velocity_limit(env):
    from ilkit.collectors.pybullet.env import DT, V_LIMIT

    obs, info = env.reset(seed=11)
    assert not info["collision"] and np.array_equal(obs["velocity"], np.zeros(3, np.float32))
    p0 = env.position.copy()
    u = np.array([0.5, -0.4, 0.1])
    obs, reward, terminated, truncated, info = env.step(u)
    assert np.allclose(env.position, p0 + u * DT) and np.allclose(obs["position"], p0 + u * DT, atol=1e-6)
    assert np.allclose(obs["velocity"], u) and np.allclose(obs["goal_delta"], obs["goal"] - obs["position"], atol=1e-6)
    assert not terminated and not truncated
    p1 = env.position.copy()
    fast = np.array([3.0, 4.0, 0.0])  # 5 m/s: scaled down to the limit, direction kept
    obs, *_ = env.step(fast)
    assert np.linalg.norm(obs["velocity"]) == pytest.approx(V_LIMIT)
    assert np.allclose(obs["velocity"], fast / 5.0 * V_LIMIT, atol=1e-6)
    assert np.allclose(env.position, p1 + fast / 5.0 * V_LIMIT * DT)
    with pytest.raises(ValueError, match="non-finite"):
        env.step([np.nan, 0.0, 0.0])


def test_collision_terminates_the_episode(env):
    from ilkit.collectors.pybullet.drone import DIRECTIONS
    from ilkit.collectors.pybullet.env import COLLISION_PENALTY, DT, V_LIMIT

    obs, _ = env.reset(seed=12)
    k = int(np.argmin(obs["lidar"]))
    u = DIRECTIONS[k] * V_LIMIT  # straight at the nearest return
    limit = int(np.ceil(obs["lidar"][k] / (V_LIMIT * DT))) + 2
    for step in range(limit):
        obs, reward, terminated, truncated, info = env.step(u)
        if terminated or truncated:
            break
    assert terminated and not truncated and step < limit
    assert info["collision"] and not info["is_success"] and reward < -COLLISION_PENALTY + 1


def test_time_limit_truncates():
    from ilkit.collectors.pybullet.env import DroneConstructionEnv

    env = DroneConstructionEnv(config={"time_limit_s": 0.1})  # 6 steps at 60 Hz
    try:
        env.reset(seed=3)
        flags = [env.step(np.zeros(3))[2:4] for _ in range(6)]
    finally:
        env.close()
    assert flags[:5] == [(False, False)] * 5 and flags[5] == (False, True)


def test_full_config_rejects_unknown_keys():
    from ilkit.collectors.pybullet.env import DEFAULT_CONFIG, DroneConstructionEnv, ScenarioError, full_config

    assert full_config() == DEFAULT_CONFIG and full_config({"time_limit_s": 5})["time_limit_s"] == 5
    with pytest.raises(ScenarioError, match="unknown drone-construction setting.*duration.*known: fps"):
        full_config({"duration": 10})
    with pytest.raises(ValueError, match="v_max_typo"):
        DroneConstructionEnv(config={"v_max_typo": 1.0})


# ---- the CLI's scenario errors ---------------------------------------------------------------------------
def _collect_cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ilkit"), "collect", "--episodes", "1", "--root", str(tmp_path / "ds"),
                           "--no-images", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("env_arg, message", [
    ("drone-construction,highway", "run on different simulators (highway, pybullet)"),
    ("drone-construction,moon", "unknown scenario moon; choose from: highway"),
], ids=["mixed-simulators", "unknown-scenario"])
def test_collect_cli_rejects_bad_scenarios(tmp_path, env_arg, message):
    out = _collect_cli(tmp_path, "--env", env_arg)
    assert out.returncode != 0 and out.stderr.startswith("error: ") and message in out.stderr, out.stderr
    assert "drone-construction" in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "ds").exists()


def test_collect_cli_rejects_unknown_drone_setting(tmp_path):
    out = _collect_cli(tmp_path, "--env", "drone-construction", "--set", "duration=5")
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert out.stderr.startswith("error: unknown drone-construction setting(s) duration; known: fps"), out.stderr
    assert not (tmp_path / "ds").exists()
