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

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from ilkit.collectors.highway.env import IMAGE_SIZE, DrivingEnv
from ilkit.collectors.highway.scenarios import FPS, SCENARIOS
from ilkit.datasets.schema import IMAGE_KEY, driving_features, flatten
from ilkit.eval.lerobot_common import (GYM_NAMESPACE, DictObservationEnv, default_features, default_features_map,
                                       register_gym_envs, vector_sizes)
from ilkit.eval.policies import register_ilkit_policies

ENV_TYPE = "ilkit_highway"
CAMERA = "topdown"
VECTORS = vector_sizes(driving_features(images=False))


class LeRobotDrivingEnv(DictObservationEnv):
    """`DrivingEnv` with a LeRobot-style dict observation (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, scenario: str, images: bool = True, config: dict | None = None) -> None:
        env = DrivingEnv(scenario, images=True, config=config)  # rendering is needed for eval videos
        super().__init__(env, VECTORS, CAMERA, IMAGE_SIZE, images, action_dim=2)

    @property
    def task_description(self) -> str:
        return self.env.spec_.description

    def _frame(self, obs: dict):
        return flatten(obs), obs.get(IMAGE_KEY)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class IlkitHighwayEnvConfig(EnvConfig):
    """`--env.type=ilkit_highway --env.task=<scenario>`: one ilkit driving scenario at 10 Hz."""

    task: str | None = "roundabout"
    fps: int = FPS
    images: bool = True  # add the top-down camera to the observation (render() works either way)
    episode_length: int | None = None  # steps; default: the scenario's duration at 10 Hz, plus one
    features: dict[str, PolicyFeature] = field(default_factory=default_features(VECTORS, 2))
    features_map: dict[str, str] = field(default_factory=default_features_map(VECTORS, CAMERA, IMAGE_KEY))

    def __post_init__(self) -> None:
        if self.task not in SCENARIOS:
            raise ValueError(f"unknown ilkit scenario {self.task!r}; choose one of: {', '.join(SCENARIOS)}")
        if self.images:
            self.features[f"pixels/{CAMERA}"] = PolicyFeature(type=FeatureType.VISUAL,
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


register_gym_envs(SCENARIOS, f"{__name__}:LeRobotDrivingEnv")
register_ilkit_policies()  # so `--policy.path=` of an ilkit checkpoint resolves its type (see the docstring)
