"""What the ilkit LeRobot environments share (`lerobot_env.py` driving, `lerobot_drone_env.py` drone): the
dict-observation wrapper, observation keys, default features and gym registration. Import stays light."""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

GYM_NAMESPACE = "ilkit"
_STATE_KEY = "observation.state"


def vector_sizes(features: dict[str, dict[str, Any]]) -> dict[str, int]:
    """Dataset observation key -> flat size, for every observation of `features` (given without images)."""
    return {k: int(np.prod(ft["shape"])) for k, ft in features.items() if k.startswith("observation.")}


def env_key(dataset_key: str) -> str:
    """The LeRobot env observation key of a dataset feature (inverse of `preprocess_observation`)."""
    return "agent_pos" if dataset_key == _STATE_KEY else dataset_key.removeprefix("observation.")


class DictObservationEnv(gym.Env):
    """An ilkit env with a LeRobot-style dict observation: every vector feature flat float32 under `env_key`,
    and with `images` the camera under `pixels/<camera>`. Subclasses give `_frame(obs)`: the observation as
    flat dataset features plus the camera image (or None)."""

    def __init__(self, env: gym.Env, vectors: dict[str, int], camera: str, image_size: int, images: bool,
                 action_dim: int) -> None:
        self.env, self.vectors, self.camera, self.images, self.action_dim = env, vectors, camera, images, action_dim
        self.render_mode = "rgb_array"
        self.action_space = env.action_space
        spaces = {env_key(k): gym.spaces.Box(-np.inf, np.inf, (n,), np.float32) for k, n in vectors.items()}
        if images:
            spaces["pixels"] = gym.spaces.Dict({camera: gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)})
        self.observation_space = gym.spaces.Dict(spaces)

    def _frame(self, obs: Any) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        raise NotImplementedError

    def _convert(self, obs: Any) -> dict:
        flat, image = self._frame(obs)
        out = {env_key(k): np.asarray(flat[k], np.float32).reshape(-1) for k in self.vectors}
        if self.images:
            out["pixels"] = {self.camera: image}
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return self._convert(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action, np.float32).reshape(self.action_dim))
        return self._convert(obs), reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def register_gym_envs(scenarios, entry_point: str) -> None:
    """gym ids `ilkit/<scenario>` -> `entry_point` (module:Class) with `scenario` as its keyword."""
    for name in scenarios:
        gym_id = f"{GYM_NAMESPACE}/{name}"
        if gym_id not in gym.registry:
            gym.register(gym_id, entry_point=entry_point, kwargs={"scenario": name})


def default_features(vectors: dict[str, int], action_dim: int) -> Callable[[], dict[str, PolicyFeature]]:
    """`EnvConfig.features` factory: the action and every vector observation (the camera is added when on)."""
    def make() -> dict[str, PolicyFeature]:
        feats = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))}
        feats.update({env_key(k): PolicyFeature(type=FeatureType.STATE, shape=(n,)) for k, n in vectors.items()})
        return feats
    return make


def default_features_map(vectors: dict[str, int], camera: str, image_key: str) -> Callable[[], dict[str, str]]:
    """`EnvConfig.features_map` factory: env keys -> dataset feature names."""
    def make() -> dict[str, str]:
        return {ACTION: ACTION, f"pixels/{camera}": image_key, **{env_key(k): k for k in vectors},
                "agent_pos": OBS_STATE}
    return make
