"""World-frame features and risk labels on hand-made cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from ilkit.collectors.highway import context as ctx
from ilkit.collectors.highway.env import DrivingEnv
from ilkit.collectors.highway.risk import box_corners, box_distance, risk_labels, time_to_collision
from ilkit.datasets.schema import LAYOUTS, driving_features, flatten, unflatten


def _car(x, y, heading=0.0):
    return box_corners(np.array([[x, y]], float), np.array([heading]), np.array([5.0]), np.array([2.0]))


def test_box_distance_known_gaps():
    ego = _car(0, 0)[0]
    others = np.concatenate([_car(8, 0), _car(0, 5), _car(3, 0.5), _car(0, 0, np.pi / 2)])
    np.testing.assert_allclose(box_distance(ego, others), [3.0, 3.0, 0.0, 0.0], atol=1e-9)


def test_time_to_collision_head_on_and_diverging():
    dp = np.array([[30.0, 0.0], [30.0, 0.0], [2.0, 0.0]])
    dv = np.array([[-10.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    ttc = time_to_collision(dp, dv, radius=np.array([3.5, 3.5, 3.5]))
    np.testing.assert_allclose(ttc, [2.65, 10.0, 0.0])


def test_risk_labels_from_state_and_agents():
    state = np.array([0, 0, 0, 10, 0, 10, 0, 0, 0, 5, 2], np.float32)
    agents = np.zeros((ctx.N_AGENTS, len(ctx.AGENT_FEATURES)), np.float32)
    agents[0] = [25, 0, 0, 0, 0, 5, 2]  # stopped car 20 m ahead (box gap)
    valid = np.zeros(ctx.N_AGENTS, np.float32)
    assert risk_labels(state, agents, valid) == {"min_dist": 100.0, "ttc": 10.0, "proximity": 0.0}
    valid[0] = 1
    r = risk_labels(state, agents, valid)
    assert r["min_dist"] == pytest.approx(20.0)
    assert r["ttc"] == pytest.approx(2.15)
    assert r["proximity"] == pytest.approx(1 - 2.15 / 10)


def test_flat_storage_round_trips_layouts():
    feats = driving_features(images=False)
    for key, layout in LAYOUTS.items():
        assert feats[key]["shape"] == (int(np.prod(layout)),)
        x = np.random.default_rng(0).normal(size=layout).astype(np.float32)
        stored = flatten({key: x})[key]
        assert stored.shape == feats[key]["shape"]
        np.testing.assert_array_equal(unflatten(key, stored[None])[0], x)


def test_route_distance_to_goal_falls_as_the_ego_advances():
    env = DrivingEnv("roundabout", images=False)
    obs, _ = env.reset(seed=3)
    def ego_goal_dist(obs):
        d = np.linalg.norm(obs["observation.lanes"] - obs["observation.state"][:2], axis=-1)
        d[obs["observation.lanes_mask"] == 0] = np.inf
        return obs["observation.lanes_goal_dist"][np.unravel_index(np.argmin(d), d.shape)]
    before = ego_goal_dist(obs)
    for _ in range(20):
        ego = env.sim.vehicle
        obs, *_ = env.step(np.array([0.0, ego.steering_control(ego.lane_index)], np.float32))
    after = ego_goal_dist(obs)
    assert before > after > 0
    assert before - after == pytest.approx(8.0 * 2.0, abs=4.0)  # 2 s at 8 m/s, within one lane sample


@pytest.mark.parametrize("seed", range(6))
def test_intersection_command_matches_the_route_turn(seed):
    env = DrivingEnv("intersection", images=False)
    env.reset(seed=seed)
    # The ego enters from o0 heading up the screen (heading -pi/2); exit o3 lies to its right, o1 to its left.
    exit_k = int(env.sim.goal.edge[1][1])
    expected = {1: "left", 2: "straight", 3: "right"}[exit_k]
    commands = set()
    for _ in range(60):
        commands.add(ctx.COMMANDS[env.command()])
        ego = env.sim.vehicle
        env.step(np.array([0.0, ego.steering_control(ego.lane_index)], np.float32))
    assert expected in commands
    assert commands <= {expected, "follow_lane"}


def test_cli_scenario_list_matches_the_registry():
    """The cheap name table the CLI lists equals what each simulator's collector declares."""
    from ilkit.cli import SCENARIO_NAMES
    from ilkit.collectors.simulators import SCENARIO_SIMULATORS, simulator

    declared = {name: simulator(name).SCENARIOS for name in SCENARIO_NAMES}
    assert all(name in scenarios for name, scenarios in declared.items())
    assert sorted({s for scenarios in declared.values() for s in scenarios}) == sorted(SCENARIO_SIMULATORS)


def test_scene_records_are_highway_envs_own_vehicle_states():
    env = DrivingEnv("highway", images=False, deferred=True)
    env.reset(seed=2)
    for _ in range(15):
        obs, *_ = env.step(np.array([0.5, 0.01], np.float32))
    ego = env.sim.vehicle
    others = [v for v in env.sim.road.vehicles if v is not ego]
    expected = np.array([(*v.position, v.heading, *v.velocity, v.LENGTH, v.WIDTH) for v in others])
    assert obs["scene.keys"].tolist() == [id(v) for v in others]
    rows = obs["scene.vehicles"]
    assert rows.shape == (len(others), len(ctx.VEHICLE_COLUMNS)) and rows.dtype == np.float64
    np.testing.assert_array_equal(rows[:, [0, 1, 2, 5, 6]], expected[:, [0, 1, 2, 5, 6]])
    np.testing.assert_array_max_ulp(rows[:, 3:5], expected[:, 3:5], maxulp=2)  # libm's cos/sin, array vs scalar
