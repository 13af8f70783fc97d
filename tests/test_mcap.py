"""MCAP import/export: extractors on ROS 2 CDR and Foxglove protobuf/JSON logs, time semantics, faults, the CLI,
stock LeRobot loading, the export -> import round trip and BC training on an imported dataset."""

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
from ilkit.datasets.mcap.importer import process_file
from ilkit.datasets.mcap.reader import read_file
from ilkit.datasets.mcap.resample import sample

S = 1e9  # ns per s
ROS2 = {"fps": 10, "features": [
    {"key": "ego", "topic": "/odom", "type": "nav_msgs/msg/Odometry", "extractor": "odometry", "feeds": "ego"},
    {"key": "cmd", "topic": "/cmd_vel", "extractor": "twist", "feeds": "action", "convert": "bicycle"},
    {"key": "observation.imu", "topic": "/imu", "extractor": "imu"},
    {"key": "scan", "topic": "/scan", "extractor": "laser_scan", "beams": 8, "feeds": "risk"},
    {"key": "cam", "topic": "/camera/image", "extractor": "image", "feeds": "image"},
]}
SENSORS = {"fps": 10, "profile": "raw", "features": [
    {"key": "observation.odom", "topic": "/odom", "extractor": "odometry"},
    {"key": "observation.pose", "topic": "/pose", "extractor": "pose_stamped"},
    {"key": "observation.twist", "topic": "/twist", "extractor": "twist_stamped"},
    {"key": "observation.cmd", "topic": "/cmd_vel", "extractor": "twist"},
    {"key": "observation.imu", "topic": "/imu", "extractor": "imu"},
    {"key": "observation.scan", "topic": "/scan", "extractor": "laser_scan", "beams": 8},
    {"key": "observation.points", "topic": "/points", "extractor": "point_cloud", "points": 4},
    {"key": "raw", "topic": "/camera/image", "extractor": "image", "feeds": "image"},
    {"key": "png", "topic": "/camera/compressed", "extractor": "compressed_image", "feeds": "image"},
    {"key": "observation.odom_x", "topic": "/odom", "field": ["pose.pose.position.x", "twist.twist.linear.x"]},
]}
FOXGLOVE = {"fps": 10, "features": [
    {"key": "ego", "topic": "/ego", "extractor": "pose_in_frame", "feeds": "ego"},
    {"key": "agents", "topic": "/scene", "extractor": "scene_update", "feeds": "agents"},
]}


def _cfg(base: dict, **changes) -> object:
    data = yaml.safe_load(yaml.safe_dump(base))
    for k, v in changes.items():
        data[k] = v
    return parse_config(data)


def _yaml(tmp: Path, data: dict) -> Path:
    path = tmp / "map.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("logs")
    L.write_ros2(d / "ros2.mcap")
    L.write_foxglove_protobuf(d / "pb.mcap")
    L.write_foxglove_json(d / "json.mcap")
    return d


def test_config_errors():
    with pytest.raises(McapInputError, match="non-empty 'features'"):
        parse_config({"fps": 10}, "m.yaml")
    with pytest.raises(McapInputError, match=r"feature 'x' \(topic /t\): give exactly one"):
        parse_config({"features": [{"key": "x", "topic": "/t", "feeds": "raw"}]}, "m.yaml")
    with pytest.raises(McapInputError, match="extractor: 'nope' is not one of"):
        parse_config({"features": [{"key": "x", "topic": "/t", "extractor": "nope"}]})
    with pytest.raises(McapInputError, match="needs a feature that feeds 'ego'"):
        parse_config({"features": [{"key": "observation.x", "topic": "/t", "field": "a"}]})
    with pytest.raises(McapInputError, match="time.reference"):
        parse_config({**ROS2, "time": {"grid": "reference", "reference": "missing"}})
    with pytest.raises(McapInputError, match="names from min_dist, ttc, score"):
        parse_config({"features": [*ROS2["features"][:1], {"key": "r", "topic": "/r", "field": "a", "feeds": "risk"}]})


