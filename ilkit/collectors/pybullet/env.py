"""`DroneConstructionEnv`: a gymnasium env of a kinematic drone flying to a goal in a construction site.

Every choice the paper leaves open is documented in docs/DRONE.md. In short:
- control and LiDAR at 60 Hz (dt = 1/60 s); the action is a world-frame velocity command u (m/s, 3-d),
  clipped to `V_LIMIT`, and the drone moves p <- p + u dt (the velocity it reports is its last command);
- altitude is held by a fixed P controller on the goal height (`altitude_pid`), used by the expert and by
  the residual policies alike;
- start and goal lie in the same "lift" (height band between ledger levels, |dz| <= 0.3 m) and 5-8 m
  apart; a spawn is in a scaffold bay (40 %), just above a pallet or debris item (30 %), or anywhere in
  the site (30 %), always with >= 0.2 m clearance;
- success: within 0.5 m of the goal; a collision ends the episode; the time limit is 30 s.

Reward (`next.reward` in datasets): progress towards the goal in metres per step, +10 on success, -10 on
collision.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ilkit.collectors.pybullet.drone import (
    N_RAYS, PATCH_SIZE, DroneSim, distance_patch, hit_points, lidar_d_min, risk_label)
from ilkit.collectors.pybullet.site import BAY, BAYS, LIFTS, SCAFFOLD_ORIGIN, SITE_SIZE, generate_site

SCENARIO = "drone-construction"
FPS = 60
DT = 1.0 / FPS
V_LIMIT = 2.0
SUCCESS_RADIUS = 0.5
TIME_LIMIT_S = 30.0
GOAL_DISTANCE = (5.0, 8.0)
SPAWN_CLEARANCE = 0.2
SPAWN_MIX = (0.4, 0.3, 0.3)  # in a bay, above a pallet/debris item, anywhere
ALTITUDE_KP = 2.0
ALTITUDE_V_MAX = 0.5
CAMERA_SIZE = 64
SUCCESS_BONUS = 10.0
COLLISION_PENALTY = 10.0

DEFAULT_CONFIG: dict[str, Any] = {
    "fps": FPS, "v_limit": V_LIMIT, "success_radius": SUCCESS_RADIUS, "time_limit_s": TIME_LIMIT_S,
    "goal_distance": list(GOAL_DISTANCE), "spawn_clearance": SPAWN_CLEARANCE, "spawn_mix": list(SPAWN_MIX),
    "altitude_kp": ALTITUDE_KP, "altitude_v_max": ALTITUDE_V_MAX,
}


class ScenarioError(ValueError):
    """A drone scenario config that cannot be used (unknown key or bad value)."""


def full_config(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The scenario's complete config (what episode metadata records), with `overrides` applied."""
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(DEFAULT_CONFIG))
    if unknown:
        raise ScenarioError(f"unknown drone-construction setting(s) {', '.join(unknown)}; "
                            f"known: {', '.join(DEFAULT_CONFIG)}")
    cfg = {**DEFAULT_CONFIG, **overrides}
    if cfg["fps"] != FPS:
        raise ScenarioError(f"fps is fixed at {FPS} (datasets declare it; the LiDAR and the expert run at it)")
    positive = [k for k in ("v_limit", "success_radius", "time_limit_s", "altitude_kp", "altitude_v_max")
                if not isinstance(cfg[k], (int, float)) or cfg[k] <= 0]
    if positive:
        raise ScenarioError(f"drone-construction setting(s) {', '.join(positive)} must be positive numbers")
    lo, hi = cfg["goal_distance"]
    if not 0 < lo <= hi:
        raise ScenarioError(f"goal_distance must be [min, max] with 0 < min <= max, got {cfg['goal_distance']}")
    mix = cfg["spawn_mix"]
    if len(mix) != 3 or min(mix) < 0 or sum(mix) <= 0:
        raise ScenarioError(f"spawn_mix must be 3 non-negative weights (bay, above debris, anywhere), got {mix}")
    return cfg


def altitude_pid(z: float, z_target: float, kp: float = ALTITUDE_KP, v_max: float = ALTITUDE_V_MAX) -> float:
    """u_PID^z: the fixed altitude controller (a P law: a kinematic drone has no disturbance to integrate)."""
    return float(np.clip(kp * (z_target - z), -v_max, v_max))


def _bay_point(rng: np.random.Generator, z: float) -> np.ndarray:
    i, j = rng.integers(0, BAYS, 2)
    x = SCAFFOLD_ORIGIN[0] + (i + 0.5) * BAY + rng.uniform(-0.2, 0.2)
    y = SCAFFOLD_ORIGIN[1] + (j + 0.5) * BAY + rng.uniform(-0.2, 0.2)
    return np.array([x, y, z])


def _lift_height(rng: np.random.Generator, lift: int, floor: float = 0.0) -> float | None:
    lo, hi = LIFTS[lift]
    lo = max(lo, floor)
    return float(rng.uniform(lo, hi)) if lo <= hi else None


