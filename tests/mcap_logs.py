"""Synthetic MCAP logs for the MCAP tests and benchmark, written with the mcap writer APIs.

A known ego motion: straight line at heading THETA and SPEED from ORIGIN, starting at T0; other agents drive
parallel to it. ROS 2 CDR logs use standard ROS 2 message definitions; Foxglove logs use the well-known
schemas as protobuf (foxglove-schemas-protobuf) or JSON.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

T0 = 1_700_000_000 * 10**9  # ns
THETA = 0.3  # rad
SPEED = 10.0  # m/s
ORIGIN = (5.0, -2.0)

_SEP = "\n" + "=" * 80 + "\n"
_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_POINT = "float64 x\nfloat64 y\nfloat64 z"
_QUAT = "float64 x\nfloat64 y\nfloat64 z\nfloat64 w"
_POSE = "Point position\nQuaternion orientation"
_TWIST = "Vector3 linear\nVector3 angular"


def _msgdef(main: str, deps: dict[str, str]) -> str:
    return main + "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in deps.items())


_GEO = {"geometry_msgs/Point": _POINT, "geometry_msgs/Quaternion": _QUAT, "geometry_msgs/Pose": _POSE,
        "geometry_msgs/Vector3": _POINT, "geometry_msgs/Twist": _TWIST}
_STD = {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME}
ROS2_DEFS = {
    "nav_msgs/msg/Odometry": _msgdef(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist",
        {**_STD, "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
         "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance", **_GEO}),
    "geometry_msgs/msg/PoseStamped": _msgdef("std_msgs/Header header\nPose pose", {**_STD, **_GEO}),
    "geometry_msgs/msg/TwistStamped": _msgdef("std_msgs/Header header\nTwist twist", {**_STD, **_GEO}),
    "geometry_msgs/msg/Twist": _msgdef(_TWIST, {"geometry_msgs/Vector3": _POINT}),
    "sensor_msgs/msg/Imu": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
        "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
        "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance",
        {**_STD, "geometry_msgs/Quaternion": _QUAT, "geometry_msgs/Vector3": _POINT}),
    "sensor_msgs/msg/LaserScan": _msgdef(
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
        "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
        "float32[] ranges\nfloat32[] intensities", _STD),
    "sensor_msgs/msg/PointCloud2": _msgdef(
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n"
        "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense",
        {**_STD, "sensor_msgs/PointField": "uint8 INT8=1\nuint8 FLOAT32=7\nstring name\nuint32 offset\n"
                                           "uint8 datatype\nuint32 count"}),
    "sensor_msgs/msg/Image": _msgdef(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
        "uint32 step\nuint8[] data", _STD),
    "sensor_msgs/msg/CompressedImage": _msgdef("std_msgs/Header header\nstring format\nuint8[] data", _STD),
    "std_msgs/msg/String": "string data",
}


def ego_at(t: float) -> tuple[float, float, float]:
    """Known ego pose (x, y, yaw) at t seconds after T0."""
    return ORIGIN[0] + SPEED * t * math.cos(THETA), ORIGIN[1] + SPEED * t * math.sin(THETA), THETA


def agent_at(i: int, t: float) -> tuple[float, float, float, float, float]:
    """Known pose and world velocity (x, y, yaw, vx, vy) of agent i: 8(i+1) m ahead of the ego, slower, odd ones
    3 m to the side."""
    v = SPEED - 2.0 - i
    ahead, side = 8.0 * (i + 1), 3.0 * (i % 2)
    x0 = ORIGIN[0] + ahead * math.cos(THETA) - side * math.sin(THETA)
    y0 = ORIGIN[1] + ahead * math.sin(THETA) + side * math.cos(THETA)
    return x0 + v * t * math.cos(THETA), y0 + v * t * math.sin(THETA), THETA, v * math.cos(THETA), v * math.sin(THETA)


def image_at(k: int, h: int = 12, w: int = 16) -> np.ndarray:
    """A known RGB test image for message k."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (k * 7) % 256
    img[..., 1] = np.arange(w, dtype=np.uint8)[None] * 10
    img[..., 2] = np.arange(h, dtype=np.uint8)[:, None] * 20
    return img


def _quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nanosec": ns % 10**9}


def _times(seconds: float, hz: float, skip: tuple[float, float] | None) -> list[float]:
    ts = [k / hz for k in range(int(round(seconds * hz)) + 1)]
    return [t for t in ts if skip is None or not skip[0] <= t < skip[1]]


