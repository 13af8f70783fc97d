"""Closed-loop rollouts of a policy in a `DrivingEnv`, with reactive highway-env traffic.

A scene is (scenario, seed, env_config): `DrivingEnv(scenario, config=env_config).reset(seed=seed)` rebuilds
it exactly, including the hidden IDM/MOBIL state of every other car. Scenes come from consecutive seeds
(`seed_scenes`) or from a dataset's episode log (`dataset_scenes`), whose recorded expert path is then the
L2 reference. Each step records the ego state, the executed action, every other vehicle, the route distance
to the goal, and timings: the inference latency (batch building + preprocessor + `select_action` +
postprocessor + waypoint tracking) and the env step time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ilkit.eval.policies import EvalPolicy, make_batch
from ilkit.eval.tracker import track


@dataclass(frozen=True)
class Scene:
    scenario: str
    seed: int
    env_config: dict[str, Any] | None = None  # overrides (or the full config) for DrivingEnv
    episode_index: int | None = None  # dataset episode this scene replays
    reference_xy: np.ndarray | None = field(default=None, compare=False, repr=False)  # recorded expert path

    @property
    def key(self) -> tuple:
        import json

        return self.scenario, self.seed, json.dumps(self.env_config or {}, sort_keys=True, default=str)


@dataclass
class EpisodeLog:
    scene: Scene
    method: str
    states: np.ndarray  # (T + 1, 11) observation.state at every frame, the last one after the final action
    actions: np.ndarray  # (T, 2) executed (acceleration, steering)
    agents: list[np.ndarray]  # T + 1 arrays (n, 5): x, y, heading, length, width of every other vehicle
    route_dist: np.ndarray  # (T + 1,) route distance to the goal (nan off the goal's lane graph)
    latency_s: np.ndarray  # (T,) inference latency per step
    env_step_s: np.ndarray  # (T,) env.step time per step
    collision: bool = False
    offroad: bool = False
    success: bool = False
    goal_reached: bool = False
    outcome: str = "timeout"
    goal: np.ndarray = field(default_factory=lambda: np.zeros(2))
    lanes: list[np.ndarray] = field(default_factory=list)  # lane centrelines of the map, for plots
    route: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def xy(self) -> np.ndarray:
        return self.states[:, :2]


def seed_scenes(scenario: str, episodes: int, seed: int, config: dict[str, Any] | None = None) -> list[Scene]:
    return [Scene(scenario, seed + i, config) for i in range(episodes)]


def dataset_scenes(root: Path, repo_id: str, episodes: int | None = None, scenario: str | None = None) -> list[Scene]:
    """The dataset's own scenes (scenario, seed, env_config from meta/ilkit_episodes.jsonl) with the recorded
    ego path as the reference, optionally only one scenario and the first `episodes` of them."""
    from ilkit.datasets.writer import read_episode_log

    log = read_episode_log(root)
    if not log:
        raise ValueError(f"{root} has no ilkit episode log (meta/ilkit_episodes.jsonl): not an ilkit dataset?")
    if scenario is not None:
        log = [e for e in log if e["scenario"] == scenario]
        if not log:
            raise ValueError(f"the dataset at {root} has no {scenario!r} episodes")
    log = log[:episodes] if episodes else log
    paths = _dataset_paths(root, repo_id, [e["episode_index"] for e in log])
    return [Scene(e["scenario"], int(e["seed"]), e["env_config"], int(e["episode_index"]), paths[e["episode_index"]])
            for e in log]


def _dataset_paths(root: Path, repo_id: str, episodes: list[int]) -> dict[int, np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.datasets import lerobot_speedups

    lerobot_speedups.apply()
    ds = LeRobotDataset(repo_id, root=root, episodes=episodes)
    cols = ds.hf_dataset.select_columns(["observation.state", "episode_index"]).with_format("numpy")[:]
    state, index = np.asarray(cols["observation.state"]), np.asarray(cols["episode_index"]).ravel()
    return {e: state[index == e, :2].astype(np.float64) for e in episodes}


def _others(env) -> np.ndarray:
    ego = env.sim.vehicle
    rows = [(v.position[0], v.position[1], v.heading, v.LENGTH, v.WIDTH) for v in env.sim.road.vehicles if v is not ego]
    return np.asarray(rows, dtype=np.float32).reshape(-1, 5)


def route_distance(env) -> float:
    """Route distance (m) from the ego to the goal along the lane graph, from the env's map cache."""
    ego = env.sim.vehicle
    lanes = getattr(env, "_ilkit_lane_rows", None)
    if lanes is None:
        lanes = env._ilkit_lane_rows = {ls.index: ls for ls in env.map.lanes}
    ls = lanes.get(tuple(ego.lane_index))
    if ls is None or not np.isfinite(ls.goal_dist[0]):
        return float("nan")
    s = env.sim.road.network.get_lane(ego.lane_index).local_coordinates(ego.position)[0]
    return float(ls.goal_dist[0] - s)  # goal_dist is linear in s with slope -1 on every lane


