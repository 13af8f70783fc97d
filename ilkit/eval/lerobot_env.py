"""The ilkit driving scenarios as a LeRobot environment (`--env.type=ilkit_highway`), for stock `lerobot-eval`.

    lerobot-eval --env.discover_packages_path=ilkit.eval --env.type=ilkit_highway --env.task=roundabout \\
        --policy.path=CKPT/pretrained_model --policy.device=cpu --eval.n_episodes=10 --eval.batch_size=1 \\
        --output_dir=OUT

Import: LeRobot 0.6.1's documented plugin hook `--env.discover_packages_path=<package>` imports the package
and every submodule before parsing (`lerobot/configs/parser.py::load_plugin`), which registers
`IlkitHighwayEnvConfig` with `EnvConfig`, the gymnasium ids `ilkit/<scenario>`, and (by importing every
`ilkit.policies.<method>`) ilkit's policy configs. It must name a *package* (load_plugin walks `__path__`),
hence `ilkit.eval`, whose submodules import nothing heavy at module level. `--policy.discover_packages_path`
cannot be combined with `--policy.path` in 0.6.1 (the pretrained config re-parses the raw `--policy.*`
arguments and rejects it), which is why the env plugin registers the policies too.

Observations follow LeRobot's conventions (`lerobot/envs/utils.py::preprocess_observation`):
`agent_pos` -> `observation.state`, `pixels: {"topdown": HxWx3 uint8}` -> `observation.images.topdown`, and every
other key `k` -> `observation.k`, all flat as in the dataset (LeRobot converts them to float32 tensors, so
`observation.command` and `observation.agents_id` arrive as floats). `info["is_success"]` is the goal reached
without collision or off-road; `render()` returns the 96x96 top-down RGB frame at `metadata["render_fps"]` = 10.
Actions are physical (acceleration m/s², steering rad); waypoint policies need `ilkit eval` (its tracker).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from ilkit.collectors.highway.env import IMAGE_SIZE, DrivingEnv
from ilkit.collectors.highway.scenarios import FPS, SCENARIOS
from ilkit.datasets.schema import IMAGE_KEY, driving_features, flatten
from ilkit.eval.policies import register_ilkit_policies

ENV_TYPE = "ilkit_highway"
GYM_NAMESPACE = "ilkit"
_STATE_KEY = "observation.state"


def _vector_keys() -> dict[str, int]:
    """Dataset observation key -> flat size, for every vector observation."""
    return {k: int(np.prod(ft["shape"])) for k, ft in driving_features(images=False).items()
            if k.startswith("observation.")}


def env_key(dataset_key: str) -> str:
    """The LeRobot env observation key of a dataset feature (inverse of `preprocess_observation`)."""
    return "agent_pos" if dataset_key == _STATE_KEY else dataset_key.removeprefix("observation.")


class LeRobotDrivingEnv(gym.Env):
    """`DrivingEnv` with a LeRobot-style dict observation (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, scenario: str, images: bool = True, config: dict | None = None) -> None:
        self.env = DrivingEnv(scenario, images=True, config=config)  # rendering is needed for eval videos
        self.images = images
        self.render_mode = "rgb_array"
        self.action_space = self.env.action_space
        spaces = {env_key(k): gym.spaces.Box(-np.inf, np.inf, (n,), np.float32) for k, n in _vector_keys().items()}
        if images:
            spaces["pixels"] = gym.spaces.Dict(
                {"topdown": gym.spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8)})
        self.observation_space = gym.spaces.Dict(spaces)

    @property
    def task_description(self) -> str:
        return self.env.spec_.description

    def _convert(self, obs: dict[str, np.ndarray]) -> dict:
        flat = flatten(obs)
        out = {env_key(k): np.asarray(flat[k], np.float32) for k in _vector_keys()}
        if self.images:
            out["pixels"] = {"topdown": obs[IMAGE_KEY]}
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return self._convert(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, np.float32).reshape(2))
        return self._convert(obs), reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def register_gym_envs() -> None:
    for name in SCENARIOS:
        gym_id = f"{GYM_NAMESPACE}/{name}"
        if gym_id not in gym.registry:
            gym.register(gym_id, entry_point=f"{__name__}:LeRobotDrivingEnv", kwargs={"scenario": name})


def _default_features() -> dict[str, PolicyFeature]:
    feats = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(2,))}
    feats.update({env_key(k): PolicyFeature(type=FeatureType.STATE, shape=(n,)) for k, n in _vector_keys().items()})
    return feats


def _default_features_map() -> dict[str, str]:
    return {ACTION: ACTION, "pixels/topdown": IMAGE_KEY, **{env_key(k): k for k in _vector_keys()},
            "agent_pos": OBS_STATE}


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class IlkitHighwayEnvConfig(EnvConfig):
    """`--env.type=ilkit_highway --env.task=<scenario>`: one ilkit driving scenario at 10 Hz."""

    task: str | None = "roundabout"
    fps: int = FPS
    images: bool = True  # add the top-down camera to the observation (render() works either way)
    episode_length: int | None = None  # steps; default: the scenario's duration at 10 Hz, plus one
    features: dict[str, PolicyFeature] = field(default_factory=_default_features)
    features_map: dict[str, str] = field(default_factory=_default_features_map)

    def __post_init__(self) -> None:
        if self.task not in SCENARIOS:
            raise ValueError(f"unknown ilkit scenario {self.task!r}; choose one of: {', '.join(SCENARIOS)}")
        if self.images:
            self.features["pixels/topdown"] = PolicyFeature(type=FeatureType.VISUAL,
                                                            shape=(IMAGE_SIZE, IMAGE_SIZE, 3))

    @property
    def package_name(self) -> str:
        return __name__

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        steps = self.episode_length or int(round(SCENARIOS[self.task].full_config()["duration"] * FPS)) + 1
        return {"images": self.images, "max_episode_steps": steps}


register_gym_envs()
register_ilkit_policies()  # so `--policy.path=` of an ilkit checkpoint resolves its type (see the docstring)
