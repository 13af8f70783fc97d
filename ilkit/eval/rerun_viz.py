"""`ilkit viz`: one episode of an ilkit dataset in Rerun: top-down scene, camera, and time series.

Driving datasets are drawn here; drone datasets are dispatched to `ilkit.eval.drone_viz` (`log_episode`).

World frame as in the dataset (highway-env's: x right, y down, metres), which matches the y-down default
of Rerun's 2D view. Rerun 0.33's `Boxes2D` has no rotation, so oriented vehicle boxes are drawn as closed
`LineStrips2D` rectangles whose corners are computed from the heading.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from ilkit.collectors.highway.risk import box_corners
from ilkit.datasets.info import DatasetError, load_metadata
from ilkit.datasets.schema import IMAGE_KEY, LAYOUTS

APP_ID = "ilkit"
FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"
_VECTOR_KEYS = ("observation.state", "observation.agents", "observation.agents_mask", "observation.agents_id",
                "observation.lanes", "observation.lanes_mask", "observation.lanes_meta", "observation.goal",
                "observation.route", "observation.route_mask", "observation.command", "action",
                "risk.min_dist", "risk.ttc", "risk.score", "timestamp", "frame_index")
_SCALARS = {"action/acceleration": ("action", 0), "action/steering": ("action", 1),
            "speed": ("observation.state", 5), "command": ("observation.command", 0),
            "risk/min_dist": ("risk.min_dist", 0), "risk/ttc": ("risk.ttc", 0), "risk/score": ("risk.score", 0)}
_ROUTE_LANE, _OTHER_LANE = (80, 160, 255), (150, 150, 150)
_AGENT, _EGO = (255, 170, 0), (40, 220, 90)


class ViewerError(RuntimeError):
    """The Rerun viewer cannot be started here (no display, or no `rerun` executable)."""


def _require_display() -> None:
    if sys.platform == "linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("no display to show the Rerun viewer on")


def _spawn_viewer(blueprint) -> None:
    import rerun as rr

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    try:
        rr.spawn(executable_path=exe, default_blueprint=blueprint)
    except RuntimeError as e:
        raise ViewerError(str(e).splitlines()[0]) from None


def box_outline(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray,
                width: np.ndarray) -> np.ndarray:
    """Closed rectangle outlines (N, 5, 2) of vehicles centred at (x, y) and oriented along `heading`."""
    corners = box_corners(np.stack([x, y], -1), heading, length, width)
    return np.concatenate([corners, corners[:, :1]], axis=1)


def load_episode(root: Path, repo_id: str, episode: int) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """The episode's vector columns (logical layouts, one row per frame) and its HWC uint8 camera frames."""
    meta = load_metadata(root, repo_id)
    if not 0 <= episode < meta.total_episodes:
        raise DatasetError(f"episode {episode} out of range: the dataset has {meta.total_episodes} episodes")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id, root=root, episodes=[episode])
    cols = ds.hf_dataset.select_columns(list(_VECTOR_KEYS)).with_format("numpy")[:]
    n = len(cols["timestamp"])
    data = {k: v.reshape(n, *(LAYOUTS.get(k) or (-1,))) for k, v in cols.items()}
    images = []
    if IMAGE_KEY in meta.video_keys or IMAGE_KEY in meta.image_keys:
        for i in range(n):
            chw = ds[i][IMAGE_KEY].numpy()
            images.append((chw.transpose(1, 2, 0) * 255).round().clip(0, 255).astype(np.uint8))
    return data, images


def _blueprint(with_camera: bool):
    import rerun.blueprint as rrb

    plots = rrb.Vertical(rrb.TimeSeriesView(origin="plots/action", name="action"),
                         rrb.TimeSeriesView(origin="plots/risk", name="risk"),
                         rrb.TimeSeriesView(contents=["plots/speed", "plots/command"], name="speed, command"))
    left = rrb.Spatial2DView(origin="world", name="top-down (world frame)")
    if with_camera:
        left = rrb.Vertical(left, rrb.Spatial2DView(origin="camera", name="camera"), row_shares=[2, 1])
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[3, 2]), collapse_panels=True)


