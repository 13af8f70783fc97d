"""Closed-loop rollouts as MCAP with Foxglove schemas (`ilkit eval` writes rollouts.mcap beside rollouts.rrd).

Per scene `S` (scenario_seed) and method `M` (docs/MCAP.md, *Export*):
    /S/map         foxglove.SceneUpdate, once at t = 0: lanes, the route, the goal and the expert's reference path
    /S/M/ego       foxglove.PoseInFrame per frame (x, y, heading; frame `world`)
    /S/M/scene     foxglove.SceneUpdate per frame: the ego cube (role=ego) and a cube per other vehicle
    /S/M/action    JSON per executed step: acceleration, steering
    /S/M/outcome   JSON once, at the last frame: outcome, collision, offroad, success
Every scene starts at t = 0 and frames are 1/fps apart, so a scene's methods play side by side.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ilkit.eval.rollout import EpisodeLog
from ilkit.eval.rollout_viz import entity_name, scene_name

_JSON_SCHEMA = json.dumps({"type": "object"}).encode()


def _map_message(log: EpisodeLog, reference: np.ndarray | None):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    scene = SceneUpdate()

    def strip(eid: str, points: np.ndarray, rgb: tuple[float, float, float], thickness: float) -> None:
        line = scene.entities.add(frame_id="world", id=eid).lines.add(type=0, thickness=thickness)  # LINE_STRIP
        line.color.r, line.color.g, line.color.b, line.color.a = (*rgb, 1.0)
        for x, y in np.asarray(points, np.float64).reshape(-1, 2):
            line.points.add(x=float(x), y=float(y))

    for i, lane in enumerate(log.lanes):
        strip(f"lane{i}", lane, (0.6, 0.6, 0.6), 0.15)
    if len(log.route):
        strip("route", log.route, (0.3, 0.6, 1.0), 0.4)
    if reference is not None and len(reference):
        strip("expert", reference, (0.95, 0.95, 0.95), 0.25)
    goal = scene.entities.add(frame_id="world", id="goal").spheres.add()
    goal.pose.position.x, goal.pose.position.y = float(log.goal[0]), float(log.goal[1])
    goal.size.x = goal.size.y = goal.size.z = 3.0
    goal.color.r, goal.color.a = 1.0, 1.0
    return scene


def save_rollouts_mcap(path: Path, runs: dict[str, list[EpisodeLog]], references: dict[tuple, np.ndarray],
                       fps: int) -> None:
    """Write `runs` (method label -> its episodes) and the expert `references` (by scene key) to an MCAP file."""
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    from ilkit.datasets.mcap.exporter import scene_message

    def stamp(t: int) -> int:
        return int(round(t * 1e9 / fps))

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="ilkit")
        pb = {cls: register_schema(w, cls) for cls in (PoseInFrame, SceneUpdate)}
        json_schema = w.register_schema("ilkit.Record", "jsonschema", _JSON_SCHEMA)
        chans: dict[str, int] = {}

        def put(topic: str, data: bytes, t_ns: int, schema_id: int, encoding: str) -> None:
            if topic not in chans:
                chans[topic] = w.register_channel(topic, encoding, schema_id)
            w.add_message(chans[topic], log_time=t_ns, publish_time=t_ns, data=data)

        mapped: set[str] = set()
        for method, logs in runs.items():
            for log in logs:
                scene = scene_name(log)
                if scene not in mapped:
                    mapped.add(scene)
                    msg = _map_message(log, references.get(log.scene.key))
                    put(f"/{scene}/map", msg.SerializeToString(), 0, pb[SceneUpdate], "protobuf")
                base = f"/{scene}/{entity_name(method)}"
                for t, (s, others) in enumerate(zip(log.states, log.agents)):
                    t_ns = stamp(t)
                    pose = PoseInFrame(frame_id="world")
                    pose.timestamp.FromNanoseconds(t_ns)
                    pose.pose.position.x, pose.pose.position.y = float(s[0]), float(s[1])
                    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(s[2] / 2), math.cos(s[2] / 2)
                    put(f"{base}/ego", pose.SerializeToString(), t_ns, pb[PoseInFrame], "protobuf")
                    agents = {i: np.array([a[0], a[1], a[2], np.nan, np.nan, a[3], a[4]]) for i, a in enumerate(others)}
                    put(f"{base}/scene", scene_message(t_ns, s, agents, None, None).SerializeToString(), t_ns,
                        pb[SceneUpdate], "protobuf")
                for t, (acc, steer) in enumerate(log.actions):
                    put(f"{base}/action", json.dumps({"acceleration": float(acc), "steering": float(steer)}).encode(),
                        stamp(t), json_schema, "json")
                record = {"outcome": log.outcome, "collision": log.collision, "offroad": log.offroad,
                          "success": log.success}
                put(f"{base}/outcome", json.dumps(record).encode(), stamp(len(log.states) - 1), json_schema, "json")
        w.finish()
