"""Sampled episodes -> LeRobot frames with the collectors' feature names (docs/DATASETS.md, docs/MCAP.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ilkit.datasets.mcap.config import ImportConfig, McapInputError
from ilkit.datasets.mcap.resample import SampledEpisode


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _diff(values: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Backward differences per frame (forward on the first frame; 0 for a single frame)."""
    if len(values) < 2:
        return np.zeros_like(values)
    d = np.diff(values, axis=0) / dt[:, None]
    return np.concatenate([d[:1], d])


def ego_states(ego: np.ndarray, times: np.ndarray, cfg: ImportConfig) -> np.ndarray:
    """(n, 11) STATE_NAMES from (n, 5) x, y, yaw, vx, vy (NaN velocity: differenced positions)."""
    dt_real = np.maximum(np.diff(times) / 1e9, 1e-6)
    vel = ego[:, 3:5].copy()
    missing = np.isnan(vel).any(-1)
    if missing.any():
        vel[missing] = _diff(ego[:, :2], dt_real)[missing]
    dt = 1.0 / cfg.fps  # the collectors' definition: differences over one frame, zero on the first
    acc = np.vstack([np.zeros((1, 2)), np.diff(vel, axis=0) / dt])
    yaw_rate = np.concatenate([[0.0], _wrap(np.diff(ego[:, 2])) / dt])
    n = len(ego)
    return np.column_stack([ego[:, 0], ego[:, 1], _wrap(ego[:, 2]), vel, np.hypot(vel[:, 0], vel[:, 1]), acc, yaw_rate,
                            np.full(n, cfg.ego_size[0]), np.full(n, cfg.ego_size[1])])


def bicycle_actions(speed: np.ndarray, yaw_rate: np.ndarray, fps: int, wheelbase: float) -> np.ndarray:
    """(acceleration, steering): forward difference of speed (last frame repeats), atan(L * yaw_rate / speed)."""
    acc = np.diff(speed, append=speed[-1:]) * fps
    if len(acc) > 1:
        acc[-1] = acc[-2]
    steer = np.where(np.abs(speed) > 0.1, np.arctan(wheelbase * yaw_rate / np.where(speed == 0, 1, speed)), 0.0)
    return np.column_stack([acc, steer])


def _agent_tracks(values: list[Any], times: np.ndarray) -> list[dict[str, np.ndarray]]:
    """Per frame {id: [x, y, yaw, vx, vy, length, width]}, unknown velocities from per-id differences."""
    frames = [{aid: v.copy() for aid, v in (vals or [])} for vals in values]
    for t, cur in enumerate(frames):
        for aid, v in cur.items():
            if not np.isnan(v[3:5]).any():
                continue
            prev, nxt = (frames[t - 1].get(aid) if t else None), (frames[t + 1].get(aid) if t + 1 < len(frames) else None)
            if prev is not None:
                v[3:5] = (v[:2] - prev[:2]) / max((times[t] - times[t - 1]) / 1e9, 1e-6)
            elif nxt is not None:
                v[3:5] = (nxt[:2] - v[:2]) / max((times[t + 1] - times[t]) / 1e9, 1e-6)
            else:
                v[3:5] = 0.0
    return frames


def agent_features(values: list[Any], times: np.ndarray, states: np.ndarray) -> list[dict[str, np.ndarray]]:
    """observation.agents/_mask/_id per frame with the collectors' tracker (nearest 32 within 50 m, history 5)."""
    from ilkit.collectors.highway.context import AgentTracker

    tracker, keys, out = AgentTracker(), {}, []
    for frame, state in zip(_agent_tracks(values, times), states):
        ids = np.array([keys.setdefault(aid, len(keys)) for aid in frame], dtype=np.int64)
        rows = np.array([v for v in frame.values()], dtype=np.float64).reshape(-1, 7)
        rows[:, 2] = _wrap(rows[:, 2])
        tracker.update(ids, rows)
        out.append(tracker.nearest(state[:2]))
    return out


