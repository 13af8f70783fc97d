"""The drone profile of `ilkit import mcap`: a 3-D ego and a LiDAR -> the drone collector's features.

The LiDAR's returns (a `point_cloud` or a `laser_points` scan, sensor frame) are rotated by the ego's yaw into
world axes (the sensor is taken as level and at the drone's centre) and then go through the collector's own
functions: `observation.patch` is `distance_patch` of the returns, `observation.lidar` bins them into the
collector's 72 x 5 ray layout (nearest return per bin, no return = 10 m), and `risk.d_min`, `risk.score` are
`lidar_d_min` and `risk_label` of those ranges (docs/MCAP.md, docs/DATASETS.md)."""

from __future__ import annotations

import numpy as np

from ilkit.collectors.pybullet.drone import (ELEVATIONS_DEG, LIDAR_RANGE, N_AZIMUTH, N_RAYS, distance_patch,
                                             lidar_d_min, risk_label)
from ilkit.datasets.mcap.config import ImportConfig, McapInputError
from ilkit.datasets.mcap.resample import SampledEpisode

_HALF_ELEVATION_GAP = 5.0  # deg: half the spacing of ELEVATIONS_DEG; a return farther from every layer is not binned


def bin_lidar(vectors: np.ndarray) -> np.ndarray:
    """Ranges (N_RAYS,) in the collector's layout (elevation-major, azimuth k * 5 deg) from return vectors (M, 3)
    in world axes relative to the drone's centre: the nearest return per bin; bins without one read LIDAR_RANGE."""
    ranges = np.full(N_RAYS, LIDAR_RANGE)
    r = np.linalg.norm(vectors, axis=1)
    keep = (r > 0) & (r < LIDAR_RANGE)
    v, r = vectors[keep], r[keep]
    if len(r) == 0:
        return ranges
    az = np.round(np.arctan2(v[:, 1], v[:, 0]) % (2 * np.pi) / (2 * np.pi / N_AZIMUTH)).astype(int) % N_AZIMUTH
    el = np.degrees(np.arcsin(np.clip(v[:, 2] / r, -1.0, 1.0)))
    layer = np.abs(el[:, None] - np.asarray(ELEVATIONS_DEG)[None]).argmin(1)
    near = np.abs(el - np.asarray(ELEVATIONS_DEG)[layer]) <= _HALF_ELEVATION_GAP
    np.minimum.at(ranges, layer[near] * N_AZIMUTH + az[near], r[near])
    return ranges


def _world_vectors(points: np.ndarray, yaw: float) -> np.ndarray:
    """Sensor-frame returns (flat, zero rows = padding) -> (M, 3) vectors in world axes."""
    p = points.reshape(-1, 3)
    p = p[np.any(p != 0, axis=1) & np.isfinite(p).all(1)]
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]])


def _velocities(pos: np.ndarray, vel: np.ndarray, times: np.ndarray) -> np.ndarray:
    missing = np.isnan(vel).any(-1)
    if missing.any():
        if len(pos) < 2:
            vel = np.where(missing[:, None], 0.0, vel)
        else:
            dt = np.maximum(np.diff(times) / 1e9, 1e-6)
            d = np.diff(pos, axis=0) / dt[:, None]
            vel = vel.copy()
            vel[missing] = np.concatenate([d[:1], d])[missing]
    return vel


def _commands(pos: np.ndarray, fps: int) -> np.ndarray:
    """The kinematic model's command u_t = (p_{t+1} - p_t) * fps (the last frame repeats the one before)."""
    if len(pos) < 2:
        return np.zeros((len(pos), 3))
    u = np.diff(pos, axis=0) * fps
    return np.concatenate([u, u[-1:]])


def build_drone_frames(ep: SampledEpisode, cfg: ImportConfig, source: str) -> list[dict[str, np.ndarray]]:
    """LeRobot frames with the drone collector's keys (collector.features) plus any mapped image/raw feature."""
    from ilkit.datasets.mcap.frames import _stack, mapped_columns

    ego_map, lidar_map = cfg.feed("ego")[0], cfg.feed("lidar")[0]
    ego = _stack(ego_map.key, ep.values[ego_map.key], source)
    if ego.shape[1] != 7:
        raise McapInputError(f"{source}: topic {ego_map.topic}: the drone profile's ego needs (x, y, z, vx, vy, vz, "
                             f"yaw); got {ego.shape[1]} values")
    cols = mapped_columns(ep, cfg, source)
    pos, yaw = ego[:, :3], ego[:, 6]
    vel = _velocities(pos, ego[:, 3:6], ep.times)
    scans = cols.pop(lidar_map.key)
    act = cfg.feed("action")
    if act and act[0].key in cols:
        u = cols.pop(act[0].key)
        if u.shape[1] < 3:
            raise McapInputError(f"{source}: topic {act[0].topic}: the drone's action is a 3-D velocity command; "
                                 f"{act[0].key!r} gives {u.shape[1]} values (use twist_stamped)")
        u = u[:, :3]
        if act[0].frame == "body":
            c, s = np.cos(yaw), np.sin(yaw)
            u = np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]])
    else:
        u = _commands(pos, cfg.fps)
    goal = pos[-1]
    n = len(ep.times)
    frames = []
    for t in range(n):
        vectors = _world_vectors(scans[t], float(yaw[t]))
        ranges = bin_lidar(vectors)
        d_min = lidar_d_min(ranges, cfg.radius)
        frame = {
            "observation.state": np.concatenate([pos[t], vel[t]]).astype(np.float32),
            "observation.goal": goal.astype(np.float32),
            "observation.goal_delta": (goal - pos[t]).astype(np.float32),
            "observation.lidar": ranges.astype(np.float32),
            "observation.patch": distance_patch(pos[t], pos[t] + vectors),
            "action": u[t].astype(np.float32),
            "risk.d_min": np.array([d_min], np.float32),
            "risk.score": np.array([risk_label(d_min)], np.float32),
            "next.reward": np.zeros(1, np.float32), "next.done": np.array([t == n - 1]),
            "next.success": np.zeros(1, bool), "next.collision": np.zeros(1, bool),
        }
        for k, v in cols.items():
            frame[k] = v[t] if isinstance(v, list) else v[t].astype(np.float32)
        frames.append(frame)
    return frames