def sample_point(rng: np.random.Generator, sim: DroneSim, lift: int | None, mix: tuple[float, ...],
                 clearance: float, tries: int = 200) -> tuple[np.ndarray, int]:
    """A free spawn point (and its lift) drawn from the spawn mixture; `lift` None draws one."""
    parts = sim.layout.ground_parts()
    for _ in range(tries):
        kind = rng.choice(3, p=np.asarray(mix) / np.sum(mix))
        want = int(rng.integers(0, len(LIFTS))) if lift is None else lift
        if kind == 0:
            z = _lift_height(rng, want)
            point = _bay_point(rng, z)
        elif kind == 1:
            part = parts[int(rng.integers(0, len(parts)))]
            floor = part.top + 0.18 + 0.1
            above = next((k for k in range(len(LIFTS)) if LIFTS[k][1] >= floor), None)
            if above is None or (lift is not None and above != lift):
                continue
            want = above
            xy = part.centre[:2] + rng.uniform(-0.15, 0.15, 2)
            point = np.array([*xy, _lift_height(rng, want, floor)])
        else:
            point = np.array([*rng.uniform(0.5, SITE_SIZE - 0.5, 2), _lift_height(rng, want)])
        if not sim.collides(point, margin=clearance):
            return point, want
    raise RuntimeError(f"no free spawn point after {tries} tries (site seed {sim.layout.seed})")


class DroneConstructionEnv(gym.Env):
    """Observation (dict of float32 arrays, world frame): position (3), velocity (3), goal (3), goal_delta (3),
    lidar (360 ranges, m), patch (49, m), d_min (1, m); plus `camera` (64 x 64 x 3 uint8) with `images`.

    `info`: collision, is_success, d_min, risk (R = exp(-2 d_min)), distance (to the goal)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}
    scenario = SCENARIO

    def __init__(self, images: bool = False, config: dict[str, Any] | None = None) -> None:
        self.config = full_config(config)
        self.images = images
        self.dt = 1.0 / self.config["fps"]
        self.max_steps = int(round(self.config["time_limit_s"] * self.config["fps"]))
        self.sim = DroneSim(visual=images)
        self.site_seed: int | None = None
        box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float32)  # noqa: E731
        spaces = {"position": box(3), "velocity": box(3), "goal": box(3), "goal_delta": box(3),
                  "lidar": box(N_RAYS), "patch": box(PATCH_SIZE * PATCH_SIZE), "d_min": box(1)}
        if images:
            spaces["camera"] = gym.spaces.Box(0, 255, (CAMERA_SIZE, CAMERA_SIZE, 3), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        v = self.config["v_limit"]
        self.action_space = gym.spaces.Box(-v, v, (3,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        seed = int(seed if seed is not None else self.np_random.integers(0, 2**31 - 1))
        if seed != self.site_seed:
            self.sim.load(generate_site(seed))
            self.site_seed = seed
        rng = np.random.default_rng([seed, 1])
        mix, clearance = tuple(self.config["spawn_mix"]), self.config["spawn_clearance"]
        lo, hi = self.config["goal_distance"]
        while True:
            start, lift = sample_point(rng, self.sim, None, mix, clearance)
            for _ in range(50):
                goal, _ = sample_point(rng, self.sim, lift, mix, clearance)
                if lo <= np.linalg.norm(goal[:2] - start[:2]) <= hi:
                    break
            else:
                continue
            break
        self.seed_value, self.lift = seed, lift
        self.position, self.goal = start, goal
        self.velocity = np.zeros(3)
        self.steps = 0
        obs = self._observe()
        return obs, self._info(obs, collision=False)

    def _observe(self) -> dict[str, np.ndarray]:
        ranges = self.sim.lidar(self.position)
        self.points = hit_points(self.position, ranges)
        obs = {
            "position": self.position.astype(np.float32), "velocity": self.velocity.astype(np.float32),
            "goal": self.goal.astype(np.float32), "goal_delta": (self.goal - self.position).astype(np.float32),
            "lidar": ranges, "patch": distance_patch(self.position, self.points),
            "d_min": np.array([lidar_d_min(ranges)], np.float32),
        }
        if self.images:
            d = self.goal - self.position
            heading = np.arctan2(self.velocity[1], self.velocity[0]) if np.linalg.norm(self.velocity[:2]) > 0.05 \
                else np.arctan2(d[1], d[0])
            obs["camera"] = self.sim.camera(self.position, float(heading), CAMERA_SIZE)
        return obs

    def distance(self) -> float:
        return float(np.linalg.norm(self.goal - self.position))

    def _info(self, obs: dict[str, np.ndarray], collision: bool) -> dict[str, Any]:
        d_min = float(obs["d_min"][0])
        return {"collision": collision, "is_success": self.distance() <= self.config["success_radius"] and not collision,
                "d_min": d_min, "risk": float(risk_label(d_min)), "distance": self.distance()}

    def altitude_command(self) -> float:
        return altitude_pid(self.position[2], self.goal[2], self.config["altitude_kp"], self.config["altitude_v_max"])

    def step(self, action):
        u = np.asarray(action, np.float64).reshape(3)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"non-finite drone command {u}")
        speed = np.linalg.norm(u)
        if speed > self.config["v_limit"]:
            u = u * (self.config["v_limit"] / speed)
        before = self.distance()
        self.position = self.position + u * self.dt
        self.velocity = u
        self.steps += 1
        collision = self.sim.collides(self.position)
        obs = self._observe()
        info = self._info(obs, collision)
        reward = before - self.distance() + SUCCESS_BONUS * info["is_success"] - COLLISION_PENALTY * collision
        terminated = collision or info["is_success"]
        truncated = not terminated and self.steps >= self.max_steps
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        d = self.goal - self.position
        return self.sim.camera(self.position, float(np.arctan2(d[1], d[0])), CAMERA_SIZE)

    def close(self) -> None:
        self.sim.close()
