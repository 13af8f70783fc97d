"""The privileged expert's simulated look-ahead: its copies of the simulator must be the real future."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import numpy as np

from ilkit.collectors.highway.ego import to_normalized
from ilkit.collectors.highway.env import DrivingEnv
from ilkit.collectors.highway.expert import Expert


def _scene(sim) -> np.ndarray:
    return np.array([[*v.position, v.heading, v.speed] for v in sim.road.vehicles])


def test_a_copied_simulator_and_expert_reproduce_the_real_future():
    env = DrivingEnv("intersection", images=False, config={"duration": 8})
    expert = Expert()
    env.reset(seed=3)
    expert.reset(env)
    for _ in range(5):
        env.step(expert.act(env))
    sim, twin = copy.deepcopy((env.sim, expert))
    expert.simulate = twin.simulate = False  # neither looks further ahead, so both decide alike
    probe = SimpleNamespace(sim=sim, scenario=env.scenario, dt=env.dt)
    counts = set()
    for _ in range(40):
        action, twin_action = expert.act(env), twin.act(probe)
        np.testing.assert_array_equal(action, twin_action)
        env.step(action)
        sim.step(to_normalized(twin_action))
        np.testing.assert_array_equal(_scene(env.sim), _scene(sim))
        counts.add(len(sim.road.vehicles))
    assert len(counts) > 1, "no vehicle entered or left: spawning was not exercised"


def test_simulated_gos_leave_the_real_episode_untouched():
    env = DrivingEnv("intersection", images=False, config={"duration": 6})
    expert = Expert()
    env.reset(seed=0)
    expert.reset(env)
    actions, scenes, gos = [], [_scene(env.sim)], 0
    for _ in range(60):
        actions.append(expert.act(env))
        gos += expert.go_steps > 0
        _, _, terminated, truncated, _ = env.step(actions[-1])
        scenes.append(_scene(env.sim))
        if terminated or truncated:
            break
    assert gos > 0, "no simulated go was taken; pick a seed where the ego waits at the junction"
    env.reset(seed=0)
    for action, scene in zip(actions, scenes[1:]):
        env.step(action)
        np.testing.assert_array_equal(_scene(env.sim), scene)
