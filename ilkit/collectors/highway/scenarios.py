"""Driving scenarios: highway-env environments with an ilkit ego, a goal, a route and a 10 Hz clock.

Each scenario is a highway-env env class extended by `ScenarioMixin`, which
- installs the `Ego` vehicle and physical action ranges (collection and evaluation use the same ego),
- replaces the pandas Kinematics observation by a no-op (ilkit extracts its own features),
- gives the ego a goal (a lane and an arc length on it) and a route of lane edges to it,
- ends the episode on collision, off-road, goal reached or time-out.

Workarounds for highway-env 1.12.1 (shared/notes/highway_env.md) are marked "workaround".
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from highway_env.envs.common.observation import ObservationType
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.vehicle.behavior import IDMVehicle
from gymnasium import spaces

from ilkit.collectors.highway.ego import EgoAction

FPS = 10
OFFROAD_MARGIN = 1.0  # m beyond the lane edge before a frame counts as off-road
OFFROAD_PERSISTENCE = 3  # consecutive off-road frames that end an episode (filters highway-env's lane flicker)

# workaround: creating intersection-v0 rewrites IDMVehicle class attributes process-wide; restore them.
_IDM_DEFAULTS = {k: getattr(IDMVehicle, k) for k in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")}


class _NoObservation(ObservationType):
    def space(self) -> spaces.Space:
        return spaces.Box(0.0, 0.0, shape=(1,), dtype=np.float32)

    def observe(self) -> np.ndarray:
        return np.zeros(1, dtype=np.float32)


@dataclass(frozen=True)
class Goal:
    """The ego's goal: arc length `s` on the lane edge `edge` (any lane of that edge counts)."""

    edge: tuple[str, str]
    lane_id: int
    s: float


class ScenarioMixin:
    """Adds ilkit's goal, route, termination and info to a highway-env env. See the module docstring."""

    def define_spaces(self) -> None:
        super().define_spaces()
        self.observation_type = _NoObservation(self)
        self.action_type = EgoAction(self, **self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _reset(self) -> None:
        for k, v in _IDM_DEFAULTS.items():
            setattr(IDMVehicle, k, v)
        super()._reset()
        self.goal = self._make_goal()
        self.route = self._plan_route(self.goal)
        self.vehicle.route = [(a, b, None) for a, b in self.route]
        self.offroad_frames = 0

    def _make_goal(self) -> Goal:
        raise NotImplementedError

    def _plan_route(self, goal: Goal) -> list[tuple[str, str]]:
        start = self.vehicle.lane_index[:2]
        if start == goal.edge:
            return [start]
        path = self.road.network.shortest_path(start[1], goal.edge[0])
        return [start] + list(zip(path[:-1], path[1:])) + [goal.edge]

    @property
    def goal_position(self) -> np.ndarray:
        return self.road.network.get_lane((*self.goal.edge, self.goal.lane_id)).position(self.goal.s, 0.0)

    def goal_reached(self) -> bool:
        v = self.vehicle
        if v.lane_index[:2] != self.goal.edge:
            return False
        return self.road.network.get_lane(v.lane_index).local_coordinates(v.position)[0] >= self.goal.s

    def is_offroad(self) -> bool:
        lane = self.road.network.get_lane(self.vehicle.lane_index)
        return not lane.on_lane(self.vehicle.position, margin=OFFROAD_MARGIN)

    def _simulate(self, action=None) -> None:
        super()._simulate(action)
        self.offroad_frames = self.offroad_frames + 1 if self.is_offroad() else 0

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self.offroad_frames >= OFFROAD_PERSISTENCE or self.goal_reached())

    def _is_truncated(self) -> bool:
        return bool(self.time >= self.config["duration"])

    def _rewards(self, action) -> dict[str, float]:
        return {"collision": float(self.vehicle.crashed), "offroad": float(self.is_offroad()),
                "goal": float(self.goal_reached())}

    def _reward(self, action) -> float:
        return float(self.goal_reached()) - float(self.vehicle.crashed)

    def _info(self, obs, action=None) -> dict:
        crashed = bool(self.vehicle.crashed)
        offroad = self.offroad_frames >= OFFROAD_PERSISTENCE if hasattr(self, "offroad_frames") else False
        success = self.goal_reached() and not crashed and not offroad
        return {"speed": float(self.vehicle.speed), "crashed": crashed, "offroad": bool(offroad),
                "is_success": bool(success)}


