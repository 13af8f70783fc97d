"""`ilkit export mcap`: one dataset episode -> MCAP with Foxglove schemas, plus the import config that reads it back.

Topics (docs/MCAP.md): `/ego/pose` foxglove.PoseInFrame, `/ego/odometry` foxglove.Odometry, `/scene`
foxglove.SceneUpdate (ego and agent cubes, lane and route lines), `/camera/<name>` foxglove.CompressedImage (PNG),
and JSON scalar series `/ego/state`, `/action`, `/risk`, `/<feature>` for any other vector feature.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

_DRIVING_KEYS = ("observation.state", "observation.agents", "observation.agents_mask", "observation.agents_id",
                 "observation.lanes", "observation.lanes_mask", "action", "risk.min_dist", "risk.ttc", "risk.score")
_JSON_SCHEMA = json.dumps({"type": "object"}).encode()


def _quat(msg: Any, yaw: float) -> None:
    msg.z, msg.w = math.sin(yaw / 2), math.cos(yaw / 2)


def _agents_by_frame(agents: np.ndarray, mask: np.ndarray, ids: np.ndarray) -> list[dict[int, np.ndarray]]:
    """Per frame, every agent state the episode knows for that instant: the current slots and the history of
    later frames (so an importer rebuilds the same histories)."""
    n = len(agents)
    out: list[dict[int, np.ndarray]] = [{} for _ in range(n)]
    for t in range(n):
        for slot in np.nonzero(ids[t] >= 0)[0]:
            for k in np.nonzero(mask[t, slot] > 0)[0]:
                if t - k >= 0:
                    out[t - k].setdefault(int(ids[t, slot]), agents[t, slot, k])
    return out


def scene_message(t_ns: int, state: np.ndarray, agents: dict[int, np.ndarray], lanes: np.ndarray | None,
                  lanes_mask: np.ndarray | None):
    """foxglove.SceneUpdate: the ego cube (state x, y, heading, length, width at 0, 1, 2, 9, 10), one cube per agent
    ([x, y, yaw, vx, vy, length, width]; metadata vx, vy when finite) and one line strip per masked lane."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    scene = SceneUpdate()

    def entity(eid: str, meta: dict[str, str]):
        e = scene.entities.add(frame_id="world", id=eid)
        e.timestamp.FromNanoseconds(t_ns)
        for k, v in meta.items():
            e.metadata.add(key=k, value=v)
        return e

    def cube(e, x, y, yaw, length, width, rgb):
        c = e.cubes.add()
        c.pose.position.x, c.pose.position.y = float(x), float(y)
        _quat(c.pose.orientation, float(yaw))
        c.size.x, c.size.y, c.size.z = float(length), float(width), 1.5
        c.color.r, c.color.g, c.color.b, c.color.a = (*rgb, 1.0)

    cube(entity("ego", {"role": "ego"}), state[0], state[1], state[2], state[9], state[10], (0.1, 0.6, 1.0))
    for aid, a in sorted(agents.items()):
        meta = {"vx": repr(float(a[3])), "vy": repr(float(a[4]))} if np.isfinite(a[3:5]).all() else {}
        cube(entity(f"agent{aid}", meta), a[0], a[1], a[2], a[5], a[6], (1.0, 0.4, 0.1))
    if lanes is not None:
        for i in np.nonzero(lanes_mask.any(-1))[0]:
            line = entity(f"lane{i}", {"role": "lane"}).lines.add(type=0, thickness=0.2)  # LINE_STRIP
            line.color.r = line.color.g = line.color.b = line.color.a = 0.8
            for x, y in lanes[i][lanes_mask[i] > 0]:
                line.points.add(x=float(x), y=float(y))
    return scene


def _matching_config(names: dict[str, list[str]], size: tuple[float, float] | None, fps: int, task: str,
                     robot_type: str, images: list[str], extras: list[str]) -> dict[str, Any]:
    feats: list[dict[str, Any]] = []
    if size is not None:
        feats += [{"key": "ego", "topic": "/ego/odometry", "extractor": "foxglove_odometry", "feeds": "ego",
                   "units": "m, rad, m/s", "frame": "world"},
                  {"key": "agents", "topic": "/scene", "extractor": "scene_update", "feeds": "agents",
                   "required": False, "frame": "world"},
                  {"key": "action", "topic": "/action", "field": names["action"], "feeds": "action"},
                  {"key": "risk", "topic": "/risk", "field": ["min_dist", "ttc", "score"], "feeds": "risk",
                   "names": ["min_dist", "ttc", "score"]}]
    feats += [{"key": k, "topic": f"/camera/{k.split('.')[-1]}", "extractor": "compressed_image", "feeds": "image"}
              for k in images]
    feats += [{"key": k, "topic": f"/{k}", "field": "values"} for k in extras]
    return {"fps": fps, "task": task, "robot_type": robot_type, "profile": "driving" if size else "raw",
            "time": {"stamp": "header", "grid": "uniform"}, "episodes": {"max_gap": 1.0, "min_frames": 1},
            **({"ego": {"size": list(size)}} if size else {}), "features": feats}