def to_control(action: np.ndarray, state: np.ndarray, dt: float) -> np.ndarray:
    """A policy output as (acceleration, steering): (2,) is used as is, (K, 2|3) waypoints are tracked."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape == (2,):
        return a.astype(np.float32)
    if a.ndim == 2 and a.shape[1] in (2, 3):
        from ilkit.eval.tracker import TrackerParams

        return track(state[:2], float(state[2]), float(state[5]), a, TrackerParams(dt=dt))
    raise ValueError(f"policy output must be (1, 2) controls or (1, K, 2|3) waypoints, got {(1, *a.shape)}")


def infer(policy: EvalPolicy, obs: dict[str, np.ndarray], task: str, keys: set[str] | None) -> np.ndarray:
    """One observation (dataset keys) through the pre-processor, `select_action` and post-processor: (D...)."""
    import torch

    batch = make_batch(obs, task, keys)
    if policy.preprocessor is not None:
        batch = policy.preprocessor(batch)
    with torch.inference_mode():
        action = policy.policy.select_action(batch)
    if policy.postprocessor is not None:
        action = policy.postprocessor(action)
    return action.detach().to("cpu").numpy()[0]


def run_episode(env, policy: EvalPolicy, scene: Scene) -> EpisodeLog:
    """One closed-loop episode of `policy` in `scene`; `env` must be a DrivingEnv of `scene.scenario`."""
    obs, info = env.reset(seed=scene.seed)
    if hasattr(policy.policy, "attach"):
        policy.policy.attach(env)
    policy.policy.reset()
    task = env.spec_.description
    keys = set(policy.input_features) or None
    states, agents, dist = [obs["observation.state"]], [_others(env)], [route_distance(env)]
    actions, lat, step_s = [], [], []
    while True:
        t0 = time.perf_counter()
        control = to_control(infer(policy, obs, task, keys), obs["observation.state"], env.dt)
        t1 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(control)
        t2 = time.perf_counter()
        lat.append(t1 - t0)
        step_s.append(t2 - t1)
        actions.append(np.asarray(control, np.float32))
        states.append(obs["observation.state"])
        agents.append(_others(env))
        dist.append(route_distance(env))
        if terminated or truncated:
            break
    from ilkit.collectors.highway.collector import outcome_of

    return EpisodeLog(scene, policy.name, np.asarray(states), np.asarray(actions), agents, np.asarray(dist),
                      np.asarray(lat), np.asarray(step_s), collision=bool(info["crashed"]),
                      offroad=bool(info["offroad"]), success=bool(info["is_success"]),
                      goal_reached=bool(info["goal_reached"]), outcome=outcome_of(info),
                      goal=np.asarray(env.sim.goal_position, np.float64),
                      lanes=[ls.xy for ls in env.map.lanes], route=np.asarray(env.map.route_xy))


def run_scenes(policy: EvalPolicy, scenes: list[Scene], images: bool | None = None) -> list[EpisodeLog]:
    """Roll `policy` out on every scene (one env per scenario/config, reused across seeds)."""
    from ilkit.collectors.highway.env import DrivingEnv

    images = policy.needs_images if images is None else images
    envs: dict[tuple, DrivingEnv] = {}
    logs = []
    for scene in scenes:
        key = (scene.scenario, scene.key[2])
        if key not in envs:
            envs[key] = DrivingEnv(scene.scenario, images=images, config=scene.env_config)
        logs.append(run_episode(envs[key], policy, scene))
    for env in envs.values():
        env.close()
    return logs
