"""The driving scenarios' side of `ilkit collect`: schema, env, expert and the episode loop."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Callable

import numpy as np

from ilkit.collectors.episode import Episode
from ilkit.collectors.highway.context import MapCache
from ilkit.collectors.highway.env import DrivingEnv
from ilkit.collectors.highway.expert import Expert
from ilkit.collectors.highway.features import SCENE_KEYS, SceneFeatures
from ilkit.collectors.highway.risk import risk_score
from ilkit.collectors.highway.scenarios import FPS, SCENARIOS as _SPECS, get_scenario
from ilkit.datasets.schema import IMAGE_KEY, SCHEMA_VERSION, driving_features, flatten

NAME = "highway"
SCENARIOS = tuple(_SPECS)
ROBOT_TYPE = "highway-env-kinematic-bicycle"
__all__ = ["FPS", "IMAGE_KEY", "SCHEMA_VERSION"]


def features(images: bool = True) -> dict[str, dict[str, Any]]:
    return driving_features(images=images)


def scenario_config(scenario: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    return get_scenario(scenario).full_config(overrides)


def description(scenario: str) -> str:
    return get_scenario(scenario).description


def make_env(scenario: str, images: bool, config: dict[str, Any] | None = None) -> DrivingEnv:
    """The collection env: it records scenes, and `storage` builds their context features later."""
    return DrivingEnv(scenario, images, config, deferred=True)


def make_expert() -> Expert:
    return Expert()


class StoredFrames:
    """An episode's frames as LeRobot stores them. Iterating completes the deferred frames (context
    features and risk labels from their scene records), so it runs wherever the episode is written."""

    def __init__(self, frames: list[dict[str, Any]], map_source: tuple) -> None:
        self.frames, self.map_source = frames, map_source

    def __iter__(self) -> Iterator[dict[str, Any]]:
        deferred = bool(self.frames) and SCENE_KEYS[0] in self.frames[0]  # a DAgger student's are complete
        features = SceneFeatures(MapCache(*self.map_source)) if deferred else None
        for t, frame in enumerate(self.frames):
            if features is not None:
                frame, risk = features.complete(frame)
                frame.update(risk_fields(risk, frame["next.collision"][0], frame["next.offroad"][0]))
                bad = [k for k, v in frame.items() if v.dtype.kind == "f" and not np.all(np.isfinite(v))]
                if bad:
                    raise ValueError(f"non-finite context features at frame {t}: {', '.join(bad)}")
            yield flatten(frame)


def storage(ep: Episode) -> StoredFrames:
    return StoredFrames(ep.frames, ep.context)


def risk_fields(risk: dict[str, float], next_collision: bool, next_offroad: bool) -> dict[str, np.ndarray]:
    return {
        "risk.min_dist": np.array([risk["min_dist"]], dtype=np.float32),
        "risk.ttc": np.array([risk["ttc"]], dtype=np.float32),
        "risk.score": np.array([risk_score(risk["proximity"], next_collision, next_offroad)], np.float32),
    }


def outcome_of(info: dict[str, Any]) -> str:
    if info["crashed"]:
        return "collision"
    if info["offroad"]:
        return "offroad"
    return "success" if info["is_success"] else "timeout"


def run_episode(env: DrivingEnv, expert: Expert, seed: int,
                student: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None) -> Episode:
    """Drive one episode with `expert`; frame t holds the observation at t, the action executed at t, the
    risk labels at t and the `next.*` results of that action. On a deferred env the frames hold scene
    records, which `storage` completes.

    With a `student` (frame -> action), the student's action is executed and `action` holds the expert's
    label at the student's state (DAgger); the student sees complete frames."""
    obs, info = env.reset(seed=seed)
    expert.reset(env)
    ep = Episode(env.scenario, seed, context=env.map_source())
    while True:
        action = np.asarray(expert.act(env), dtype=np.float32)
        obs["observation.command"] = np.array([env.command(expert.planned_lane_id)], dtype=np.int64)
        if student is not None and env.deferred:
            obs = env.complete(obs)
        risk = env.risk
        frame = {**obs, "action": action}
        executed = action if student is None else np.asarray(student(frame), np.float32).reshape(2)
        obs, reward, terminated, truncated, info = env.step(executed)
        done = terminated or truncated
        offroad_now = bool(env.sim.is_offroad())
        if risk is not None:
            frame.update(risk_fields(risk, info["crashed"], offroad_now))
        frame.update({
            "next.reward": np.array([reward], dtype=np.float32),
            "next.done": np.array([done], dtype=bool),
            "next.success": np.array([info["is_success"]], dtype=bool),
            "next.collision": np.array([info["crashed"]], dtype=bool),
            "next.offroad": np.array([offroad_now], dtype=bool),
        })
        ep.frames.append(frame)
        ep.ret += reward
        if done:
            ep.outcome = outcome_of(info)
            return ep