def _log_scene(data: dict[str, np.ndarray], i: int) -> None:
    import rerun as rr

    lanes = data["observation.lanes"][i]
    mask = data["observation.lanes_mask"][i] > 0
    on_route = data["observation.lanes_meta"][i, :, 0] > 0
    keep = [j for j in range(len(lanes)) if mask[j].sum() >= 2]
    rr.log("world/lanes", rr.LineStrips2D([lanes[j][mask[j]] for j in keep], radii=0.15,
                                          colors=[_ROUTE_LANE if on_route[j] else _OTHER_LANE for j in keep]))
    route = data["observation.route"][i][data["observation.route_mask"][i] > 0]
    rr.log("world/route", rr.LineStrips2D([route], radii=0.4, colors=[(80, 160, 255, 120)]))
    rr.log("world/goal", rr.Points2D([data["observation.goal"][i]], radii=1.5, colors=[(255, 60, 60)],
                                     labels=["goal"]))
    now = data["observation.agents"][i, :, 0]
    valid = data["observation.agents_mask"][i, :, 0] > 0
    a = now[valid]
    rr.log("world/agents", rr.LineStrips2D(box_outline(a[:, 0], a[:, 1], a[:, 2], a[:, 5], a[:, 6]),
                                           radii=0.2, colors=_AGENT,
                                           labels=[str(k) for k in data["observation.agents_id"][i][valid]]))
    s = data["observation.state"][i]
    rr.log("world/ego/box", rr.LineStrips2D(box_outline(*(s[[k]] for k in (0, 1, 2, 9, 10))), radii=0.25,
                                            colors=_EGO, labels=["ego"]))
    rr.log("world/ego/trail", rr.LineStrips2D([data["observation.state"][: i + 1, :2]], radii=0.2, colors=_EGO))


def log_episode(root: Path, repo_id: str, episode: int, save: Path | None = None) -> None:
    """Log episode `episode` to Rerun: saved to `save` (.rrd, headless), else streamed to a spawned viewer.

    Raises DatasetError for a bad dataset or episode, ViewerError when no viewer can be spawned.
    Drone datasets (simulator `pybullet`) go to `ilkit.eval.drone_viz` (3-D site, LiDAR, risk plots)."""
    from ilkit.eval.drone_viz import is_drone_dataset

    if is_drone_dataset(root):
        from ilkit.eval.drone_viz import log_episode as log_drone_episode

        return log_drone_episode(root, repo_id, episode, save=save)
    if save is None:
        _require_display()
    data, images = load_episode(root, repo_id, episode)
    series = {path: data[key][:, col] for path, (key, col) in _SCALARS.items()}
    record_episode(f"{repo_id}/episode-{episode}", save, _blueprint(bool(images)), data, images, "topdown",
                   _log_scene, series)


def record_episode(recording_id: str, save: Path | None, blueprint, data: dict[str, np.ndarray], images: list,
                   camera: str, log_frame: Callable[[dict, int], None], series: dict[str, np.ndarray],
                   log_static: Callable[[], None] | None = None) -> None:
    """One episode's recording, saved to `save` or streamed to a spawned viewer: `log_static()` once, then per
    frame (frame and time timelines) `log_frame(data, i)` and the camera image, then each plot path's per-frame
    values as one scalar column."""
    import rerun as rr

    rr.init(APP_ID, recording_id=recording_id)
    if save is not None:
        rr.save(save, default_blueprint=blueprint)
    else:
        _spawn_viewer(blueprint)
    if log_static is not None:
        log_static()
    frames, seconds = data["frame_index"].ravel(), data["timestamp"].ravel().astype(np.float64)
    for i in range(len(frames)):
        rr.set_time(FRAME_TIMELINE, sequence=int(frames[i]))
        rr.set_time(TIME_TIMELINE, duration=float(seconds[i]))
        log_frame(data, i)
        if images:
            rr.log(f"camera/{camera}", rr.Image(images[i]))
    indexes = [rr.TimeColumn(FRAME_TIMELINE, sequence=frames), rr.TimeColumn(TIME_TIMELINE, duration=seconds)]
    for path, values in series.items():
        rr.send_columns(f"plots/{path}", indexes=indexes,
                        columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))
    rr.disconnect()
