"""`ilkit viz` for drone datasets (`drone-construction`, simulator `pybullet`): one episode in Rerun 3-D.

`ilkit viz DATASET --episode N [--save F.rrd]` reaches this module through `rerun_viz.log_episode`, which
dispatches on the dataset's collection metadata (`"simulator": "pybullet"`) or its robot type.

World frame as in the dataset (x east, y north, z up, metres), declared with `ViewCoordinates.RIGHT_HAND_Z_UP`.
Logged:
- static (once): the site (`world/site`, the episode's `generate_site(seed)` mesh, coloured by part kind),
  the ground (`world/ground`), the start and the goal with its success sphere (`world/start`, `world/goal`);
- per frame: the drone sphere (`world/drone`), its path so far (`world/path/<k>`: one growing strip per
  `PATH_CHUNK` frames, so the logged data stays linear in the episode length), the LiDAR returns
  (`world/lidar`, from `observation.lidar` and `drone.DIRECTIONS`, starting at the drone centre; returns in
  the patch's altitude slice are highlighted), the 7 x 7 patch cells at the drone's altitude coloured by
  their distance (`world/patch`), the onboard camera (`camera/onboard`) when the dataset has it, and the
  outcome events (`events`);
- time series: `plots/risk/score`, `plots/risk/d_min`, `plots/speed` (|v|), `plots/command/{vx,vy,vz}`
  (`action`, the expert's command) and `plots/goal_distance`.

Importing this module is cheap (numpy only); rerun, LeRobot and the site generator load when it runs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ilkit.datasets.info import DatasetError, load_metadata

SIMULATOR = "pybullet"
ROBOT_TYPES = ("pybullet-kinematic-quadrotor",)
IMAGE_KEY = "observation.images.onboard"
PATH_CHUNK = 60  # frames per path strip entity (1 s at 60 Hz)
_VECTOR_KEYS = ("observation.state", "observation.goal", "observation.goal_delta", "observation.lidar",
                "observation.patch", "action", "risk.d_min", "risk.score", "next.success", "next.collision",
                "timestamp", "frame_index")
_PART_COLOURS = {"upright": (150, 160, 180), "ledger": (150, 160, 180), "pallet": (176, 128, 70),
                 "beam": (120, 110, 140), "cylinder": (210, 150, 40), "pipe": (110, 130, 120)}
_DRONE, _PATH, _GOAL, _START = (40, 220, 90), (40, 220, 90, 200), (255, 60, 60), (80, 160, 255)
_LIDAR, _LIDAR_SLICE = (90, 200, 255), (255, 90, 200)


def is_drone_dataset(root: Path) -> bool:
    """Whether `root` holds a drone (pybullet) dataset: its collection metadata, else its robot type.

    Unreadable metadata answers False, leaving the error to the driving viewer's own checks."""
    root = Path(root)
    try:
        from ilkit.datasets.writer import read_collection_meta

        simulator = read_collection_meta(root).get("simulator")
        if simulator is not None:
            return simulator == SIMULATOR
        return json.loads((root / "meta/info.json").read_text()).get("robot_type") in ROBOT_TYPES
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        return False


def episode_entry(root: Path, episode: int) -> dict[str, Any]:
    """The episode's line of meta/ilkit_episodes.jsonl (scenario, seed, env_config, ...), or {}."""
    from ilkit.datasets.writer import read_episode_log

    log = read_episode_log(root)
    return next((e for e in log if e.get("episode_index") == episode), log[episode] if episode < len(log) else {})


def load_episode(root: Path, repo_id: str, episode: int) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """The episode's vector columns (one row per frame) and its HWC uint8 onboard camera frames (or [])."""
    meta = load_metadata(root, repo_id)
    if not 0 <= episode < meta.total_episodes:
        raise DatasetError(f"episode {episode} out of range: the dataset has {meta.total_episodes} episodes")
    missing = [k for k in _VECTOR_KEYS if k not in meta.features]
    if missing:
        raise DatasetError(f"{root} is not an ilkit drone dataset (missing {', '.join(missing)})")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, episodes=[episode])
    cols = ds.hf_dataset.select_columns(list(_VECTOR_KEYS)).with_format("numpy")[:]
    n = len(cols["timestamp"])
    data = {k: np.asarray(v).reshape(n, -1) for k, v in cols.items()}
    images = []
    if IMAGE_KEY in meta.video_keys or IMAGE_KEY in meta.image_keys:
        for i in range(n):
            chw = ds[i][IMAGE_KEY].numpy()
            images.append((chw.transpose(1, 2, 0) * 255).round().clip(0, 255).astype(np.uint8))
    return data, images


