"""Extractors: one decoded MCAP message -> a numpy value (documented in docs/MCAP.md).

Decoded messages come in three shapes: ROS 2 CDR messages (attribute access), protobuf messages (attribute
access) and Foxglove JSON messages (dicts). `get_field` reads a dotted path from any of them, so one
extractor serves a schema in every encoding (e.g. `foxglove.SceneUpdate` as JSON, protobuf or ROS 2 CDR).

Every extractor returns positions in metres, angles in radians (yaw from +x towards +y, wrapped), velocities
in m/s and in the *world* (message) frame, unless its table row in docs/MCAP.md says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

# PointField datatypes (sensor_msgs/PointField) -> numpy dtypes
_POINT_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_IMAGE_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8UC1": 1, "8UC3": 3}


class ExtractError(ValueError):
    """A message lacks what its extractor needs (the caller names the file and topic)."""


def get_field(msg: Any, path: str) -> Any:
    """`a.b.c` (or `a.b[2]`) from a decoded ROS 2/protobuf object or a JSON dict."""
    obj = msg
    for part in path.split("."):
        name, _, index = part.partition("[")
        try:
            obj = obj[name] if isinstance(obj, dict) else getattr(obj, name)
            if index:
                obj = obj[int(index.rstrip("]"))]
        except (KeyError, AttributeError, IndexError, TypeError) as e:
            raise ExtractError(f"message has no field {path!r}") from e
    return obj


def _has(msg: Any, name: str) -> bool:
    return name in msg if isinstance(msg, dict) else hasattr(msg, name)


def stamp_ns(msg: Any) -> int | None:
    """Header stamp (ROS 2 `header.stamp`, Foxglove `timestamp`, a SceneUpdate's first entity) in ns, or None."""
    if _has(msg, "header"):
        t = get_field(msg, "header.stamp")
    elif _has(msg, "timestamp"):
        t = get_field(msg, "timestamp")
    elif _has(msg, "entities") and len(get_field(msg, "entities")):  # foxglove.SceneUpdate: first entity's
        t = get_field(msg, "entities[0].timestamp")
    else:
        return None
    if isinstance(t, dict):  # Foxglove JSON: {"sec", "nsec"}
        ns = int(t.get("sec", 0)) * 10**9 + int(t.get("nsec", 0))
    elif _has(t, "nanosec"):  # ROS 2 builtin_interfaces/Time
        ns = int(t.sec) * 10**9 + int(t.nanosec)
    else:  # google.protobuf.Timestamp
        ns = int(t.seconds) * 10**9 + int(t.nanos)
    return ns or None


def yaw_of(q: Any) -> float:
    """Yaw (rotation about z) of a quaternion with fields x, y, z, w."""
    x, y, z, w = (float(get_field(q, k)) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _vec3(v: Any) -> list[float]:
    return [float(get_field(v, k)) for k in ("x", "y", "z")]


def _pose(p: Any) -> list[float]:
    return [float(get_field(p, "position.x")), float(get_field(p, "position.y")), yaw_of(get_field(p, "orientation"))]


def _body_to_world(pose: list[float], vx_body: float, vy_body: float) -> list[float]:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return [*pose, c * vx_body - s * vy_body, s * vx_body + c * vy_body]


# Ego-pose extractors return (x, y, yaw, vx, vy) in the world frame; NaN velocity = unknown (differenced later).

def odometry(msg: Any) -> np.ndarray:
    """nav_msgs/Odometry: pose in `header.frame_id`, twist in `child_frame_id` (body), rotated to the world."""
    pose = _pose(get_field(msg, "pose.pose"))
    lin = get_field(msg, "twist.twist.linear")
    return np.array(_body_to_world(pose, float(get_field(lin, "x")), float(get_field(lin, "y"))))


def foxglove_odometry(msg: Any) -> np.ndarray:
    """foxglove.Odometry: pose in `frame_id`, `linear_velocity` in the body frame, rotated to the world."""
    pose = _pose(get_field(msg, "pose"))
    lin = get_field(msg, "linear_velocity")
    return np.array(_body_to_world(pose, float(get_field(lin, "x")), float(get_field(lin, "y"))))


def pose_stamped(msg: Any) -> np.ndarray:
    """geometry_msgs/PoseStamped (and foxglove.PoseInFrame): pose only; velocity from differences."""
    return np.array([*_pose(get_field(msg, "pose")), np.nan, np.nan])


def _rotate(q: Any, v: list[float]) -> list[float]:
    """Vector v rotated by unit quaternion q (fields x, y, z, w): body frame -> world frame."""
    x, y, z, w = (float(get_field(q, k)) for k in ("x", "y", "z", "w"))
    u = np.array([x, y, z])
    vec = np.asarray(v, dtype=np.float64)
    return (vec + 2.0 * np.cross(u, np.cross(u, vec) + w * vec)).tolist()


# 3-D ego extractors (the drone profile) return (x, y, z, vx, vy, vz, yaw) in the world frame; NaN velocity =
# unknown (differenced later).

def odometry_xyz(msg: Any) -> np.ndarray:
    """nav_msgs/Odometry in 3-D: position, body-frame linear twist rotated to the world by the full attitude."""
    pose = get_field(msg, "pose.pose")
    q = get_field(pose, "orientation")
    vel = _rotate(q, _vec3(get_field(msg, "twist.twist.linear")))
    return np.array(_vec3(get_field(pose, "position")) + vel + [yaw_of(q)])


def pose_xyz(msg: Any) -> np.ndarray:
    """geometry_msgs/PoseStamped and foxglove.PoseInFrame in 3-D: position and yaw; velocity from differences."""
    pose = get_field(msg, "pose")
    return np.array(_vec3(get_field(pose, "position")) + [np.nan] * 3 + [yaw_of(get_field(pose, "orientation"))])


def twist(msg: Any) -> np.ndarray:
    """geometry_msgs/Twist (cmd_vel): (linear.x m/s, angular.z rad/s) in the body frame."""
    return np.array([float(get_field(msg, "linear.x")), float(get_field(msg, "angular.z"))])


def twist_stamped(msg: Any) -> np.ndarray:
    """geometry_msgs/TwistStamped: (linear xyz m/s, angular xyz rad/s) in `header.frame_id`."""
    return np.array(_vec3(get_field(msg, "twist.linear")) + _vec3(get_field(msg, "twist.angular")))


def imu(msg: Any) -> np.ndarray:
    """sensor_msgs/Imu: (ax, ay, az m/s², wx, wy, wz rad/s, yaw rad) in the sensor frame."""
    return np.array(_vec3(get_field(msg, "linear_acceleration")) + _vec3(get_field(msg, "angular_velocity"))
                    + [yaw_of(get_field(msg, "orientation"))])


def _scan_beams(msg: Any, beams: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A LaserScan's raw ranges at `beams` angles over [-pi, pi) by nearest beam (NaN where the scan has no beam
    there), the angles, range_min and range_max."""
    ranges = np.asarray(get_field(msg, "ranges"), dtype=np.float64)
    if ranges.size == 0:
        raise ExtractError("LaserScan has no ranges")
    rmin, rmax = float(get_field(msg, "range_min")), float(get_field(msg, "range_max"))
    a0, da = float(get_field(msg, "angle_min")), float(get_field(msg, "angle_increment"))
    want = -math.pi + 2 * math.pi * np.arange(beams) / beams
    idx = np.round(((want - a0) % (2 * math.pi)) / (da or 1.0)).astype(int)
    r = np.full(beams, np.nan)
    ok = (idx >= 0) & (idx < ranges.size)
    r[ok] = ranges[idx[ok]]
    return r, want, rmin, rmax


@dataclass(frozen=True)
class LaserScanExtractor:
    """sensor_msgs/LaserScan: `beams` ranges (m) resampled over [-pi, pi) by nearest beam; no return -> range_max."""

    beams: int

    def __call__(self, msg: Any) -> np.ndarray:
        r, _, rmin, rmax = _scan_beams(msg, self.beams)
        return np.where(np.isfinite(r) & (r >= rmin) & (r <= rmax), r, rmax)


@dataclass(frozen=True)
class LaserPointsExtractor:
    """sensor_msgs/LaserScan as points: (x, y, 0) in the scan plane (m, sensor frame) of the returns inside
    [range_min, range_max) at `beams` angles over [-pi, pi) (nearest beam); rows without a return are zeros."""

    beams: int

    def __call__(self, msg: Any) -> np.ndarray:
        r, want, rmin, rmax = _scan_beams(msg, self.beams)
        hit = np.isfinite(r) & (r >= rmin) & (r < rmax)
        out = np.zeros((self.beams, 3))
        out[hit, 0], out[hit, 1] = r[hit] * np.cos(want[hit]), r[hit] * np.sin(want[hit])
        return out.reshape(-1)


@dataclass(frozen=True)
class PointCloudExtractor:
    """sensor_msgs/PointCloud2: the `points` nearest (x, y, z) points in m, nearest first, zero-padded."""

    points: int

    def __call__(self, msg: Any) -> np.ndarray:
        fields = {get_field(f, "name"): f for f in get_field(msg, "fields")}
        if not {"x", "y", "z"} <= set(fields):
            raise ExtractError("PointCloud2 lacks x, y, z fields")
        endian = ">" if get_field(msg, "is_bigendian") else "<"
        dtype = np.dtype({"names": ["x", "y", "z"],
                          "formats": [endian + _POINT_DTYPES[int(get_field(fields[k], "datatype"))] for k in "xyz"],
                          "offsets": [int(get_field(fields[k], "offset")) for k in "xyz"],
                          "itemsize": int(get_field(msg, "point_step"))})
        n = int(get_field(msg, "width")) * int(get_field(msg, "height"))
        raw = np.frombuffer(bytes(get_field(msg, "data")), dtype=dtype, count=n)
        xyz = np.stack([raw["x"], raw["y"], raw["z"]], -1).astype(np.float64)
        xyz = xyz[np.isfinite(xyz).all(-1)]
        xyz = xyz[np.argsort(np.linalg.norm(xyz, axis=-1), kind="stable")][: self.points]
        out = np.zeros((self.points, 3))
        out[: len(xyz)] = xyz
        return out.reshape(-1)


def image(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8): HxWx3 uint8 RGB."""
    enc, h, w = str(get_field(msg, "encoding")), int(get_field(msg, "height")), int(get_field(msg, "width"))
    if enc not in _IMAGE_CHANNELS:
        raise ExtractError(f"unsupported image encoding {enc!r} (supported: {', '.join(_IMAGE_CHANNELS)})")
    ch = _IMAGE_CHANNELS[enc]
    step = int(get_field(msg, "step")) or w * ch
    buf = np.frombuffer(bytes(get_field(msg, "data")), np.uint8)
    if buf.size < h * step:
        raise ExtractError(f"image data has {buf.size} bytes, expected {h * step}")
    img = buf[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    if ch == 1:
        return np.repeat(img, 3, axis=-1)
    return (img[..., 2::-1] if enc.startswith("bgr") else img[..., :3]).copy()


def compressed_image(msg: Any) -> np.ndarray:
    """sensor_msgs/CompressedImage and foxglove.CompressedImage (jpeg, png, ...): HxWx3 uint8 RGB."""
    import cv2

    data = get_field(msg, "data")
    if isinstance(data, str):  # Foxglove JSON carries bytes as base64
        import base64

        data = base64.b64decode(data)
    img = cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ExtractError(f"cannot decode compressed image (format {get_field(msg, 'format')!r})")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _metadata(entity: Any) -> dict[str, str]:
    return {str(get_field(kv, "key")): str(get_field(kv, "value")) for kv in get_field(entity, "metadata")}


def scene_update(msg: Any) -> list[tuple[str, np.ndarray]]:
    """foxglove.SceneUpdate: one agent per entity with a cube: (id, [x, y, yaw, vx, vy, length, width]).

    The cube's pose and size give position, yaw and box (size.x = length, size.y = width). Velocity comes from
    the entity metadata keys `vx`, `vy` (m/s, world) when present, else NaN (differenced per id later).
    Entities without cubes (e.g. lane lines) and the entity with metadata `role=ego` are skipped.
    """
    out = []
    for entity in get_field(msg, "entities"):
        cubes = get_field(entity, "cubes")
        meta = _metadata(entity)
        if not len(cubes) or meta.get("role") == "ego":
            continue
        cube = cubes[0]
        x, y, yaw = _pose(get_field(cube, "pose"))
        vx, vy = float(meta.get("vx", "nan")), float(meta.get("vy", "nan"))
        size = get_field(cube, "size")
        out.append((str(get_field(entity, "id")),
                    np.array([x, y, yaw, vx, vy, float(get_field(size, "x")), float(get_field(size, "y"))])))
    return out


@dataclass(frozen=True)
class FieldExtractor:
    """Any message: the listed numeric fields (dotted paths), as a float vector (units as logged)."""

    paths: tuple[str, ...]

    def __call__(self, msg: Any) -> np.ndarray:
        values = []
        for p in self.paths:
            v = get_field(msg, p)
            values.extend(np.asarray(v, dtype=np.float64).reshape(-1).tolist())
        return np.array(values)


# name -> (factory(options) -> callable(message), the schema names it reads)
EXTRACTORS: dict[str, tuple[Callable[[dict], Callable[[Any], Any]], tuple[str, ...]]] = {
    "odometry": (lambda o: odometry, ("nav_msgs/Odometry",)),
    "foxglove_odometry": (lambda o: foxglove_odometry, ("foxglove.Odometry",)),
    "pose_stamped": (lambda o: pose_stamped, ("geometry_msgs/PoseStamped",)),
    "pose_in_frame": (lambda o: pose_stamped, ("foxglove.PoseInFrame",)),
    "odometry_xyz": (lambda o: odometry_xyz, ("nav_msgs/Odometry",)),
    "pose_xyz": (lambda o: pose_xyz, ("geometry_msgs/PoseStamped", "foxglove.PoseInFrame")),
    "twist": (lambda o: twist, ("geometry_msgs/Twist",)),
    "twist_stamped": (lambda o: twist_stamped, ("geometry_msgs/TwistStamped",)),
    "imu": (lambda o: imu, ("sensor_msgs/Imu",)),
    "laser_scan": (lambda o: LaserScanExtractor(int(o.get("beams", 360))), ("sensor_msgs/LaserScan",)),
    "laser_points": (lambda o: LaserPointsExtractor(int(o.get("beams", 360))), ("sensor_msgs/LaserScan",)),
    "point_cloud": (lambda o: PointCloudExtractor(int(o.get("points", 256))), ("sensor_msgs/PointCloud2",)),
    "image": (lambda o: image, ("sensor_msgs/Image",)),
    "compressed_image": (lambda o: compressed_image, ("sensor_msgs/CompressedImage", "foxglove.CompressedImage")),
    "scene_update": (lambda o: scene_update, ("foxglove.SceneUpdate", "foxglove_msgs/SceneUpdate")),
}


def normalize_type(name: str) -> str:
    """`nav_msgs/msg/Odometry` -> `nav_msgs/Odometry` (ROS 2 schema names carry `/msg/`)."""
    return name.replace("/msg/", "/")