def _route(xy: np.ndarray, t: int, points: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The ego's own future path from frame t, resampled every `spacing` m (hindsight route)."""
    path = xy[t:]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=-1))])
    want = np.arange(points) * spacing
    n = int(np.sum(want <= s[-1] + 1e-6)) if len(path) > 1 else 1
    route = np.zeros((points, 2))
    route[:n, 0] = np.interp(want[:n], s, path[:, 0])
    route[:n, 1] = np.interp(want[:n], s, path[:, 1])
    mask = np.zeros(points)
    mask[:n] = 1.0
    return route, mask


def _stack(key: str, values: list[Any], source: str) -> np.ndarray:
    try:
        return np.stack([np.asarray(v, dtype=np.float64) for v in values])
    except ValueError as e:
        raise McapInputError(f"{source}: feature {key!r}: values change shape between messages ({e})") from e


def _resize(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if img.shape[:2] == tuple(shape):
        return img
    import cv2

    return cv2.resize(img, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)


def mapped_columns(ep: SampledEpisode, cfg: ImportConfig, source: str) -> dict[str, Any]:
    """Per-frame columns of the image, raw, action, risk and lidar features (the ego is the profile's)."""
    n = len(ep.times)
    cols: dict[str, Any] = {}
    for f in cfg.features:
        vals = ep.values.get(f.key)
        if f.feeds == "image":
            first = next((v for v in vals or [] if v is not None), None)
            if first is None and not f.options.get("shape"):
                raise McapInputError(f"{source}: topic {f.topic}: no image at or before any frame of the episode "
                                     f"(give the optional image feature {f.key!r} a shape: [H, W])")
            shape = tuple(f.options.get("shape") or first.shape[:2])
            blank = np.zeros((*shape, 3), np.uint8)
            cols[f.dataset_key] = [(_resize(v, shape) if v is not None else blank) for v in (vals or [None] * n)]
        elif f.feeds in ("raw", "action", "risk", "lidar") and vals is not None:
            first = next((v for v in vals if v is not None), None)
            if first is None:
                raise McapInputError(f"{source}: topic {f.topic}: no message at or before any frame of the episode "
                                     f"(optional feature {f.key!r})")
            cols[f.key] = _stack(f.key, [v if v is not None else np.zeros_like(first) for v in vals], source)
    return cols


def build_frames(ep: SampledEpisode, cfg: ImportConfig, source: str) -> list[dict[str, np.ndarray]]:
    """LeRobot frames (exact dtypes, flat structured features) of one sampled episode."""
    from ilkit.collectors.highway import context as ctx
    from ilkit.collectors.highway.risk import SAFE_DIST, TTC_MAX, risk_labels, risk_score
    from ilkit.datasets.schema import flatten

    if cfg.profile == "drone":
        from ilkit.datasets.mcap.drone import build_drone_frames

        return build_drone_frames(ep, cfg, source)
    n = len(ep.times)
    cols = mapped_columns(ep, cfg, source)
    states = None
    if cfg.feed("ego"):
        states = ego_states(_stack("ego", ep.values[cfg.feed("ego")[0].key], source), ep.times, cfg)
        cols["observation.state"] = states
    act = cfg.feed("action")
    if act and act[0].key in cols:  # an absent optional action topic: derived below (driving profile)
        a = cols.pop(act[0].key)
        if act[0].options.get("convert") == "bicycle":  # twist (v, yaw rate) -> (acceleration, steering)
            a = bicycle_actions(a[:, 0], a[:, 1], cfg.fps, cfg.wheelbase)
        cols["action"] = a
    if cfg.profile == "raw":
        return [{k: (v[t] if isinstance(v, list) else v[t].astype(np.float32)) for k, v in cols.items()}
                for t in range(n)]

    if "action" not in cols:
        yaw_rate = np.concatenate([_wrap(np.diff(states[:, 2])) * cfg.fps, [0.0]]) if n > 1 else np.zeros(1)
        if n > 1:
            yaw_rate[-1] = yaw_rate[-2]
        cols["action"] = bicycle_actions(states[:, 5], yaw_rate, cfg.fps, cfg.wheelbase)
    if cols["action"].shape[1] != 2:
        raise McapInputError(f"{source}: the driving profile's action is (acceleration, steering); feature "
                             f"{act[0].key!r} gives {cols['action'].shape[1]} values (use convert: bicycle)")
    agent_values = ep.values.get(cfg.feed("agents")[0].key) if cfg.feed("agents") else None
    agents = agent_features(agent_values, ep.times, states) if agent_values is not None else None
    risk_cols = {}
    for f in cfg.feed("risk"):
        if f.key not in cols:  # an absent optional risk topic: computed from ego and agents
            continue
        v = cols.pop(f.key)
        if f.extractor == "laser_scan":
            risk_cols["risk.min_dist"] = v.min(axis=1)  # nearest return of the scan
        else:
            risk_cols.update({f"risk.{name}": v[:, i] for i, name in enumerate(f.names)})
    empty_agents = {"agents": np.zeros((ctx.N_AGENTS, ctx.AGENT_HISTORY, len(ctx.AGENT_FEATURES)), np.float32),
                    "mask": np.zeros((ctx.N_AGENTS, ctx.AGENT_HISTORY), np.float32),
                    "id": np.full((ctx.N_AGENTS,), -1, np.int64)}
    frames = []
    for t in range(n):
        ag = agents[t] if agents is not None else empty_agents
        state = states[t].astype(np.float32)
        risk = risk_labels(state, ag["agents"][:, 0], ag["mask"][:, 0])
        labels = {"risk.min_dist": risk["min_dist"], "risk.ttc": risk["ttc"]}
        labels.update({k: float(v[t]) for k, v in risk_cols.items() if k != "risk.score"})
        proximity = max(1 - labels["risk.ttc"] / TTC_MAX, 1 - labels["risk.min_dist"] / SAFE_DIST)
        labels["risk.score"] = float(risk_cols["risk.score"][t]) if "risk.score" in risk_cols else \
            risk_score(float(np.clip(proximity, 0.0, 1.0)), False, False)
        route, route_mask = _route(states[:, :2], t, ctx.ROUTE_POINTS, ctx.LANE_SPACING)
        frame = {
            "observation.state": state,
            "observation.agents": ag["agents"], "observation.agents_mask": ag["mask"],
            "observation.agents_id": ag["id"],
            "observation.lanes": np.zeros((ctx.N_LANES, ctx.LANE_POINTS, 2), np.float32),
            "observation.lanes_width": np.zeros((ctx.N_LANES, ctx.LANE_POINTS), np.float32),
            "observation.lanes_goal_dist": np.full((ctx.N_LANES, ctx.LANE_POINTS), -1.0, np.float32),
            "observation.lanes_mask": np.zeros((ctx.N_LANES, ctx.LANE_POINTS), np.float32),
            "observation.lanes_meta": np.full((ctx.N_LANES, len(ctx.LANE_META)), -1.0, np.float32),
            "observation.goal": states[-1, :2].astype(np.float32),
            "observation.route": route.astype(np.float32), "observation.route_mask": route_mask.astype(np.float32),
            "observation.command": np.zeros(1, np.int64),
            "action": cols["action"][t].astype(np.float32),
            **{k: np.array([v], np.float32) for k, v in labels.items()},
            "next.reward": np.zeros(1, np.float32), "next.done": np.array([t == n - 1]),
            "next.success": np.zeros(1, bool), "next.collision": np.zeros(1, bool), "next.offroad": np.zeros(1, bool),
        }
        for k, v in cols.items():
            if k not in frame:
                frame[k] = v[t] if isinstance(v, list) else v[t].astype(np.float32)
        frames.append(flatten(frame))
    return frames


def features_of(frames: list[dict[str, np.ndarray]], cfg: ImportConfig) -> dict[str, dict[str, Any]]:
    """LeRobot `features` for imported frames: the driving schema plus the mapped extra features."""
    from ilkit.datasets.schema import driving_features

    if cfg.profile == "drone":
        from ilkit.collectors.pybullet.collector import features as drone_features

        base = drone_features(images=False)
    else:
        base = driving_features(images=False) if cfg.profile == "driving" else {}
    names = {f.dataset_key: list(f.names) or None for f in cfg.features}
    out = {}
    for k, v in frames[0].items():
        if k in base:
            out[k] = base[k]
        elif v.dtype == np.uint8:
            out[k] = {"dtype": "video" if cfg.video else "image", "shape": v.shape,
                      "names": ["height", "width", "channels"]}
        else:
            out[k] = {"dtype": str(v.dtype), "shape": v.shape, "names": names.get(k)}
    return out