class HighwayScenario(ScenarioMixin, HighwayEnv):
    GOAL_AHEAD = 500.0  # m down the ego's lane

    def _make_goal(self) -> Goal:
        lane = self.road.network.get_lane(self.vehicle.lane_index)
        s = lane.local_coordinates(self.vehicle.position)[0] + self.GOAL_AHEAD
        return Goal(self.vehicle.lane_index[:2], self.vehicle.lane_index[2], s)


class MergeScenario(ScenarioMixin, MergeEnv):
    def _make_goal(self) -> Goal:
        return Goal(("c", "d"), 0, 60.0)  # x = 370 m, where merge-v0 itself ends

    def _is_truncated(self) -> bool:  # merge-v0 never truncates; ilkit adds a duration
        return bool(self.time >= self.config["duration"])


class RoundaboutScenario(ScenarioMixin, RoundaboutEnv):
    ilkit_destinations = ("exr", "nxr", "wxr")  # right, straight, left exits

    def _make_goal(self) -> Goal:
        exit_node = self.ilkit_destinations[int(self.np_random.integers(len(self.ilkit_destinations)))]
        return Goal((exit_node[0] + "xs", exit_node), 0, 25.0)

    def _rewards(self, action) -> dict[str, float]:  # workaround: RoundaboutEnv._rewards breaks on arrays
        return ScenarioMixin._rewards(self, action)


class IntersectionScenario(ScenarioMixin, IntersectionEnv):
    def _make_goal(self) -> Goal:
        last = self.vehicle.route[-1]
        return Goal(tuple(last[:2]), 0, 25.0)  # intersection-v0's own `has_arrived` distance

    def _plan_route(self, goal: Goal) -> list[tuple[str, str]]:
        return [tuple(e[:2]) for e in self.vehicle.route]


@dataclass(frozen=True)
class ScenarioSpec:
    """A named driving scenario: a highway-env env class plus the config ilkit runs it with."""

    name: str
    env_class: type
    config: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def full_config(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        cfg = copy.deepcopy(self.env_class.default_config())
        cfg.update(copy.deepcopy(self.config))
        cfg.update(overrides or {})
        return cfg


_CLOCK = {"simulation_frequency": FPS, "policy_frequency": FPS}

SCENARIOS: dict[str, ScenarioSpec] = {
    s.name: s
    for s in [
        ScenarioSpec(
            "highway", HighwayScenario,
            {**_CLOCK, "lanes_count": 4, "vehicles_count": 30, "duration": 40},
            "4-lane motorway, 30 IDM/MOBIL cars; goal 500 m down the road.",
        ),
        ScenarioSpec(
            "merge", MergeScenario,
            # 340 m to the goal under a 20 m/s limit behind 20 m/s traffic needs ~20-21 s; 20 s timed out.
            {**_CLOCK, "duration": 25},
            "2-lane road with an on-ramp merging in; goal past the merge (x = 370 m).",
        ),
        ScenarioSpec(
            "roundabout", RoundaboutScenario,
            {**_CLOCK, "duration": 20},
            "2-lane roundabout with 4 entering/circulating cars; goal 25 m down a random exit.",
        ),
        ScenarioSpec(
            "intersection", IntersectionScenario,
            # workaround: intersection-v0 spawns once per policy step; 0.06 at 10 Hz keeps the
            # default 0.6 spawns/s of the 1 Hz default.
            {**_CLOCK, "duration": 25, "destination": None, "spawn_probability": 0.06},
            "4-way unsignalised crossing with spawning traffic; goal 25 m into a random exit.",
        ),
    ]
}


def get_scenario(name: str) -> ScenarioSpec:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]
