"""Run one expert episode in a `DrivingEnv` and turn it into LeRobot frames plus episode metadata."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ilkit.collectors.highway.risk import risk_score


@dataclass
class Episode:
    scenario: str
    seed: int
    frames: list[dict[str, Any]] = field(default_factory=list)
    outcome: str = "timeout"
    ret: float = 0.0

    @property
    def finite(self) -> bool:
        return all(np.all(np.isfinite(v)) for f in self.frames for v in f.values()
                   if isinstance(v, np.ndarray) and v.dtype.kind == "f")


def outcome_of(info: dict[str, Any]) -> str:
    if info["crashed"]:
        return "collision"
    if info["offroad"]:
        return "offroad"
    return "success" if info["is_success"] else "timeout"


def run_episode(env, expert, seed: int) -> Episode:
    """Drive one episode with `expert`; frame t holds the observation at t, the action executed at t, the
    risk labels at t and the `next.*` results of that action."""
    obs, info = env.reset(seed=seed)
    expert.reset(env)
    ep = Episode(env.scenario, seed)
    while True:
        action = np.asarray(expert.act(env), dtype=np.float32)
        obs["observation.command"] = np.array([env.command(expert.planned_lane_id)], dtype=np.int64)
        risk = info["risk"]
        frame = {**obs, "action": action}
        obs, reward, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        offroad_now = bool(env.sim.is_offroad())
        frame.update({
            "risk.min_dist": np.array([risk["min_dist"]], dtype=np.float32),
            "risk.ttc": np.array([risk["ttc"]], dtype=np.float32),
            "risk.score": np.array([risk_score(risk["proximity"], info["crashed"], offroad_now)], np.float32),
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
