"""`SafeDroneILConfig`: the residual drone policy of "Safe and Robust IL for Drone Navigation in Cluttered
Construction Sites" (../shared/specs/safe_drone_il.md), registered as LeRobot policy type "safe_drone_il".

The three static-data methods of the paper's Table 1 are one switch, `variant`:
    "bc"           vanilla BC: MSE to the expert residual only;
    "bc_cvar"      BC + lambda2 * CVaR_0.1(B)             (the barrier-mean term dropped, spec Sec. 8);
    "bc_cvar_cbf"  BC + lambda1 * mean(B) + lambda2 * CVaR_0.1(B)   (eq. 9, the full loss).
"+ DAgger" is the full loss trained by `ilkit dagger` (ilkit/policies/dagger.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig

STATE_KEY = "observation.state"
PATCH_KEY = "observation.patch"
GOAL_KEY = "observation.goal_delta"
LIDAR_KEY = "observation.lidar"
# The LiDAR is no policy input: the critic's label R = exp(-gamma d_min) is computed from it (it equals the
# dataset's risk.score; LeRobot's processors pass only observation.* keys and the action to the model).
REQUIRED_INPUTS = (STATE_KEY, PATCH_KEY, GOAL_KEY, LIDAR_KEY)
VARIANTS = ("bc", "bc_cvar", "bc_cvar_cbf")


@PreTrainedConfig.register_subclass("safe_drone_il")
@dataclass
class SafeDroneILConfig(PreTrainedConfig):
    """Residual drone policy u = v_curr + pi(f(s)) + u_PID^z with a safety critic r(s) (spec Secs. 2-4).

    Fields (besides LeRobot's `PreTrainedConfig` ones):
        variant: "bc", "bc_cvar" or "bc_cvar_cbf" (module docstring).
        hidden_dim: width of the two hidden layers of the policy MLP and of the critic MLP (256, [P]).
        leaky_slope: LeakyReLU negative slope (0.2, [P]).
        residual_limit: the xy residual is `residual_limit * tanh(.)`, so |dv| <= 2 m/s per axis ([D]).
        lambda1: weight of mean_batch B (0.01, [P]); used by "bc_cvar_cbf".
        lambda2: weight of CVaR_alpha(B) (0.05, [P]); used by "bc_cvar" and "bc_cvar_cbf".
        cvar_alpha: the tail fraction of CVaR, the top ceil(alpha * batch) values of B (0.1, [P]).
        risk_gamma: gamma of the critic label R = exp(-gamma d_min) (2.0, [P]).
        drone_radius: d_min = min LiDAR range - drone_radius, clipped at 0 (0.18 m, [P]/[D]).
        patch_scale: metres per unit for the 7x7 distance patch (its 2 m cap).
        velocity_scale: m/s per unit for the current velocity.
        goal_scale: metres per unit for the goal delta; the scaled delta is clipped to norm <= goal_clip.
        goal_clip: clip of the scaled goal delta's norm (goals are 5-8 m away at the start).
        altitude_kp, altitude_v_max: the fixed altitude controller u_PID^z = clip(kp * dz_goal, +-v_max),
            the same as the env's (ilkit.collectors.pybullet.env.altitude_pid).
        optimizer_lr: Adam learning rate (1e-3, [D]); no weight decay, no scheduler.
        normalization_mapping: IDENTITY everywhere: the model scales its inputs with the fixed physical
            scales above (stable across DAgger's growing dataset) and predicts physical m/s.
        push_to_hub: False, so `lerobot-train` needs no Hub repo id.
    """

    variant: str = "bc_cvar_cbf"
    hidden_dim: int = 256
    leaky_slope: float = 0.2
    residual_limit: float = 2.0
    lambda1: float = 0.01
    lambda2: float = 0.05
    cvar_alpha: float = 0.1
    risk_gamma: float = 2.0
    drone_radius: float = 0.18

    patch_scale: float = 2.0
    velocity_scale: float = 1.0
    goal_scale: float = 4.0
    goal_clip: float = 2.0
    altitude_kp: float = 2.0
    altitude_v_max: float = 0.5

    optimizer_lr: float = 1e-3
    optimizer_grad_clip_norm: float = 10.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
                                 "ENV": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY})
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if not 0 < self.cvar_alpha <= 1:
            raise ValueError(f"cvar_alpha must be in (0, 1], got {self.cvar_alpha}")

    @property
    def uses_cvar(self) -> bool:
        return self.variant in ("bc_cvar", "bc_cvar_cbf")

    @property
    def uses_barrier_mean(self) -> bool:
        return self.variant == "bc_cvar_cbf"

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr, weight_decay=0.0, grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> None:
        return None

    @staticmethod
    def missing_inputs(available: list[str] | dict) -> list[str]:
        """The features the policy needs that `available` lacks."""
        return [k for k in REQUIRED_INPUTS if k not in available]

    def validate_features(self) -> None:
        features = self.input_features or {}
        missing = [k for k in REQUIRED_INPUTS if k not in features]
        if missing:
            raise ValueError(f"the {self.type} policy needs dataset features that are missing: {', '.join(missing)}")
        self.input_features = {k: features[k] for k in REQUIRED_INPUTS}
        action = (self.output_features or {}).get("action")
        if action is None or action.type is not FeatureType.ACTION or tuple(action.shape) != (3,):
            raise ValueError(f"the {self.type} policy needs a 3-d 'action' (vx, vy, vz velocity command)")

    def vector_windows(self, fps: int) -> tuple[dict[str, list[float]], list[str]]:
        """(delta_timestamps, current-frame keys) for ilkit's in-memory loader: every key at the current frame."""
        return {}, [*REQUIRED_INPUTS, "action"]

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