def write_ros2(path: Path, seconds: float = 3.0, gap: tuple[float, float] | None = None,
               swap_odom: int | None = None, duplicate_odom: int | None = None, unknown_schema: bool = False,
               sensors: bool = True, marker_at: float | None = None, odom_hz: float = 20.0) -> Path:
    """ROS 2 CDR log: /odom 20 Hz, /cmd_vel 10 Hz, and with `sensors` /pose, /twist, /imu, /scan, /points,
    /camera/image (rgb8), /camera/compressed (png) at 10 Hz. Faults: `gap` (s range with no messages on any
    topic), `swap_odom` (odom k's header stamp exchanged with k+1's), `duplicate_odom` (odom k written
    twice), `unknown_schema` (an extra /odom_custom channel in an unknown encoding), `marker_at` (a
    /episode_marker std_msgs/String)."""
    import cv2
    from mcap_ros2.writer import Writer

    path = Path(path)
    with open(path, "wb") as f:
        w = Writer(f)
        s = {name: w.register_msgdef(name, text) for name, text in ROS2_DEFS.items()}
        odom_t = _times(seconds, odom_hz, gap)
        stamps = [T0 + int(round(t * 1e9)) for t in odom_t]
        if swap_odom is not None:
            stamps[swap_odom], stamps[swap_odom + 1] = stamps[swap_odom + 1], stamps[swap_odom]
        for k, t in enumerate(odom_t):
            x, y, yaw = ego_at(t)
            msg = {"header": {"stamp": _stamp(stamps[k]), "frame_id": "odom"}, "child_frame_id": "base_link",
                   "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": _quat(yaw)},
                            "covariance": [0.0] * 36},
                   "twist": {"twist": {"linear": {"x": SPEED, "y": 0.0, "z": 0.0},
                                       "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": [0.0] * 36}}
            log = T0 + int(round(t * 1e9)) + 1_000_000  # logged 1 ms after the stamp
            for _ in range(2 if k == duplicate_odom else 1):
                w.write_message("/odom", s["nav_msgs/msg/Odometry"], msg, log_time=log)
        for k, t in enumerate(_times(seconds, 10.0, gap)):
            ns, log = T0 + int(round(t * 1e9)), T0 + int(round(t * 1e9)) + 2_000_000
            header = {"stamp": _stamp(ns), "frame_id": "base_link"}
            w.write_message("/cmd_vel", s["geometry_msgs/msg/Twist"],
                            {"linear": {"x": SPEED + 0.1 * k, "y": 0.0, "z": 0.0},
                             "angular": {"x": 0.0, "y": 0.0, "z": 0.05}}, log_time=log)
            if not sensors:
                continue
            x, y, yaw = ego_at(t)
            w.write_message("/pose", s["geometry_msgs/msg/PoseStamped"],
                            {"header": header, "pose": {"position": {"x": x, "y": y, "z": 0.0},
                                                        "orientation": _quat(yaw)}}, log_time=log)
            w.write_message("/twist", s["geometry_msgs/msg/TwistStamped"],
                            {"header": header, "twist": {"linear": {"x": SPEED, "y": 0.0, "z": 0.0},
                                                         "angular": {"x": 0.0, "y": 0.0, "z": 0.01 * k}}},
                            log_time=log)
            w.write_message("/imu", s["sensor_msgs/msg/Imu"],
                            {"header": header, "orientation": _quat(yaw), "orientation_covariance": [0.0] * 9,
                             "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.02 * k},
                             "angular_velocity_covariance": [0.0] * 9,
                             "linear_acceleration": {"x": 0.5, "y": 0.0, "z": 9.81},
                             "linear_acceleration_covariance": [0.0] * 9}, log_time=log)
            ranges = [2.0 + 0.01 * k + 0.1 * b for b in range(8)]
            ranges[3] = float("inf")  # no return
            w.write_message("/scan", s["sensor_msgs/msg/LaserScan"],
                            {"header": header, "angle_min": -math.pi, "angle_max": math.pi * 3 / 4,
                             "angle_increment": math.pi / 4, "time_increment": 0.0, "scan_time": 0.1,
                             "range_min": 0.1, "range_max": 30.0, "ranges": ranges, "intensities": []},
                            log_time=log)
            pts = np.array([[3.0 + k, 0.0, 0.5], [1.0, 1.0, 0.0], [0.5, 0.0, 0.0]], np.float32)
            w.write_message("/points", s["sensor_msgs/msg/PointCloud2"],
                            {"header": header, "height": 1, "width": len(pts),
                             "fields": [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1}
                                        for i, n in enumerate("xyz")],
                             "is_bigendian": False, "point_step": 12, "row_step": 12 * len(pts),
                             "data": pts.tobytes(), "is_dense": True}, log_time=log)
            img = image_at(k)
            w.write_message("/camera/image", s["sensor_msgs/msg/Image"],
                            {"header": header, "height": img.shape[0], "width": img.shape[1], "encoding": "rgb8",
                             "is_bigendian": 0, "step": img.shape[1] * 3, "data": img.tobytes()}, log_time=log)
            png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))[1].tobytes()
            w.write_message("/camera/compressed", s["sensor_msgs/msg/CompressedImage"],
                            {"header": header, "format": "png", "data": png}, log_time=log)
        if marker_at is not None:
            w.write_message("/episode_marker", s["std_msgs/msg/String"], {"data": "split"},
                            log_time=T0 + int(marker_at * 1e9))
        if unknown_schema:
            raw = w._writer
            sid = raw.register_schema("acme/Odom", "acme-idl", b"opaque")
            cid = raw.register_channel("/odom_custom", "acme-bin", sid)
            raw.add_message(cid, log_time=T0, publish_time=T0, data=b"\x00\x01", sequence=0)
        w.finish()
    return path