def test_ros2_extractors(logs):
    streams, _, counts = read_file(logs / "ros2.mcap", _cfg(SENSORS))
    t = 0.5
    x, y, yaw = L.ego_at(t)
    k = 5  # the 10 Hz message at t = 0.5 s
    odom = streams["observation.odom"]
    i = int(np.searchsorted(odom.stamps, L.T0 + t * S))
    np.testing.assert_allclose(odom.values[i], [x, y, yaw, L.SPEED * math.cos(yaw), L.SPEED * math.sin(yaw)], atol=1e-9)
    np.testing.assert_allclose(streams["observation.pose"].values[k][:3], [x, y, yaw], atol=1e-9)
    assert np.isnan(streams["observation.pose"].values[k][3:]).all()
    np.testing.assert_allclose(streams["observation.twist"].values[k], [L.SPEED, 0, 0, 0, 0, 0.01 * k])
    np.testing.assert_allclose(streams["observation.cmd"].values[k], [L.SPEED + 0.1 * k, 0.05])
    np.testing.assert_allclose(streams["observation.imu"].values[k], [0.5, 0, 9.81, 0, 0, 0.02 * k, yaw], atol=1e-9)
    scan = streams["observation.scan"].values[k]
    np.testing.assert_allclose(scan, [2.0 + 0.01 * k + 0.1 * b if b != 3 else 30.0 for b in range(8)], rtol=1e-6)
    np.testing.assert_allclose(streams["observation.points"].values[k],
                               [0.5, 0, 0, 1, 1, 0, 3 + k, 0, 0.5, 0, 0, 0], rtol=1e-6)  # nearest first, padded
    np.testing.assert_array_equal(streams["raw"].values[k], L.image_at(k))
    np.testing.assert_array_equal(streams["png"].values[k], L.image_at(k))
    np.testing.assert_allclose(streams["observation.odom_x"].values[i], [x, L.SPEED])
    assert counts.stamp_fallbacks == {"observation.cmd": 31}  # Twist has no header: log time
    assert odom.stamps[0] == L.T0  # header stamps, not the log time (1 ms later)


def test_image_encodings_and_json_camera(logs):
    from ilkit.datasets.mcap.extractors import ExtractError, image

    rgb = L.image_at(3)
    msg = {"height": 12, "width": 16, "step": 16 * 3 + 4}  # padded rows
    for enc, channels in (("rgb8", rgb), ("bgr8", rgb[..., ::-1]), ("rgba8", np.dstack([rgb, rgb[..., :1]]))):
        c = channels.shape[-1]
        rows = np.zeros((12, 16 * c + 4), np.uint8)
        rows[:, : 16 * c] = channels.reshape(12, -1)
        np.testing.assert_array_equal(image({**msg, "encoding": enc, "step": 16 * c + 4, "data": rows.tobytes()}), rgb)
    mono = image({**msg, "encoding": "mono8", "step": 16, "data": rgb[..., 0].tobytes()})
    np.testing.assert_array_equal(mono, np.repeat(rgb[..., :1], 3, axis=-1))
    with pytest.raises(ExtractError, match="unsupported image encoding '16UC1'"):
        image({**msg, "encoding": "16UC1", "data": b""})
    cfg = parse_config({"fps": 10, "profile": "raw", "features": [
        {"key": "cam", "topic": "/camera", "extractor": "compressed_image", "feeds": "image"}]})
    streams, _, _ = read_file(logs / "json.mcap", cfg)
    np.testing.assert_array_equal(streams["cam"].values[4], L.image_at(4))


