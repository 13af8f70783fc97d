"""Waypoint tracker for trajectory-predicting policies: pure pursuit (steering) + P speed control.

highway-env 1.12.1's ego (`highway_env/vehicle/kinematics.py::Vehicle.step`) is a kinematic bicycle
referenced at the box centre, with the slip angle ``beta = arctan(tan(steer) / 2)`` and
``heading' = speed * sin(beta) / (LENGTH / 2)``. That is the standard centre-of-gravity bicycle with
``l_r = LENGTH / 2 = 2.5 m`` (centre to rear axle) and wheelbase ``l_f + l_r = LENGTH = 5 m``: the point
``l_r`` behind the centre (the "rear axle") moves exactly along the heading with curvature
``tan(steer) / 5``. Pure pursuit is therefore run on the rear axle with the 5 m wheelbase, on waypoints shifted
``l_r`` back along the vehicle heading there (so the *centre* follows the given centre waypoints). Without a
yaw, the heading is the path direction minus the slip angle ``arcsin(curvature * l_r)``; shifting along the
path direction instead would leave the centre ``l_r² / R`` outside a circle of radius R (0.2 m at R = 30 m).

    alpha = angle from the heading to the lookahead point,  steer = arctan(2 * WHEELBASE * sin(alpha) / L_d)

Waypoints are world-frame ego-centre positions (x, y[, yaw]) at times t + dt, t + 2 dt, ... from now. The
speed set-point is the waypoints' own speed ``1 / kp_speed`` seconds ahead (mean spacing / dt of the
`speed_segments` segments centred there) and the acceleration is ``kp_speed * (v_target - v)``: for a plan
that changes speed steadily, that equals the plan's own acceleration. (Reading the speed at the start of
the plan instead lags a plan that begins at the current speed, such as CCIL's LQR output: with perfect
predictions it fell behind the expert and left the road in 6 of 10 roundabout scenes;
benchmarks/ccil_control_oracle.py, docs/RESULTS.md.) Both commands are clipped to the ego's physical ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilkit.collectors.highway.ego import ACCELERATION_RANGE, STEERING_RANGE

EGO_LENGTH = 5.0  # m, highway-env's Vehicle.LENGTH
WHEELBASE = EGO_LENGTH  # m, l_f + l_r of highway-env's bicycle (see the module docstring)
REAR_OFFSET = EGO_LENGTH / 2  # m, l_r: box centre to the point that moves along the heading


@dataclass(frozen=True)
class TrackerParams:
    lookahead_min: float = 4.0  # m
    lookahead_time: float = 0.8  # s; L_d = max(lookahead_min, lookahead_time * speed)
    kp_speed: float = 2.0  # 1/s
    speed_segments: int = 3  # waypoint segments averaged for the speed set-point, centred at 1 / kp_speed
    dt: float = 0.1  # s between waypoints


def body_headings(points: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Vehicle headings along a centre path: the path direction minus the bicycle's slip angle,
    ``beta = arcsin(curvature * l_r)``, with direction and curvature from finite differences."""
    pts = np.vstack([start[None], points])
    if len(pts) < 3:
        d = np.diff(pts, axis=0)
        return np.arctan2(d[:, 1], d[:, 0])
    d = np.gradient(pts, axis=0)
    psi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
    curvature = np.gradient(psi) / ds
    return (psi - np.arcsin(np.clip(curvature * REAR_OFFSET, -1.0, 1.0)))[1:]


def track(position: np.ndarray, heading: float, speed: float, waypoints: np.ndarray,
          params: TrackerParams = TrackerParams()) -> np.ndarray:
    """(acceleration m/s², steering rad) that drives the ego centre along `waypoints` (K, 2 or 3)."""
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, np.shape(waypoints)[-1])
    if wp.shape[0] == 0 or wp.shape[1] not in (2, 3):
        raise ValueError(f"waypoints must be (K, 2) or (K, 3) with K >= 1, got {np.shape(waypoints)}")
    position = np.asarray(position, dtype=np.float64)
    xy = wp[:, :2]
    yaw = wp[:, 2] if wp.shape[1] == 3 else body_headings(xy, position)
    rear = position - REAR_OFFSET * np.array([np.cos(heading), np.sin(heading)])
    targets = xy - REAR_OFFSET * np.stack([np.cos(yaw), np.sin(yaw)], -1)

    lookahead = max(params.lookahead_min, params.lookahead_time * abs(speed))
    dist = np.linalg.norm(targets - rear, axis=1)
    ahead = np.flatnonzero(dist >= lookahead)
    goal = targets[ahead[0]] if len(ahead) else targets[-1]
    vec = goal - rear
    ld = max(float(np.hypot(*vec)), 1e-3)
    alpha = np.arctan2(vec[1], vec[0]) - heading
    steer = np.arctan2(2.0 * WHEELBASE * np.sin(alpha), ld)

    segs = np.linalg.norm(np.diff(np.vstack([position[None], xy]), axis=0), axis=1)
    segs = segs[1:] if len(segs) > 1 else segs  # segment k joins waypoints k, k+1: mid-time (k + 1.5) dt ahead
    centre = int(round(1.0 / (params.kp_speed * params.dt) - 1.5))
    lo = max(0, min(centre - params.speed_segments // 2, len(segs) - params.speed_segments))
    v_target = float(np.mean(segs[lo:lo + params.speed_segments])) / params.dt
    acc = params.kp_speed * (v_target - speed)
    return np.array([np.clip(acc, *ACCELERATION_RANGE), np.clip(steer, *STEERING_RANGE)], dtype=np.float32)
