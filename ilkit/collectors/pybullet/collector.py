"""The drone scenario's side of `ilkit collect`: schema, env, expert and the episode loop (docs/DATASETS.md).

Frame t holds the observation at t, the expert's command at t (`action`), the risk label at t and the
`next.*` results of the executed command. With a `student`, the student's command is executed instead and
`action` is still the expert's label at the student's state (DAgger); the executed command is recoverable
as the next frame's velocity (the drone reports its last command as its velocity).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ilkit.collectors.episode import Episode
from ilkit.collectors.pybullet.drone import N_RAYS, PATCH_SIZE
from ilkit.collectors.pybullet.env import CAMERA_SIZE, FPS, SCENARIO, DroneConstructionEnv, full_config
from ilkit.collectors.pybullet.expert import ChompExpert

NAME = "pybullet"
SCENARIOS = (SCENARIO,)
ROBOT_TYPE = "pybullet-kinematic-quadrotor"
SCHEMA_VERSION = "drone-1"
IMAGE_KEY = "observation.images.onboard"
__all__ = ["FPS", "IMAGE_KEY", "SCHEMA_VERSION"]
DESCRIPTION = "fly the drone to the goal through the construction site without touching anything"
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz")


def _f32(n: int, names: Any = None) -> dict[str, Any]:
    return {"dtype": "float32", "shape": (n,), "names": names}


def features(images: bool = True) -> dict[str, dict[str, Any]]:
    """LeRobot `features` of a drone dataset (world frame: x east, y north, z up; metres, m/s)."""
    flag = {"dtype": "bool", "shape": (1,), "names": None}
    feats = {
        "observation.state": _f32(6, list(STATE_NAMES)),
        "observation.goal": _f32(3, ["x", "y", "z"]),
        "observation.goal_delta": _f32(3, ["dx", "dy", "dz"]),
        "observation.lidar": _f32(N_RAYS, {"layout": ["elevation", "azimuth"]}),
        "observation.patch": _f32(PATCH_SIZE * PATCH_SIZE, {"layout": ["row_y", "column_x"]}),
        "action": _f32(3, ["vx", "vy", "vz"]),
        "risk.d_min": _f32(1), "risk.score": _f32(1),
        "next.reward": _f32(1), "next.done": flag, "next.success": flag, "next.collision": flag,
    }
    if images:
        feats[IMAGE_KEY] = {"dtype": "video", "shape": (CAMERA_SIZE, CAMERA_SIZE, 3),
                            "names": ["height", "width", "channels"]}
    return feats


def scenario_config(scenario: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    return full_config(overrides)


def description(scenario: str) -> str:
    return DESCRIPTION


def make_env(scenario: str, images: bool, config: dict[str, Any] | None = None) -> DroneConstructionEnv:
    return DroneConstructionEnv(images=images, config=config)


def make_expert() -> ChompExpert:
    return ChompExpert()


def storage(ep: Episode) -> list[dict[str, Any]]:
    return ep.frames


def observation_frame(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The env observation under dataset keys."""
    frame = {
        "observation.state": np.concatenate([obs["position"], obs["velocity"]]).astype(np.float32),
        "observation.goal": obs["goal"], "observation.goal_delta": obs["goal_delta"],
        "observation.lidar": obs["lidar"], "observation.patch": obs["patch"],
    }
    if "camera" in obs:
        frame[IMAGE_KEY] = obs["camera"]
    return frame


def outcome_of(info: dict[str, Any]) -> str:
    if info["collision"]:
        return "collision"
    return "success" if info["is_success"] else "timeout"


def run_episode(env: DroneConstructionEnv, expert: ChompExpert, seed: int,
                student: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None) -> Episode:
    """One episode driven by the expert, or by `student` (frame -> command) with the expert labelling."""
    obs, info = env.reset(seed=seed)
    expert.reset(env)
    ep = Episode(SCENARIO, seed)
    while True:
        frame = observation_frame(obs)
        label = np.asarray(expert.act(env), np.float32)
        command = label if student is None else np.asarray(student(frame), np.float32).reshape(3)
        obs, reward, terminated, truncated, info_next = env.step(command)
        frame.update({
            "action": label,
            "risk.d_min": np.array([info["d_min"]], np.float32),
            "risk.score": np.array([info["risk"]], np.float32),
            "next.reward": np.array([reward], np.float32),
            "next.done": np.array([terminated or truncated]),
            "next.success": np.array([info_next["is_success"]]),
            "next.collision": np.array([info_next["collision"]]),
        })
        ep.frames.append(frame)
        ep.ret += reward
        info = info_next
        if terminated or truncated:
            ep.outcome = outcome_of(info)
            return ep
