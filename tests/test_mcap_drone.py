"""MCAP import, drone profile: a real drone episode logged as ROS 2 Odometry + PointCloud2 (body frame, yawed)
imports to the drone collector's features with the collector's own values, and safe_drone_il trains on it."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

import mcap_logs as L
from ilkit.cli import main
from ilkit.datasets.mcap.config import McapInputError, parse_config

FPS = 60
YAW = 0.7  # rad: the logged attitude, so that body-frame points and twists must be rotated back
DRONE = {"fps": FPS, "profile": "drone", "robot_type": "quadrotor", "features": [
    {"key": "ego", "topic": "/odom", "extractor": "odometry_xyz", "feeds": "ego"},
    {"key": "lidar", "topic": "/points", "extractor": "point_cloud", "points": 400, "feeds": "lidar"},
]}


def _body(v: np.ndarray) -> np.ndarray:
    c, s = math.cos(-YAW), math.sin(-YAW)
    return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]])


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    """40 frames of the teacher flying seed 5, logged at 60 Hz; returns the file and the env's own values."""
    from mcap_ros2.writer import Writer

    from ilkit.collectors.pybullet.drone import DIRECTIONS, LIDAR_RANGE
    from ilkit.collectors.pybullet.env import DroneConstructionEnv
    from ilkit.collectors.pybullet.expert import ChompExpert

    env, expert = DroneConstructionEnv(), ChompExpert()
    obs, info = env.reset(seed=5)
    expert.reset(env)
    truth: dict[str, list] = {k: [] for k in ("position", "velocity", "lidar", "patch", "d_min", "risk")}
    path = tmp_path_factory.mktemp("drone-mcap") / "flight.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        s = {n: w.register_msgdef(n, L.ROS2_DEFS[n]) for n in ("nav_msgs/msg/Odometry", "sensor_msgs/msg/PointCloud2")}
        for k in range(40):
            for key in ("position", "velocity", "lidar", "patch"):
                truth[key].append(obs[key].copy())
            truth["d_min"].append(info["d_min"])
            truth["risk"].append(info["risk"])
            ns = L.T0 + round(k * 1e9 / FPS)
            header = {"stamp": L._stamp(ns), "frame_id": "map"}
            p, v = obs["position"].astype(float), _body(obs["velocity"][None].astype(float))[0]
            w.write_message("/odom", s["nav_msgs/msg/Odometry"], {
                "header": header, "child_frame_id": "base_link",
                "pose": {"pose": {"position": dict(zip("xyz", p)), "orientation": L._quat(YAW)}, "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": dict(zip("xyz", v)), "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                          "covariance": [0.0] * 36}}, log_time=ns)
            hit = obs["lidar"] < LIDAR_RANGE
            pts = _body(DIRECTIONS[hit] * obs["lidar"][hit, None]).astype(np.float32)
            w.write_message("/points", s["sensor_msgs/msg/PointCloud2"], {
                "header": header, "height": 1, "width": len(pts),
                "fields": [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1} for i, n in enumerate("xyz")],
                "is_bigendian": False, "point_step": 12, "row_step": 12 * len(pts), "data": pts.tobytes(),
                "is_dense": True}, log_time=ns)
            obs, _, term, trunc, info = env.step(expert.act(env))
            assert not (term or trunc)
        w.finish()
    env.close()
    return path, {k: np.asarray(v) for k, v in truth.items()}


def _import(tmp: Path, log: Path, cfg: dict, name: str = "ds") -> Path:
    (tmp / "map.yaml").write_text(yaml.safe_dump(cfg))
    root = tmp / name
    assert main(["import", "mcap", str(log), "--config", str(tmp / "map.yaml"), "--root", str(root)]) == 0
    return root


def test_drone_profile_reproduces_collector_features(flight, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.collectors.pybullet.collector import features

    log, truth = flight
    root = _import(tmp_path, log, DRONE)
    ds = LeRobotDataset("local/ds", root=root)
    assert ds.num_episodes == 1 and ds.num_frames == 40 and ds.fps == FPS
    for key, spec in features(images=False).items():
        assert tuple(ds.features[key]["shape"]) == tuple(spec["shape"]), key
    col = {k: np.stack([np.asarray(ds.hf_dataset[i][k]) for i in range(40)]).reshape(40, -1) for k in
           ("observation.state", "observation.lidar", "observation.patch", "risk.d_min", "risk.score", "action",
            "observation.goal_delta", "timestamp")}
    np.testing.assert_allclose(col["observation.state"][:, :3], truth["position"], atol=1e-5)
    np.testing.assert_allclose(col["observation.state"][:, 3:], truth["velocity"], atol=1e-5)
    np.testing.assert_allclose(col["observation.lidar"], truth["lidar"], atol=1e-4)  # same bins, same ranges
    np.testing.assert_allclose(col["observation.patch"], truth["patch"], atol=1e-4)
    np.testing.assert_allclose(col["risk.d_min"][:, 0], truth["d_min"], atol=1e-4)
    np.testing.assert_allclose(col["risk.score"][:, 0], np.exp(-2 * truth["d_min"]), atol=1e-4)
    np.testing.assert_allclose(col["risk.score"][:, 0], truth["risk"], atol=1e-4)
    # derived command: the next frame's velocity is the command executed at this one (kinematic drone)
    np.testing.assert_allclose(col["action"][:-1], truth["velocity"][1:], atol=2e-3)
    np.testing.assert_allclose(col["observation.goal_delta"], truth["position"][-1] - truth["position"], atol=1e-5)
    np.testing.assert_allclose(col["timestamp"][:, 0], np.arange(40) / FPS, atol=1e-4)


def test_safe_drone_il_trains_on_imported_flight(flight, tmp_path):
    root = _import(tmp_path, flight[0], DRONE)
    out = tmp_path / "run"
    assert main(["train", "--policy", "safe_drone_il", "--dataset", str(root), "--steps", "3", "--batch-size", "8",
                 "--output", str(out)]) == 0
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()
    shutil.rmtree(out)


def test_laser_scan_bins_into_the_level_layer(tmp_path):
    """A planar scan fills only the 0 deg layer; a wall 2 m ahead (body x, yawed by YAW) reads 2 m at the
    matching world azimuth, d_min = 2 - 0.18 m."""
    from mcap_ros2.writer import Writer

    from ilkit.collectors.pybullet.drone import DRONE_RADIUS, ELEVATIONS_DEG, LIDAR_RANGE, N_AZIMUTH

    log = tmp_path / "scan.mcap"
    with open(log, "wb") as f:
        w = Writer(f)
        s = {n: w.register_msgdef(n, L.ROS2_DEFS[n]) for n in ("geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/LaserScan")}
        for k in range(5):
            ns = L.T0 + k * 100_000_000
            header = {"stamp": L._stamp(ns), "frame_id": "map"}
            w.write_message("/pose", s["geometry_msgs/msg/PoseStamped"], {
                "header": header, "pose": {"position": {"x": 0.1 * k, "y": 0.0, "z": 1.0},
                                           "orientation": L._quat(math.radians(90))}}, log_time=ns)
            ranges = [float("inf")] * 72
            ranges[36] = 2.0  # angle_min -pi + 36 * 5 deg = 0 deg: straight ahead in the body frame
            w.write_message("/scan", s["sensor_msgs/msg/LaserScan"], {
                "header": header, "angle_min": -math.pi, "angle_max": math.pi, "angle_increment": math.radians(5),
                "time_increment": 0.0, "scan_time": 0.1, "range_min": 0.1, "range_max": 30.0, "ranges": ranges,
                "intensities": []}, log_time=ns)
        w.finish()
    cfg = {"fps": 10, "profile": "drone", "features": [
        {"key": "ego", "topic": "/pose", "extractor": "pose_xyz", "feeds": "ego"},
        {"key": "scan", "topic": "/scan", "extractor": "laser_points", "beams": 72, "feeds": "lidar"}]}
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/scan", root=_import(tmp_path, log, cfg, "scan"))
    frame = ds.hf_dataset[2]
    lidar = np.asarray(frame["observation.lidar"]).reshape(len(ELEVATIONS_DEG), N_AZIMUTH)
    level = ELEVATIONS_DEG.index(0.0)
    expected = np.full_like(lidar, LIDAR_RANGE)
    expected[level, 18] = 2.0  # yaw 90 deg: body ahead = world +y = azimuth 90 deg = bin 18
    np.testing.assert_allclose(lidar, expected, atol=1e-5)
    np.testing.assert_allclose(np.asarray(frame["risk.d_min"]), [2.0 - DRONE_RADIUS], atol=1e-5)
    np.testing.assert_allclose(np.asarray(frame["observation.state"]), [0.2, 0, 1, 1.0, 0, 0], atol=1e-4)
    np.testing.assert_allclose(np.asarray(frame["action"]), [1.0, 0, 0], atol=1e-4)  # (p[t+1] - p[t]) * fps


def test_drone_profile_config_errors():
    ego = DRONE["features"][0]
    with pytest.raises(McapInputError, match="3-D ego extractor"):
        parse_config({**DRONE, "features": [{**ego, "extractor": "odometry"}, DRONE["features"][1]]}, "m.yaml")
    with pytest.raises(McapInputError, match="feeds 'lidar'"):
        parse_config({**DRONE, "features": [ego]}, "m.yaml")
    with pytest.raises(McapInputError, match="belongs to the drone profile"):
        parse_config({**DRONE, "profile": "driving",
                      "features": [{**ego, "extractor": "odometry"}, DRONE["features"][1]]}, "m.yaml")
    with pytest.raises(McapInputError, match="derives its risk"):
        parse_config({**DRONE, "features": [*DRONE["features"],
                                            {"key": "r", "topic": "/r", "field": "a", "feeds": "risk",
                                             "names": ["min_dist"]}]}, "m.yaml")
