"""The YAML mapping config of `ilkit import mcap`: which topics become which features (docs/MCAP.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ilkit.datasets.mcap.extractors import EXTRACTORS

FEEDS = ("ego", "agents", "image", "action", "risk", "lidar", "raw")
PROFILES = ("driving", "drone", "raw")
LIDAR_EXTRACTORS = ("point_cloud", "laser_points")
EGO_3D_EXTRACTORS = ("odometry_xyz", "pose_xyz")
RISK_NAMES = ("min_dist", "ttc", "score")


class McapInputError(ValueError):
    """Bad input (config or MCAP file): the message names the file and topic; the CLI exits with code 2."""


@dataclass(frozen=True)
class FeatureMap:
    """One topic -> one feature."""

    key: str
    topic: str
    feeds: str
    extractor: str | None = None
    fields: tuple[str, ...] = ()
    type: str | None = None
    max_age: float = 0.25  # s: an older message is stale
    stamp: str | None = None  # per-topic override of time.stamp
    required: bool = True  # missing/stale makes the frame bad; else the last value (or zeros) is used
    units: str = ""
    frame: str = ""
    names: tuple[str, ...] = ()
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def dataset_key(self) -> str:
        """The LeRobot feature this map writes (ego/agents/action/lidar feed the collectors' own keys)."""
        if self.feeds == "image":
            return self.key if self.key.startswith("observation.images.") else f"observation.images.{self.key}"
        return {"ego": "observation.state", "agents": "observation.agents", "action": "action",
                "lidar": "observation.lidar"}.get(self.feeds, self.key)


@dataclass(frozen=True)
class ImportConfig:
    features: tuple[FeatureMap, ...]
    fps: int = 10
    task: str = "imported MCAP log"
    robot_type: str = "vehicle"
    profile: str = "driving"  # driving | drone: that collector's full schema; raw: only the mapped features
    stamp: str = "header"  # header (falls back to log time when absent/zero) | log
    grid: str = "uniform"  # uniform | reference
    reference: str | None = None  # feature key whose messages define the frames (grid: reference)
    tolerance: float = 0.02  # s: reference grid: a reference message must lie this close to its tick
    out_of_order: str = "sort"  # sort | error
    max_gap: float = 1.0  # s: a longer silence of a required topic splits the episode
    split_topic: str | None = None  # every message on it starts a new episode
    min_frames: int = 2
    on_stale: str = "drop"  # drop (the frame; the episode is cut there) | end (the episode)
    ego_size: tuple[float, float] = (5.0, 2.0)  # m: length, width
    wheelbase: float = 2.7  # m: bicycle model for derived actions
    radius: float = 0.18  # m: the drone's radius (drone profile: d_min = nearest return - radius)
    video: bool = False
    source: str = ""

    @property
    def topics(self) -> list[str]:
        return sorted({f.topic for f in self.features} | ({self.split_topic} if self.split_topic else set()))

    def feed(self, name: str) -> list[FeatureMap]:
        return [f for f in self.features if f.feeds == name]


def _choice(where: str, value: Any, options: tuple[str, ...]) -> str:
    if value not in options:
        raise McapInputError(f"{where}: {value!r} is not one of {', '.join(options)}")
    return value


def _feature(i: int, raw: Any, fps: int, source: str) -> FeatureMap:
    where = f"{source}: features[{i}]"
    if not isinstance(raw, dict):
        raise McapInputError(f"{where}: expected a mapping with key, topic, feeds, extractor or field")
    raw = dict(raw)
    for req in ("key", "topic"):
        if not raw.get(req):
            raise McapInputError(f"{where}: missing {req!r}")
    where = f"{source}: feature {raw['key']!r} (topic {raw['topic']})"
    feeds = _choice(f"{where}: feeds", raw.pop("feeds", "raw"), FEEDS)
    extractor, fields_ = raw.pop("extractor", None), raw.pop("field", None)
    if (extractor is None) == (fields_ is None):
        raise McapInputError(f"{where}: give exactly one of 'extractor' ({', '.join(EXTRACTORS)}) or 'field'")
    if extractor is not None:
        _choice(f"{where}: extractor", extractor, tuple(EXTRACTORS))
    fields_ = tuple([fields_] if isinstance(fields_, str) else fields_ or ())
    if feeds == "raw" and not str(raw["key"]).replace("_", "").replace(".", "").isalnum():
        raise McapInputError(f"{where}: key must be a dotted feature name like observation.imu")
    stamp = raw.pop("stamp", None)
    if stamp is not None:
        _choice(f"{where}: stamp", stamp, ("header", "log"))
    if feeds == "ego" and not raw.get("required", True):
        raise McapInputError(f"{where}: the ego feature is always required")
    names = tuple(raw.get("names") or ())
    if feeds == "risk" and extractor != "laser_scan" and (not names or not set(names) <= set(RISK_NAMES)):
        raise McapInputError(f"{where}: a risk feature needs names from {', '.join(RISK_NAMES)} (one per value)")
    known = {"key", "topic", "type", "max_age", "required", "units", "frame", "names"}
    options = {k: v for k, v in raw.items() if k not in known}
    return FeatureMap(key=str(raw["key"]), topic=str(raw["topic"]), feeds=feeds, extractor=extractor, fields=fields_,
                      type=raw.get("type"), max_age=float(raw.get("max_age", 2.5 / fps)), stamp=stamp,
                      required=bool(raw.get("required", True)), units=str(raw.get("units", "")),
                      frame=str(raw.get("frame", "")), names=names, options=options)


def parse_config(data: Any, source: str = "<config>") -> ImportConfig:
    """Validate a parsed YAML mapping; every problem is a McapInputError naming `source` and the entry."""
    if not isinstance(data, dict) or not data.get("features"):
        raise McapInputError(f"{source}: expected a mapping with a non-empty 'features' list")
    fps = data.get("fps", 10)
    if not isinstance(fps, int) or fps < 1:
        raise McapInputError(f"{source}: fps must be a positive integer, got {fps!r}")
    time_, eps, ego = data.get("time") or {}, data.get("episodes") or {}, data.get("ego") or {}
    feats = tuple(_feature(i, f, fps, source) for i, f in enumerate(data["features"]))
    keys = [f.key for f in feats]
    if len(set(keys)) != len(keys):
        raise McapInputError(f"{source}: duplicate feature keys in {keys}")
    for single in ("ego", "agents", "action", "lidar"):
        if sum(f.feeds == single for f in feats) > 1:
            raise McapInputError(f"{source}: more than one feature feeds {single!r}")
    cfg = ImportConfig(
        features=feats, fps=fps, task=str(data.get("task", ImportConfig.task)),
        robot_type=str(data.get("robot_type", ImportConfig.robot_type)),
        profile=_choice(f"{source}: profile", data.get("profile", "driving"), PROFILES),
        stamp=_choice(f"{source}: time.stamp", time_.get("stamp", "header"), ("header", "log")),
        grid=_choice(f"{source}: time.grid", time_.get("grid", "uniform"), ("uniform", "reference")),
        reference=time_.get("reference"), tolerance=float(time_.get("tolerance", 0.2 / fps)),
        out_of_order=_choice(f"{source}: time.out_of_order", time_.get("out_of_order", "sort"), ("sort", "error")),
        max_gap=float(eps.get("max_gap", 1.0)), split_topic=eps.get("split_topic"),
        min_frames=int(eps.get("min_frames", 2)),
        on_stale=_choice(f"{source}: episodes.on_stale", eps.get("on_stale", "drop"), ("drop", "end")),
        ego_size=tuple(float(v) for v in ego.get("size", (5.0, 2.0))), wheelbase=float(ego.get("wheelbase", 2.7)),
        radius=float(ego.get("radius", 0.18)),
        video=bool(data.get("video", False)), source=source)
    if cfg.grid == "reference" and cfg.reference not in keys:
        raise McapInputError(f"{source}: time.grid is 'reference' but time.reference {cfg.reference!r} "
                             f"is not a feature key ({', '.join(keys)})")
    if cfg.profile in ("driving", "drone") and not cfg.feed("ego"):
        raise McapInputError(f"{source}: profile {cfg.profile!r} needs a feature that feeds 'ego' (or set profile: raw)")
    if cfg.profile == "drone":
        _check_drone(cfg, source)
    elif cfg.feed("lidar"):
        raise McapInputError(f"{source}: feeds 'lidar' belongs to the drone profile (set profile: drone)")
    return cfg


def _check_drone(cfg: ImportConfig, source: str) -> None:
    ego, lidar = cfg.feed("ego")[0], cfg.feed("lidar")
    if ego.extractor not in EGO_3D_EXTRACTORS:
        raise McapInputError(f"{source}: feature {ego.key!r} (topic {ego.topic}): the drone profile needs a 3-D ego "
                             f"extractor ({', '.join(EGO_3D_EXTRACTORS)})")
    if not lidar or lidar[0].extractor not in LIDAR_EXTRACTORS or not lidar[0].required:
        raise McapInputError(f"{source}: the drone profile needs one required feature that feeds 'lidar' with "
                             f"extractor {' or '.join(LIDAR_EXTRACTORS)} (observation.lidar, patch and risk)")
    if cfg.feed("agents") or cfg.feed("risk"):
        raise McapInputError(f"{source}: the drone profile derives its risk from the LiDAR and has no agents; "
                             f"drop the features that feed 'agents' or 'risk'")
    if not cfg.radius > 0:
        raise McapInputError(f"{source}: ego.radius must be positive, got {cfg.radius}")


def load_config(path: Path) -> ImportConfig:
    """Read and validate a mapping config file."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise McapInputError(f"{path}: cannot read config: {e.strerror or e}") from e
    except yaml.YAMLError as e:
        raise McapInputError(f"{path}: invalid YAML: {e}") from e
    return parse_config(data, str(path))