def truncate(path: Path, keep: float = 0.6) -> Path:
    """Cut a file to `keep` of its bytes (a recording that died mid-write)."""
    data = Path(path).read_bytes()
    Path(path).write_bytes(data[: int(len(data) * keep)])
    return path


def _scene_entities(t: float, ns: int, n_agents: int) -> list[dict]:
    out = []
    for i in range(n_agents):
        x, y, yaw, vx, vy = agent_at(i, t)
        out.append({"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": "world",
                    "id": f"car{i}", "frame_locked": False,
                    "metadata": [{"key": "vx", "value": repr(vx)}, {"key": "vy", "value": repr(vy)}],
                    "cubes": [{"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": _quat(yaw)},
                               "size": {"x": 4.5, "y": 1.8, "z": 1.5}, "color": {"r": 1, "g": 0, "b": 0, "a": 1}}]})
    return out


def write_foxglove_protobuf(path: Path, seconds: float = 3.0, n_agents: int = 3, hz: float = 10.0) -> Path:
    """Foxglove protobuf log: /ego foxglove.PoseInFrame, /scene foxglove.SceneUpdate (agents),
    /camera foxglove.CompressedImage (png), all at `hz`."""
    import cv2
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from google.protobuf import json_format
    from mcap_protobuf.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        for k, t in enumerate(_times(seconds, hz, None)):
            ns = T0 + int(round(t * 1e9))
            x, y, yaw = ego_at(t)
            pose = json_format.ParseDict({"frame_id": "world", "pose": {"position": {"x": x, "y": y, "z": 0.0},
                                                                        "orientation": _quat(yaw)}}, PoseInFrame())
            pose.timestamp.FromNanoseconds(ns)
            w.write_message("/ego", pose, log_time=ns, publish_time=ns)
            entities = [{k: v for k, v in e.items() if k != "timestamp"} for e in _scene_entities(t, ns, n_agents)]
            scene = json_format.ParseDict({"entities": entities}, SceneUpdate())
            for e in scene.entities:
                e.timestamp.FromNanoseconds(ns)
            w.write_message("/scene", scene, log_time=ns, publish_time=ns)
            png = cv2.imencode(".png", cv2.cvtColor(image_at(k), cv2.COLOR_RGB2BGR))[1].tobytes()
            img = CompressedImage(frame_id="cam", data=png, format="png")
            img.timestamp.FromNanoseconds(ns)
            w.write_message("/camera", img, log_time=ns, publish_time=ns)
        w.finish()
    return Path(path)


def write_foxglove_json(path: Path, seconds: float = 3.0, n_agents: int = 2, hz: float = 10.0) -> Path:
    """Foxglove JSON log (jsonschema): /ego foxglove.PoseInFrame, /scene foxglove.SceneUpdate, /camera
    foxglove.CompressedImage (PNG, base64 as in Foxglove's JSON), /action (a plain JSON object with
    acceleration, steering)."""
    import base64

    import cv2
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="ilkit-tests")
        schema = json.dumps({"type": "object"}).encode()
        ids = {topic: w.register_channel(topic, "json", w.register_schema(name, "jsonschema", schema))
               for topic, name in (("/ego", "foxglove.PoseInFrame"), ("/scene", "foxglove.SceneUpdate"),
                                   ("/camera", "foxglove.CompressedImage"), ("/action", "ilkit.Action"))}
        for k, t in enumerate(_times(seconds, hz, None)):
            ns = T0 + int(round(t * 1e9))
            ts = {"sec": ns // 10**9, "nsec": ns % 10**9}
            x, y, yaw = ego_at(t)
            msgs = {"/ego": {"timestamp": ts, "frame_id": "world",
                             "pose": {"position": {"x": x, "y": y, "z": 0}, "orientation": _quat(yaw)}},
                    "/scene": {"deletions": [], "entities": _scene_entities(t, ns, n_agents)},
                    "/camera": {"timestamp": ts, "frame_id": "cam", "format": "png", "data": base64.b64encode(
                        cv2.imencode(".png", cv2.cvtColor(image_at(k), cv2.COLOR_RGB2BGR))[1].tobytes()).decode()},
                    "/action": {"acceleration": 0.1 * k, "steering": -0.01 * k}}
            for topic, msg in msgs.items():
                w.add_message(ids[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode(), sequence=k)
        w.finish()
    return Path(path)
