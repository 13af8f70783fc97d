"""The drone construction site as a LeRobot environment (`--env.type=ilkit_drone`), for stock `lerobot-eval`.

    lerobot-eval --env.discover_packages_path=ilkit.eval --env.type=ilkit_drone \\
        --policy.path=CKPT/pretrained_model --policy.device=cpu --eval.n_episodes=15 --eval.batch_size=1 \\
        --output_dir=OUT

Registration works as for the driving env (`ilkit/eval/lerobot_env.py`): `--env.discover_packages_path=ilkit.eval`
imports this module, which registers `IlkitDroneEnvConfig` with `EnvConfig` and the gymnasium id
`ilkit/drone-construction`. Module import is light (gymnasium, numpy, LeRobot's config classes and the drone
modules, which load pybullet only when an env is built).

Observations follow LeRobot's conventions (`lerobot/envs/utils.py::preprocess_observation`) and match the
dataset features of `ilkit/collectors/pybullet/collector.py` key for key, flat float32: `agent_pos` (6: x, y,
z, vx, vy, vz) -> `observation.state`; `goal` (3), `goal_delta` (3), `lidar` (360), `patch` (49) ->
`observation.<k>`; with `--env.images=true` also `pixels: {"onboard": 64x64x3 uint8}` ->
`observation.images.onboard` (off by default: the paper's drone has no camera). The action is the
world-frame velocity command (vx, vy, vz) in m/s, as in the dataset's `action`; policies that output a
residual add the current velocity and the altitude controller themselves. `info["is_success"]` is the goal
reached (within the success radius) without collision; a collision terminates the episode. `render()`
returns the 64x64 onboard view towards the goal at `metadata["render_fps"]` = 60.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from ilkit.collectors.pybullet.collector import DESCRIPTION, IMAGE_KEY, features, observation_frame
from ilkit.collectors.pybullet.env import CAMERA_SIZE, FPS, SCENARIO, TIME_LIMIT_S, DroneConstructionEnv
from ilkit.eval.lerobot_common import (GYM_NAMESPACE, DictObservationEnv, default_features, default_features_map,
                                       register_gym_envs, vector_sizes)

ENV_TYPE = "ilkit_drone"
SCENARIOS = (SCENARIO,)
CAMERA_NAME = IMAGE_KEY.removeprefix("observation.images.")
VECTORS = vector_sizes(features(images=False))


class LeRobotDroneEnv(DictObservationEnv):
    """`DroneConstructionEnv` with a LeRobot-style dict observation (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, scenario: str = SCENARIO, images: bool = False, config: dict | None = None) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown ilkit drone scenario {scenario!r}; choose one of: {', '.join(SCENARIOS)}")
        env = DroneConstructionEnv(images=images, config=config)
        super().__init__(env, VECTORS, CAMERA_NAME, CAMERA_SIZE, images, action_dim=3)

    @property
    def task_description(self) -> str:
        return DESCRIPTION

    @property
    def task(self) -> str:
        return SCENARIO

    def _frame(self, obs: dict):
        frame = observation_frame(obs)
        return frame, frame.get(IMAGE_KEY)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class IlkitDroneEnvConfig(EnvConfig):
    """`--env.type=ilkit_drone [--env.task=drone-construction]`: the drone construction site at 60 Hz."""

    task: str | None = SCENARIO
    fps: int = FPS
    images: bool = False  # add the onboard camera (observation.images.onboard); render() works either way
    episode_length: int | None = None  # steps; default: the 30 s time limit at 60 Hz (sets the env's limit)
    features: dict[str, PolicyFeature] = field(default_factory=default_features(VECTORS, 3))
    features_map: dict[str, str] = field(default_factory=default_features_map(VECTORS, CAMERA_NAME, IMAGE_KEY))

    def __post_init__(self) -> None:
        if self.task not in SCENARIOS:
            raise ValueError(f"unknown ilkit drone scenario {self.task!r}; choose one of: {', '.join(SCENARIOS)}")
        if self.fps != FPS:
            raise ValueError(f"the drone env runs at {FPS} Hz (got --env.fps={self.fps})")
        if self.episode_length is not None and self.episode_length < 1:
            raise ValueError(f"--env.episode_length must be >= 1 (got {self.episode_length})")
        if self.images:
            self.features[f"pixels/{CAMERA_NAME}"] = PolicyFeature(type=FeatureType.VISUAL,
                                                                  shape=(CAMERA_SIZE, CAMERA_SIZE, 3))

    @property
    def package_name(self) -> str:
        return __name__

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        steps = self.episode_length or int(round(TIME_LIMIT_S * FPS))
        return {"images": self.images, "config": {"time_limit_s": steps / FPS}, "max_episode_steps": steps}


register_gym_envs(SCENARIOS, f"{__name__}:LeRobotDroneEnv")
