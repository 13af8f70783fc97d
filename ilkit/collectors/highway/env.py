"""`DrivingEnv`: a gymnasium env over an ilkit scenario that observes ilkit's world-frame features.

With `deferred=True` (collection), observations hold the frame's scene record (`features.SCENE_KEYS`)
in place of the context features and risk labels, which `features.SceneFeatures` builds later from them.

Actions are physical: (acceleration m/s², steering rad), float32. They are rounded to float32 before they
are executed, so a recorded action replays bit-exactly.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from ilkit.collectors.highway import context as ctx
from ilkit.collectors.highway.ego import ACCELERATION_RANGE, STEERING_RANGE, to_normalized
from ilkit.collectors.highway.features import SceneFeatures
from ilkit.collectors.highway.scenarios import FPS, get_scenario

IMAGE_SIZE = 96  # px, square top-down camera
IMAGE_METRES = 64.0  # m covered by the camera's width


def _headless_rendering() -> None:
    # highway-env draws nothing under SDL's "dummy" driver (shared/notes/highway_env.md, pitfall 1).
    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        warnings.warn("SDL_VIDEODRIVER=dummy renders black frames in highway-env; using 'offscreen'")
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


class DrivingEnv(gym.Env):
    """One scenario, observed as the dict of `observation.*` features that ilkit datasets store."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, scenario: str, images: bool = True, config: dict[str, Any] | None = None,
                 deferred: bool = False) -> None:
        self.spec_ = get_scenario(scenario)
        self.images = images
        self.deferred = deferred
        self.config = self.spec_.full_config(config)
        if images:
            _headless_rendering()
            self.config.update({"screen_width": IMAGE_SIZE, "screen_height": IMAGE_SIZE,
                                "scaling": IMAGE_SIZE / IMAGE_METRES, "centering_position": [0.5, 0.5]})
        self.sim = self.spec_.env_class(config=self.config, render_mode="rgb_array" if images else None)
        self.render_mode = "rgb_array" if images else None
        self.action_space = gym.spaces.Box(np.array([ACCELERATION_RANGE[0], STEERING_RANGE[0]], np.float32),
                                           np.array([ACCELERATION_RANGE[1], STEERING_RANGE[1]], np.float32))
        self.dt = 1.0 / self.config["policy_frequency"]
        self._map: ctx.MapCache | None = None
        self._features: SceneFeatures | None = None

    @property
    def scenario(self) -> str:
        return self.spec_.name

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.reset(seed=seed)
        self._map = self._features = None
        self._prev_state = None
        self.steps = 0
        return self._observe(), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite floats (acceleration, steering), got {action!r}")
        _, reward, terminated, truncated, _ = self.sim.step(to_normalized(action))
        self.steps += 1
        return self._observe(), float(reward), bool(terminated), bool(truncated), self._info()

    def render(self) -> np.ndarray | None:
        return self.sim.render() if self.images else None

    @property
    def map(self) -> ctx.MapCache:
        """The episode's static lane samples, built on first use (a deferred env never needs them)."""
        if self._map is None:
            self._map = ctx.MapCache(*self.map_source())
        return self._map

    def map_source(self) -> tuple[Any, Any, list]:
        """What `MapCache` is built from: the road network, the goal and the route (picklable)."""
        return self.sim.road.network, self.sim.goal, self.sim.route

    def command(self, planned_lane_id: int | None = None) -> int:
        return ctx.navigation_command(self.sim, planned_lane_id)

    def complete(self, obs: dict[str, Any]) -> dict[str, Any]:
        """The full observation of a deferred one; call it on every observation of the episode, in order."""
        if self._features is None:
            self._features = SceneFeatures(self.map)
        frame, self.risk = self._features.complete(obs)
        return frame

    def _observe(self) -> dict[str, Any]:
        ego = self.sim.vehicle
        state = ctx.ego_state(ego, self._prev_state, self.dt)
        self._prev_state = state
        keys, vehicles = ctx.scene_vehicles(self.sim.road.vehicles, ego)
        obs = {
            "observation.state": state,
            "scene.position": np.array(ego.position, dtype=np.float64),
            "scene.keys": keys,
            "scene.vehicles": vehicles,
            "observation.goal": np.asarray(self.sim.goal_position, dtype=np.float32),
            "observation.command": np.array([self.command()], dtype=np.int64),
        }
        self.risk = None
        if not self.deferred:
            obs = self.complete(obs)
        if self.images:
            obs["observation.images.topdown"] = self.render()
        return obs

    def _info(self) -> dict[str, Any]:
        info = self.sim._info(None)
        info["risk"] = self.risk
        info["goal_reached"] = bool(self.sim.goal_reached())
        return info
