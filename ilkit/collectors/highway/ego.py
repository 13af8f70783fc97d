"""The ego vehicle used for collection *and* evaluation, so NPCs see the same agent in both.

A plain highway-env `Vehicle` ego has no `target_speed`, so NPC IDM/MOBIL predicts absurd braking for it
(shared/notes/highway_env.md, pitfall 2). `Ego` is a `ControlledVehicle` whose attributes that NPCs read
(`target_speed`, `target_lane_index`, `route`) are functions of the scene only, never of the driver, so an
expert and a learned policy are treated alike.
"""

from __future__ import annotations

import numpy as np
from highway_env.envs.common.action import ContinuousAction
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

ACCELERATION_RANGE = (-6.0, 4.0)  # m/s²
STEERING_RANGE = (-np.pi / 4, np.pi / 4)  # rad


class Ego(ControlledVehicle):
    """Kinematic bicycle driven by raw (acceleration, steering) commands, never reversing."""

    MIN_SPEED = 0.0

    def act(self, action: dict | None = None) -> None:
        self.target_lane_index = self.lane_index
        self.target_speed = self.lane.speed_limit if self.lane.speed_limit else self.target_speed
        Vehicle.act(self, action)


class EgoAction(ContinuousAction):
    """highway-env's continuous action with the `Ego` vehicle class and ilkit's physical ranges."""

    def __init__(self, env, **kwargs) -> None:
        # intersection-v0's default action config disables steering ("lateral": False); ilkit always steers.
        ignored = ("type", "acceleration_range", "steering_range", "longitudinal", "lateral")
        kwargs = {k: v for k, v in kwargs.items() if k not in ignored}
        super().__init__(env, acceleration_range=ACCELERATION_RANGE, steering_range=STEERING_RANGE, **kwargs)

    @property
    def vehicle_class(self):
        return Ego


def to_normalized(action: np.ndarray) -> np.ndarray:
    """Physical (acceleration m/s², steering rad) to highway-env's [-1, 1] continuous action."""
    lo = np.array([ACCELERATION_RANGE[0], STEERING_RANGE[0]])
    hi = np.array([ACCELERATION_RANGE[1], STEERING_RANGE[1]])
    return (2.0 * (np.asarray(action, dtype=np.float64) - lo) / (hi - lo)) - 1.0

