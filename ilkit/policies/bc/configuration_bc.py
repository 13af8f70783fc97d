"""`BCConfig`: behaviour cloning from ego history and vectorised context, as a LeRobot 0.6 policy plugin.

Plugin mechanics (LeRobot 0.6.1, see docs/ARCHITECTURE.md, "Policy plugins"): LeRobot finds a policy by its
registered config type (`@PreTrainedConfig.register_subclass("bc")`) and then imports, by naming convention,
`BCPolicy` from the sibling `modeling_bc` module and `make_bc_pre_post_processors` from `processor_bc`.
Importing `ilkit.policies.bc` registers the type. ilkit is not a `lerobot_policy_*` distribution, so stock
LeRobot scripts import it with `--policy.discover_packages_path=ilkit.policies` (which imports the
package and each of its sub-packages); `ilkit train` imports it itself.

Normalisation choice: ilkit datasets are stored in the world frame and `observation.state` holds the ego
pose that *defines* the policy frame, so normalising observations with dataset mean/std before the model
would destroy the geometry (world positions have a mean of hundreds of metres). All `observation.*`
features therefore pass through LeRobot's processors with IDENTITY; the model transforms them into the
ego frame and scales them with the fixed physical scales below. The action is normalised with MEAN_STD
by LeRobot's processors (dataset stats), so the model predicts normalised actions and the
postprocessor returns physical ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

# The features BC reads (all at the current frame, except observation.state over the history window).
STATE_KEY = "observation.state"
CONTEXT_KEYS = (
    "observation.agents",
    "observation.agents_mask",
    "observation.lanes",
    "observation.lanes_width",
    "observation.lanes_goal_dist",
    "observation.lanes_mask",
    "observation.lanes_meta",
    "observation.goal",
    "observation.route",
    "observation.route_mask",
    "observation.command",
)
REQUIRED_INPUTS = (STATE_KEY, *CONTEXT_KEYS)
N_COMMANDS = 6  # follow_lane, left, right, straight, change_lane_left, change_lane_right (docs/DATASETS.md)


@PreTrainedConfig.register_subclass("bc")
@dataclass
class BCConfig(PreTrainedConfig):
    """Behaviour cloning: ego history + context at the current frame, in the ego frame -> next action(s).

    Fields (besides LeRobot's `input_features`, `output_features`, `device`, ... of `PreTrainedConfig`):
        n_obs_steps: frames of `observation.state` history, current frame included, 0.1 s apart (LeRobot's
            `observation_delta_indices` = [-(n_obs_steps-1), ..., 0]; it windows every observation.* key,
            the model then uses only the current frame of the context keys).
        chunk_size: actions predicted per call, from the current frame on (`action_delta_indices`).
        n_action_steps: actions of a predicted chunk executed before the policy predicts again (<= chunk_size).
        hidden_dim: width of the element encoders and of each pooled context vector.
        head_dim: width of the two hidden layers of the action head.
        command_dim: size of the navigation-command embedding.
        dropout: dropout in the action head (0 = off).
        loss: "l1" (default) or "mse", on MEAN_STD-normalised actions, averaged over non-padded chunk steps.
        position_scale: metres per unit for ego-frame positions (and goal distance).
        speed_scale: m/s per unit for ego-frame velocities, speeds and lane speed limits.
        accel_scale: m/s^2 per unit for ego-frame accelerations.
        goal_dist_scale: metres per unit for the lanes' route distance to the goal.
        width_scale: metres per unit for lane widths and vehicle sizes.
        normalization_mapping: LeRobot processor normalisation per feature type (see module docstring).
        optimizer_lr, optimizer_weight_decay, optimizer_grad_clip_norm: the AdamW preset LeRobot's trainer
            uses (`get_optimizer_preset`); no LR scheduler.
        push_to_hub: False, so `lerobot-train` needs no Hub repo id (LeRobot's own default is True).
    """

    n_obs_steps: int = 5
    chunk_size: int = 1
    n_action_steps: int = 1

    hidden_dim: int = 128
    head_dim: int = 256
    command_dim: int = 16
    dropout: float = 0.0
    loss: str = "l1"

    position_scale: float = 50.0
    speed_scale: float = 20.0
    accel_scale: float = 5.0
    goal_dist_scale: float = 100.0
    width_scale: float = 5.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0

    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_obs_steps < 1 or self.chunk_size < 1:
            raise ValueError("n_obs_steps and chunk_size must be >= 1")
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(f"n_action_steps must be in [1, chunk_size={self.chunk_size}], got {self.n_action_steps}")
        if self.loss not in ("l1", "mse"):
            raise ValueError(f"loss must be 'l1' or 'mse', got {self.loss!r}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                           grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> None:
        return None

    @staticmethod
    def missing_inputs(available: list[str] | dict) -> list[str]:
        """The features BC needs that `available` (feature names) lacks."""
        return [k for k in REQUIRED_INPUTS if k not in available]

    def validate_features(self) -> None:
        """Keep only the inputs BC reads (drops images and `observation.agents_id`); check they are all there."""
        features = self.input_features or {}
        missing = self.missing_inputs(features)
        if missing:
            raise ValueError(f"the {self.type} policy needs dataset features that are missing: {', '.join(missing)}")
        self.input_features = {k: features[k] for k in REQUIRED_INPUTS}
        action = (self.output_features or {}).get("action")
        if action is None or action.type is not FeatureType.ACTION or tuple(action.shape) != (2,):
            raise ValueError(f"the {self.type} policy needs a 2-d 'action' (acceleration, steering) output feature")

    def vector_windows(self, fps: int) -> tuple[dict[str, list[float]], list[str]]:
        """(delta_timestamps, current-frame keys) for ilkit's fast in-memory loader (`VectorWindows`)."""
        delta_timestamps = {
            STATE_KEY: [i / fps for i in self.observation_delta_indices],
            "action": [i / fps for i in self.action_delta_indices],
        }
        return delta_timestamps, list(CONTEXT_KEYS)

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
