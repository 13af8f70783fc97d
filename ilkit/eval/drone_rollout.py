"""Closed-loop drone episodes and the paper's metrics (success, jerk, min clearance; spec Sec. 7).

- success: within the env's success radius of the goal before the time limit, without collision;
- jerk (m/s^3): per episode the mean over time of ||d^3 p / dt^3|| by third finite differences of the
  positions at the control rate (60 Hz: jerk scales as 1/dt^3), then averaged over episodes;
- min clearance (m): per episode the minimum drone-surface-to-obstacle distance from PyBullet's
  `getClosestPoints` (capped at 1 m), then averaged over episodes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ilkit.collectors.pybullet.collector import DESCRIPTION, observation_frame
from ilkit.collectors.pybullet.drone import CLEARANCE_CAP
from ilkit.collectors.pybullet.env import DroneConstructionEnv


@dataclass
class DroneEpisode:
    seed: int
    method: str
    positions: np.ndarray  # (T + 1, 3)
    outcome: str
    min_clearance: float
    latency_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) time to compute each command

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def jerk(self, dt: float) -> float:
        if len(self.positions) < 4:
            return float("nan")
        return float(np.linalg.norm(np.diff(self.positions, 3, axis=0), axis=1).mean() / dt ** 3)


class ExpertActor:
    """The CHOMP teacher run online."""

    name = "teacher"

    def __init__(self) -> None:
        from ilkit.collectors.pybullet.expert import ChompExpert

        self.expert = ChompExpert()

    def reset(self, env: DroneConstructionEnv) -> None:
        self.expert.reset(env)

    def act(self, env: DroneConstructionEnv, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.expert.act(env)


class PolicyActor:
    """A LeRobot checkpoint (`ilkit.eval.policies.load_policy`) behind the same seam."""

    def __init__(self, policy, name: str | None = None) -> None:
        self.policy = policy
        self.name = name or policy.name
        self.keys = set(policy.input_features) or None

    def reset(self, env: DroneConstructionEnv) -> None:
        self.policy.policy.reset()

    def act(self, env: DroneConstructionEnv, obs: dict[str, np.ndarray]) -> np.ndarray:
        from ilkit.eval.rollout import infer

        return infer(self.policy, observation_frame(obs), DESCRIPTION, self.keys).reshape(3)


def run_drone_episode(env: DroneConstructionEnv, actor: Any, seed: int) -> DroneEpisode:
    obs, _ = env.reset(seed=seed)
    actor.reset(env)
    positions, latency = [env.position.copy()], []
    clearance = env.sim.clearance(env.position, CLEARANCE_CAP)
    while True:
        t0 = time.perf_counter()
        command = actor.act(env, obs)
        latency.append(time.perf_counter() - t0)
        obs, _, terminated, truncated, info = env.step(command)
        positions.append(env.position.copy())
        # only distances below the running minimum matter, so the query radius shrinks with it
        clearance = min(clearance, env.sim.clearance(env.position, max(clearance, 1e-3)))
        if terminated or truncated:
            break
    outcome = "collision" if info["collision"] else ("success" if info["is_success"] else "timeout")
    return DroneEpisode(seed, actor.name, np.asarray(positions), outcome, float(clearance), np.asarray(latency))


def summarise(episodes: list[DroneEpisode], dt: float) -> dict[str, Any]:
    """Rates and means with 95 % intervals (Wilson for rates, normal approximation for means)."""
    n = len(episodes)
    succ = sum(e.success for e in episodes)
    jerk = np.array([e.jerk(dt) for e in episodes])
    clear = np.array([e.min_clearance for e in episodes])
    latency = np.concatenate([e.latency_s for e in episodes]) if episodes else np.zeros(0)
    return {
        "episodes": n, "success": succ / n, "success_ci95": wilson(succ, n),
        "collision": sum(e.outcome == "collision" for e in episodes) / n,
        "timeout": sum(e.outcome == "timeout" for e in episodes) / n,
        "jerk": float(np.nanmean(jerk)), "jerk_ci95": mean_ci(jerk),
        "min_clearance": float(clear.mean()), "min_clearance_ci95": mean_ci(clear),
        "latency_median_ms": float(np.median(latency) * 1e3), "latency_p95_ms": float(np.percentile(latency, 95) * 1e3),
    }


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(centre - half), float(centre + half)


def mean_ci(x: np.ndarray, z: float = 1.96) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return float("nan"), float("nan")
    half = z * x.std(ddof=1) / np.sqrt(len(x))
    return float(x.mean() - half), float(x.mean() + half)