def export_mcap(root: Path, repo_id: str, episode: int, output: Path) -> list[Path]:
    """Write episode `episode` of the dataset at `root` to `output` (.mcap) and its import config beside it."""
    import cv2
    import yaml
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    from ilkit.datasets.info import load_metadata
    from ilkit.datasets.schema import LAYOUTS, unflatten
    from ilkit.datasets.writer import read_episode_log

    meta = load_metadata(root, repo_id)
    if not 0 <= episode < meta.total_episodes:
        raise ValueError(f"{root}: no episode {episode} (the dataset has {meta.total_episodes})")
    ds = LeRobotDataset(repo_id, root=root, episodes=[episode])
    feats = meta.features
    images = [k for k, f in feats.items() if f["dtype"] in ("image", "video")]
    vectors = [k for k, f in feats.items() if f["dtype"] in ("float32", "float64", "int64", "bool")
               and k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")]
    table = ds.hf_dataset.with_format("numpy")
    n = len(table)
    cols = {k: np.asarray(table[k]).reshape(n, *feats[k]["shape"]) for k in vectors}
    cols = {k: unflatten(k, v) if k in LAYOUTS else v for k, v in cols.items()}
    log = {e.get("episode_index"): e for e in read_episode_log(root)}
    base = int(log.get(episode, {}).get("start_time_ns", 0))  # an imported episode keeps its log time
    stamps = [base + int(round(i * 1e9 / meta.fps)) for i in np.asarray(table["frame_index"])]
    driving = all(k in cols for k in _DRIVING_KEYS)
    family = _driving_family(feats) if driving else set()
    extras = [k for k in vectors if k not in family]
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with open(output, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="ilkit")
        pb = {cls: register_schema(w, cls) for cls in (PoseInFrame, Odometry, SceneUpdate, CompressedImage)}
        chans: dict[str, int] = {}

        def put(topic: str, data: bytes, t_ns: int, schema_id: int, encoding: str) -> None:
            if topic not in chans:
                chans[topic] = w.register_channel(topic, encoding, schema_id)
            w.add_message(chans[topic], log_time=t_ns, publish_time=t_ns, data=data)

        json_schemas: dict[str, int] = {}

        def put_json(topic: str, name: str, obj: dict, t_ns: int) -> None:
            if name not in json_schemas:
                json_schemas[name] = w.register_schema(name, "jsonschema", _JSON_SCHEMA)
            put(topic, json.dumps(obj).encode(), t_ns, json_schemas[name], "json")

        by_frame = (_agents_by_frame(cols["observation.agents"], cols["observation.agents_mask"],
                                     cols["observation.agents_id"]) if driving else None)
        state_names = feats.get("observation.state", {}).get("names") or []
        action_names = list(feats.get("action", {}).get("names") or ["acceleration", "steering"])
        for t, t_ns in enumerate(stamps):
            if driving:
                s = cols["observation.state"][t].astype(np.float64)
                pose = PoseInFrame(frame_id="world")
                pose.timestamp.FromNanoseconds(t_ns)
                pose.pose.position.x, pose.pose.position.y = s[0], s[1]
                _quat(pose.pose.orientation, s[2])
                put("/ego/pose", pose.SerializeToString(), t_ns, pb[PoseInFrame], "protobuf")
                odo = Odometry(frame_id="world", body_frame_id="ego")
                odo.timestamp.FromNanoseconds(t_ns)
                odo.pose.CopyFrom(pose.pose)
                c, sn = math.cos(s[2]), math.sin(s[2])
                odo.linear_velocity.x, odo.linear_velocity.y = c * s[3] + sn * s[4], -sn * s[3] + c * s[4]
                odo.angular_velocity.z = s[8]
                put("/ego/odometry", odo.SerializeToString(), t_ns, pb[Odometry], "protobuf")
                scene = scene_message(t_ns, s, by_frame[t], cols["observation.lanes"][t], cols["observation.lanes_mask"][t])
                put("/scene", scene.SerializeToString(), t_ns, pb[SceneUpdate], "protobuf")
                put_json("/ego/state", "ilkit.EgoState", dict(zip(state_names, map(float, s))), t_ns)
                put_json("/action", "ilkit.Action", dict(zip(action_names, map(float, cols["action"][t]))), t_ns)
                put_json("/risk", "ilkit.Risk", {k: float(cols[f"risk.{k}"][t][0]) for k in ("min_dist", "ttc", "score")},
                         t_ns)
            for k in extras:
                put_json(f"/{k}", "ilkit.Vector", {"values": np.asarray(cols[k][t], np.float64).reshape(-1).tolist()},
                         t_ns)
        for k in images:
            for t, t_ns in enumerate(stamps):
                img = ds[t][k]  # CHW float in [0, 1] (LeRobot's decoding)
                rgb = (np.asarray(img).transpose(1, 2, 0) * 255.0 + 0.5).astype(np.uint8)
                msg = CompressedImage(frame_id=k.split(".")[-1], format="png",
                                      data=cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes())
                msg.timestamp.FromNanoseconds(t_ns)
                put(f"/camera/{k.split('.')[-1]}", msg.SerializeToString(), t_ns, pb[CompressedImage], "protobuf")
        w.finish()
    size = tuple(float(v) for v in cols["observation.state"][0][9:11]) if driving else None
    tasks = meta.tasks
    task = tasks.index[tasks["task_index"] == int(np.asarray(table["task_index"])[0])][0]
    config = _matching_config({"action": action_names}, size, meta.fps, str(task), meta.robot_type or "vehicle",
                              images, extras)
    cfg_path = output.with_suffix(".yaml")
    cfg_path.write_text(f"# import config matching {output.name} (ilkit export mcap)\n" + yaml.safe_dump(config, sort_keys=False))
    return [output, cfg_path]


def _driving_family(feats: dict[str, Any]) -> set[str]:
    """Keys of the driving schema (exported as poses, scene entities and the JSON series above)."""
    from ilkit.datasets.schema import driving_features

    return set(driving_features(images=False)) & set(feats)