def site_mesh(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The site of `seed` as (vertices (V, 3), triangles (T, 3), outward vertex normals (V, 3), colours (V, 3))."""
    from ilkit.collectors.pybullet.site import generate_site, part_mesh

    layout = generate_site(seed)
    normals, colours = [], []
    for part in layout.parts:
        v, f = part_mesh(part)
        face = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n = np.zeros_like(v)
        for k in range(3):
            np.add.at(n, f[:, k], face)
        outward = v - part.centre
        n = np.where((n * outward).sum(1, keepdims=True) < 0, -n, n)  # windings differ between primitives
        n = np.where(np.linalg.norm(n, axis=1, keepdims=True) < 1e-12, outward, n)
        normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
        colours.append(np.tile(_PART_COLOURS.get(part.kind, (160, 160, 160)), (len(v), 1)))
    normals, colours = np.concatenate(normals), np.concatenate(colours).astype(np.uint8)
    if len(normals) != len(layout.vertices):
        raise AssertionError("site parts and merged mesh disagree")  # part_mesh is what generate_site merges
    return layout.vertices, layout.indices.reshape(-1, 3), normals, colours


def _blueprint(with_camera: bool):
    import rerun.blueprint as rrb

    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="plots/risk", name="risk (score, d_min m)"),
        rrb.TimeSeriesView(contents=["plots/speed", "plots/goal_distance"], name="speed m/s, goal distance m"),
        rrb.TimeSeriesView(origin="plots/command", name="command (action) m/s"))
    left = rrb.Spatial3DView(origin="world", name="site (world frame, z up)")
    if with_camera:
        left = rrb.Vertical(left, rrb.Spatial2DView(origin="camera", name="onboard camera"), row_shares=[3, 1])
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[3, 2]), collapse_panels=True)


def _colormap(t: np.ndarray) -> np.ndarray:
    """t in [0, 1] -> red (0) .. yellow .. green (1), uint8 RGB."""
    t = np.clip(np.asarray(t, np.float64), 0, 1)[:, None]
    red = np.array([230.0, 40, 40])
    yellow = np.array([240.0, 210, 40])
    green = np.array([40.0, 200, 80])
    c = np.where(t < 0.5, red + (yellow - red) * (t / 0.5), yellow + (green - yellow) * ((t - 0.5) / 0.5))
    return c.round().astype(np.uint8)


def _log_static(data: dict[str, np.ndarray], entry: dict[str, Any]) -> None:
    import rerun as rr

    from ilkit.collectors.pybullet.drone import DRONE_RADIUS
    from ilkit.collectors.pybullet.site import SITE_SIZE

    rr.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if "seed" in entry:
        vertices, triangles, normals, colours = site_mesh(int(entry["seed"]))
        rr.log("world/site", rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, vertex_normals=normals,
                                       vertex_colors=colours, face_rendering="DoubleSided"), static=True)
    s = SITE_SIZE
    rr.log("world/ground", rr.Mesh3D(vertex_positions=[[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]],
                                     triangle_indices=[[0, 1, 2], [0, 2, 3]], vertex_normals=[[0, 0, 1]] * 4,
                                     albedo_factor=(95, 90, 80), face_rendering="DoubleSided"), static=True)
    radius = float(entry.get("env_config", {}).get("success_radius", 0.5))
    goal = data["observation.goal"][0]
    rr.log("world/goal", rr.Ellipsoids3D(centers=[goal], half_sizes=[[radius] * 3], colors=[(*_GOAL, 60)],
                                         fill_mode="TransparentFillMajorWireframe", labels=["goal"]), static=True)
    rr.log("world/start", rr.Points3D([data["observation.state"][0, :3]], radii=DRONE_RADIUS / 2, colors=[_START],
                                      labels=["start"]), static=True)


def _log_frame(data: dict[str, np.ndarray], i: int) -> None:
    import rerun as rr

    from ilkit.collectors.pybullet.drone import (
        DRONE_RADIUS, PATCH_CAP, PATCH_CENTRES, PATCH_SLICE, hit_points)

    p = data["observation.state"][i, :3].astype(np.float64)
    rr.log("world/drone", rr.Ellipsoids3D(centers=[p], half_sizes=[[DRONE_RADIUS] * 3], colors=[_DRONE],
                                          fill_mode="Solid"))
    k = i // PATH_CHUNK
    strip = data["observation.state"][max(k * PATH_CHUNK - 1, 0): i + 1, :3]
    rr.log(f"world/path/{k}", rr.LineStrips3D([strip], radii=0.03, colors=[_PATH]))
    hits = hit_points(p, data["observation.lidar"][i].astype(np.float64))
    in_slice = np.abs(hits[:, 2] - p[2]) <= PATCH_SLICE
    rr.log("world/lidar", rr.Points3D(hits, radii=0.035, colors=np.where(in_slice[:, None], _LIDAR_SLICE, _LIDAR).astype(np.uint8)))
    cells = np.concatenate([p[:2] + PATCH_CENTRES, np.full((len(PATCH_CENTRES), 1), p[2])], 1)
    rr.log("world/patch", rr.Points3D(cells, radii=0.03, colors=_colormap(data["observation.patch"][i] / PATCH_CAP)))
    if data["next.collision"][i, 0]:
        rr.log("events", rr.TextLog("collision", level="ERROR"))
    elif data["next.success"][i, 0]:
        rr.log("events", rr.TextLog("goal reached", level="INFO"))


def log_episode(root: Path, repo_id: str, episode: int, save: Path | None = None) -> None:
    """Log drone episode `episode` to Rerun: saved to `save` (.rrd, headless), else streamed to a spawned viewer.

    Raises DatasetError for a bad dataset or episode, ViewerError when no viewer can be spawned."""
    from ilkit.eval.rerun_viz import _require_display, record_episode

    if save is None:
        _require_display()
    data, images = load_episode(root, repo_id, episode)
    entry = episode_entry(root, episode)
    series = {"risk/score": data["risk.score"][:, 0], "risk/d_min": data["risk.d_min"][:, 0],
              "speed": np.linalg.norm(data["observation.state"][:, 3:6], axis=1),
              "goal_distance": np.linalg.norm(data["observation.goal_delta"], axis=1),
              **{f"command/{name}": data["action"][:, j] for j, name in enumerate(("vx", "vy", "vz"))}}
    record_episode(f"{repo_id}/episode-{episode}", save, _blueprint(bool(images)), data, images, "onboard",
                   _log_frame, series, log_static=lambda: _log_static(data, entry))