def test_stamp_override_and_all_stale(logs, tmp_path, capsys):
    data = yaml.safe_load(yaml.safe_dump(ROS2))
    data["features"][0]["stamp"] = "log"
    streams, _, _ = read_file(logs / "ros2.mcap", parse_config(data))
    assert streams["ego"].stamps[0] == L.T0 + 1_000_000  # /odom's log time, 1 ms after its header stamp
    data["features"][0]["max_age"] = 0.0005  # frames fall 1-2 ms after every /odom message: all stale
    with pytest.raises(SystemExit) as e:
        main(["import", "mcap", str(logs / "ros2.mcap"), "--config", str(_yaml(tmp_path, data)),
              "--root", str(tmp_path / "ds")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "no episode to import" in err and "stale or missing [ego] 30" in err
    assert not (tmp_path / "ds").exists()


def test_uniform_grid_as_of(logs):
    cfg = _cfg(ROS2)
    streams, markers, _ = read_file(logs / "ros2.mcap", cfg)
    (ep,), counts = sample(streams, markers, cfg)
    assert len(ep.times) == 30 and not counts.dropped_frames
    np.testing.assert_allclose(np.diff(ep.times), 0.1 * S, atol=1)
    assert ep.times[0] == L.T0 + 2_000_000  # the first instant every topic has a message (cmd_vel's log time)
    for f in cfg.features:  # as-of: never a message from the future
        s = streams[f.key].stamps
        idx = np.searchsorted(s, ep.times, side="right") - 1
        assert (idx >= 0).all() and (s[idx] <= ep.times).all()
    # cmd_vel k is logged at k/10 s + 2 ms, so frame k (at k/10 s + 2 ms) takes it
    np.testing.assert_allclose([v[0] for v in ep.values["cmd"]], L.SPEED + 0.1 * np.arange(30))


def test_gap_marker_and_stale_policies(logs, tmp_path):
    cfg = _cfg(ROS2)
    L.write_ros2(tmp_path / "gap.mcap", gap=(1.0, 2.2))
    eps, counts = sample(*read_file(tmp_path / "gap.mcap", cfg)[:2], cfg)
    assert [len(e.times) for e in eps] == [9, 8] and counts.gaps == 1
    assert eps[1].times[0] >= L.T0 + 2.2 * S

    marker = _cfg(ROS2, episodes={"split_topic": "/episode_marker"})
    L.write_ros2(tmp_path / "marker.mcap", marker_at=1.55)
    eps, counts = sample(*read_file(tmp_path / "marker.mcap", marker)[:2], marker)
    assert counts.markers == 1 and [len(e.times) for e in eps] == [16, 15]
    assert eps[0].times[-1] < L.T0 + 1.55 * S <= eps[1].times[0]

    # a 0.5 s hole: shorter than max_gap, longer than max_age -> stale frames
    L.write_ros2(tmp_path / "hole.mcap", gap=(1.0, 1.5))
    drop = _cfg(ROS2, episodes={"on_stale": "drop", "max_gap": 5.0})
    eps, counts = sample(*read_file(tmp_path / "hole.mcap", drop)[:2], drop)
    assert [len(e.times) for e in eps] == [12, 15] and counts.dropped_frames == 3 and counts.stale["ego"] == 3
    end = _cfg(ROS2, episodes={"on_stale": "end", "max_gap": 5.0})
    eps, counts = sample(*read_file(tmp_path / "hole.mcap", end)[:2], end)
    assert [len(e.times) for e in eps] == [12] and counts.ended_episodes == 1 and counts.dropped_frames == 18


def test_reference_grid(logs):
    cfg = _cfg(ROS2, time={"grid": "reference", "reference": "ego"})
    (ep,), _ = sample(*read_file(logs / "ros2.mcap", cfg)[:2], cfg)
    odom = read_file(logs / "ros2.mcap", cfg)[0]["ego"].stamps
    assert np.isin(ep.times, odom).all() and len(ep.times) == 30  # frames sit on /odom messages, 10 per s


def test_out_of_order_and_duplicate_stamps(tmp_path):
    L.write_ros2(tmp_path / "swap.mcap", swap_odom=4, duplicate_odom=9)
    cfg = _cfg(ROS2)
    streams, _, counts = read_file(tmp_path / "swap.mcap", cfg)
    assert counts.reordered == {"ego": 1} and counts.duplicates == {"ego": 1}
    assert (np.diff(streams["ego"].stamps) > 0).all() and len(streams["ego"].stamps) == 61
    with pytest.raises(McapInputError, match=r"swap.mcap: topic /odom: 1 out-of-order"):
        read_file(tmp_path / "swap.mcap", _cfg(ROS2, time={"out_of_order": "error"}))


@pytest.mark.parametrize("fault, match", [
    ("truncated", "truncated or corrupt MCAP file"),
    ("garbage", "truncated or corrupt MCAP file"),
    ("unknown", "topic /odom_custom: unknown schema 'acme/Odom'"),
    ("absent", "topic /nothere .* is absent"),
    ("empty", "empty log"),
    ("wrongtype", "topic /odom: message type is 'nav_msgs/msg/Odometry', config expects"),
    ("nofield", "topic /action: message has no field 'throttle'"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, fault, match):
    path = tmp_path / f"{fault}.mcap"
    data = yaml.safe_load(yaml.safe_dump(ROS2))
    if fault == "truncated":
        L.truncate(L.write_ros2(path), 0.6)
    elif fault == "garbage":
        path.write_bytes(b"not an mcap file" * 10)
    elif fault == "unknown":
        L.write_ros2(path, unknown_schema=True)
        data["features"].append({"key": "observation.c", "topic": "/odom_custom", "field": "x"})
    elif fault == "absent":
        L.write_ros2(path)
        data["features"].append({"key": "observation.c", "topic": "/nothere", "field": "x"})
    elif fault == "empty":
        L.write_foxglove_json(path, seconds=-1)
    elif fault == "nofield":
        L.write_foxglove_json(path)
        data = {**FOXGLOVE, "features": [*FOXGLOVE["features"],
                                         {"key": "a", "topic": "/action", "field": "throttle", "feeds": "action"}]}
    elif fault == "wrongtype":
        L.write_ros2(path)
        data["features"][0]["type"] = "geometry_msgs/msg/PoseStamped"
    root = tmp_path / "ds"
    with pytest.raises(SystemExit) as e:
        main(["import", "mcap", str(path), "--config", str(_yaml(tmp_path, data)), "--root", str(root)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and str(path) in err and "Traceback" not in err
    assert __import__("re").search(match, err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, "map.yaml"])  # nothing half-written


def test_foxglove_protobuf_and_json_agents(logs):
    for name, n_agents in (("pb.mcap", 3), ("json.mcap", 2)):
        result = process_file(logs / name, _cfg(FOXGLOVE))
        (frames, meta), = result.episodes
        assert len(frames) == 31 and meta["start_time_ns"] == L.T0
        for t in (0, 2, 10):
            f = frames[t]
            x, y, yaw = L.ego_at(t / 10)
            np.testing.assert_allclose(f["observation.state"][:3], [x, y, yaw], atol=1e-4)
            np.testing.assert_allclose(f["observation.state"][3:6], [L.SPEED * math.cos(yaw), L.SPEED * math.sin(yaw),
                                                                     L.SPEED], atol=1e-3)  # from differences
            agents = f["observation.agents"].reshape(32, 5, 7)
            mask = f["observation.agents_mask"].reshape(32, 5)
            assert (f["observation.agents_id"][:n_agents] == np.arange(n_agents)).all()  # nearest first = car0..
            assert (f["observation.agents_id"][n_agents:] == -1).all()
            np.testing.assert_array_equal(mask[:n_agents].sum(-1), min(t + 1, 5))
            for i in range(n_agents):
                for k in range(min(t + 1, 5)):
                    ax, ay, ayaw, avx, avy = L.agent_at(i, (t - k) / 10)
                    np.testing.assert_allclose(agents[i, k], [ax, ay, ayaw, avx, avy, 4.5, 1.8], atol=1e-4)
            gap = 8.0 - 2.0 * t / 10 - 4.5 / 2 - 5.0 / 2  # car0 ahead of the ego on its line, closing at 2 m/s
            assert f["risk.min_dist"][0] == pytest.approx(gap, abs=1e-3)
            ttc = (8.0 - 2.0 * t / 10 - (5.0 + 4.5) / 4 - (2.0 + 1.8) / 4) / 2.0  # centres 3.325 m apart
            assert f["risk.ttc"][0] == pytest.approx(ttc, abs=1e-3)
        assert frames[-1]["next.done"][0] and not frames[0]["next.done"][0]


def test_import_ros2_stock_lerobot_loads(logs, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ros2"
    assert main(["import", "mcap", str(logs / "ros2.mcap"), "--config", str(_yaml(tmp_path, ROS2)),
                 "--root", str(root)]) == 0
    ds = LeRobotDataset("local/ros2", root=root)
    assert ds.meta.total_episodes == 1 and len(ds) == 30
    windows = LeRobotDataset("local/ros2", root=root, delta_timestamps={"observation.state": [-0.2, -0.1, 0.0]})
    item = windows[1]  # LeRobot's timestamp checks and window queries accept the imported timestamps
    assert item["observation.state"].shape == (3, 11) and item["observation.state_is_pad"].tolist() == [True, False, False]
    table = ds.hf_dataset.with_format("numpy")
    np.testing.assert_allclose(np.asarray(table["timestamp"]), np.arange(30) / 10, atol=1e-6)
    state = np.asarray(table["observation.state"])
    t = np.arange(30) / 10 + 0.002
    x0, y0, _ = L.ego_at(0)
    np.testing.assert_allclose(state[:, 0], x0 + L.SPEED * np.floor(t * 20 + 1e-9) / 20 * math.cos(L.THETA), atol=1e-4)
    np.testing.assert_allclose(state[:, 3:6], np.tile([L.SPEED * math.cos(L.THETA), L.SPEED * math.sin(L.THETA),
                                                       L.SPEED], (30, 1)), atol=1e-4)
    action = np.asarray(table["action"])  # bicycle: d(cmd speed)/dt = 1 m/s², atan(2.7 * 0.05 / v)
    np.testing.assert_allclose(action[:, 0], 1.0, atol=1e-4)
    np.testing.assert_allclose(action[:, 1], np.arctan(2.7 * 0.05 / (L.SPEED + 0.1 * np.arange(30))), atol=1e-6)
    np.testing.assert_allclose(np.asarray(table["risk.min_dist"]).ravel(), 2.0 + 0.01 * np.arange(30), atol=1e-5)
    img = ds[7]["observation.images.cam"]
    np.testing.assert_allclose(img.numpy().transpose(1, 2, 0) * 255, L.image_at(7), atol=0.5)
    assert ds.meta.features["observation.imu"]["shape"] == (7,)


def test_directory_with_workers(tmp_path, capsys):
    logs = tmp_path / "logs"
    logs.mkdir()
    L.write_ros2(logs / "a.mcap", sensors=False, seconds=1.0)
    L.write_ros2(logs / "b.mcap", sensors=False, seconds=1.5, gap=(0.5, 1.0))
    cfg = {"fps": 10, "episodes": {"max_gap": 0.3}, "features": ROS2["features"][:2]}
    root = tmp_path / "ds"
    assert main(["import", "mcap", str(logs), "--config", str(_yaml(tmp_path, cfg)), "--root", str(root),
                 "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "imported 3 episodes" in out and "from 2 file(s)" in out
    from ilkit.datasets.writer import read_episode_log

    log = read_episode_log(root)
    assert [Path(e["source"]).name for e in log] == ["a.mcap", "b.mcap", "b.mcap"] and [e["segment"] for e in log] == [0, 0, 1]


def test_directory_bad_file_leaves_nothing(tmp_path, capsys):
    logs = tmp_path / "logs"
    logs.mkdir()
    L.write_ros2(logs / "a.mcap", sensors=False, seconds=1.0)
    L.truncate(L.write_ros2(logs / "b.mcap", sensors=False), 0.5)  # after a.mcap's episode is written
    config = _yaml(tmp_path, {"fps": 10, "features": ROS2["features"][:2]})
    with pytest.raises(SystemExit) as e:
        main(["import", "mcap", str(logs), "--config", str(config), "--root", str(tmp_path / "ds")])
    assert e.value.code == 2 and "b.mcap" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs", "map.yaml"]  # no dataset, no staging folder
    assert main(["import", "mcap", str(logs), "--config", str(config), "--root", str(tmp_path / "ds"),
                 "--skip-bad"]) == 0
    out = capsys.readouterr().out
    assert "imported 1 episodes" in out and "skipped: " in out and "b.mcap" in out


def test_export_of_a_corrupt_dataset_is_a_clear_error(merge_dataset, tmp_path, capsys):
    root = tmp_path / "bad"
    shutil.copytree(merge_dataset[0], root)
    episodes = next((root / "meta" / "episodes").rglob("*.parquet"))
    episodes.write_bytes(episodes.read_bytes()[:100])
    with pytest.raises(SystemExit) as e:
        main(["export", "mcap", str(root), "--episode", "0", "--output", str(tmp_path / "x.mcap")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith(f"error: corrupt dataset at {root}") and err.count("\n") == 1


def test_round_trip_collected_episode(merge_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    collected, repo_id = merge_dataset  # conftest: 2 collected merge episodes with video
    out = tmp_path / "ep1.mcap"
    with pytest.raises(SystemExit) as e:
        main(["export", "mcap", str(collected), "--episode", "5", "--output", str(out)])
    assert e.value.code == 2 and not out.exists()
    assert main(["export", "mcap", str(collected), "--episode", "1", "--output", str(out)]) == 0
    assert out.with_suffix(".yaml").exists()
    root = tmp_path / "back"
    assert main(["import", "mcap", str(out), "--config", str(out.with_suffix(".yaml")), "--root", str(root)]) == 0
    ia, ib = LeRobotDataset(repo_id, root=collected, episodes=[1]), LeRobotDataset("local/back", root=root)
    a, b = ia.hf_dataset.with_format("numpy"), ib.hf_dataset.with_format("numpy")
    assert len(a) == len(b) > 20 and ib.meta.tasks.index[0] == ia.meta.tasks.index[int(np.asarray(a["task_index"])[0])]
    assert np.asarray(a["observation.agents_mask"]).sum() > 100  # the episode has agents with histories

    def col(t, k):
        return np.asarray(t[k])

    for key, atol in (("observation.state", 2e-3), ("observation.agents", 1e-4), ("observation.agents_mask", 0),
                      ("action", 1e-6), ("risk.min_dist", 1e-5), ("risk.ttc", 1e-5), ("risk.score", 1e-5),
                      ("timestamp", 1e-6), ("next.done", 0)):
        np.testing.assert_allclose(col(b, key).astype(float), col(a, key).astype(float), atol=atol, err_msg=key)
    ida, idb = col(a, "observation.agents_id"), col(b, "observation.agents_id")
    assert ((ida >= 0) == (idb >= 0)).all()
    pairs = {(x, y) for x, y in zip(ida[ida >= 0], idb[idb >= 0])}
    assert len(pairs) == len({x for x, _ in pairs}) == len({y for _, y in pairs})  # the same identities, relabelled
    for t in (0, len(a) - 1):  # video frames decode to the same pixels that were exported (PNG is lossless)
        np.testing.assert_allclose(ib[t]["observation.images.topdown"], ia[t]["observation.images.topdown"], atol=1 / 255 + 1e-6)


def test_bc_trains_on_imported_dataset(logs, tmp_path):
    root = tmp_path / "fox"
    assert main(["import", "mcap", str(logs / "pb.mcap"), "--config", str(_yaml(tmp_path, FOXGLOVE)),
                 "--root", str(root)]) == 0
    out = tmp_path / "bc"
    assert main(["train", "--policy", "bc", "--dataset", str(root), "--steps", "3", "--batch-size", "8",
                 "--output", str(out)]) == 0
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").exists()
    shutil.rmtree(out)


def test_round_trip_raw_profile(logs, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = yaml.safe_load(yaml.safe_dump(SENSORS))
    data["features"] = [f for f in data["features"] if f["key"] != "png"]
    root = tmp_path / "raw"
    assert main(["import", "mcap", str(logs / "ros2.mcap"), "--config", str(_yaml(tmp_path, data)),
                 "--root", str(root)]) == 0
    out = tmp_path / "raw.mcap"
    assert main(["export", "mcap", str(root), "--episode", "0", "--output", str(out)]) == 0
    assert yaml.safe_load(out.with_suffix(".yaml").read_text())["profile"] == "raw"
    back = tmp_path / "back"
    assert main(["import", "mcap", str(out), "--config", str(out.with_suffix(".yaml")), "--root", str(back)]) == 0
    a, b = LeRobotDataset("local/raw", root=root), LeRobotDataset("local/back", root=back)
    assert len(a) == len(b) == 30 and set(a.meta.features) == set(b.meta.features)
    ta, tb = a.hf_dataset.with_format("numpy"), b.hf_dataset.with_format("numpy")
    for key in ("observation.odom", "observation.imu", "observation.scan", "observation.points", "timestamp"):
        np.testing.assert_allclose(np.asarray(tb[key]), np.asarray(ta[key]), atol=1e-6, err_msg=key)
    np.testing.assert_array_equal(b[5]["observation.images.raw"], a[5]["observation.images.raw"])


def test_absent_optional_topics_use_driving_defaults(logs):
    cfg = parse_config({"fps": 10, "features": [
        ROS2["features"][0],
        {"key": "agents", "topic": "/tracks", "extractor": "scene_update", "feeds": "agents", "required": False},
        {"key": "cmd", "topic": "/nothere", "extractor": "twist", "feeds": "action", "required": False},
        {"key": "scan", "topic": "/scan2", "extractor": "laser_scan", "feeds": "risk", "required": False}]})
    (frames, _), = process_file(logs / "ros2.mcap", cfg).episodes
    f = frames[10]
    assert (f["observation.agents_id"] == -1).all() and f["observation.agents_mask"].sum() == 0
    assert f["risk.min_dist"][0] == 100.0 and f["risk.ttc"][0] == 10.0 and f["risk.score"][0] == 0.0
    np.testing.assert_allclose(f["action"], [0.0, 0.0], atol=1e-4)  # derived from the ego: constant speed, straight
    np.testing.assert_allclose(f["observation.goal"], frames[-1]["observation.state"][:2])
    route = f["observation.route"].reshape(30, 2)[f["observation.route_mask"] > 0]
    np.testing.assert_allclose(np.linalg.norm(np.diff(route, axis=0), axis=-1), 3.0, atol=1e-4)  # 3 m spacing
