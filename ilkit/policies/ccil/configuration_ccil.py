"""`CCILConfig` (`--policy.type=ccil`): context-conditioned imitation learning (Guo et al.), as a LeRobot policy.

Implements ../shared/specs/ccil.md. Defaults are the spec's ([P] paper, [C] authors' code); the places where
ilkit departs are listed in docs/RESULTS.md ("CCIL: departures from the spec"). Plugin mechanics,
normalisation and the world-frame inputs are those of BC (see `ilkit.policies.bc.configuration_bc`):
observations pass LeRobot's processors unchanged and the model builds its own frame.

Ablations of the paper's Table II are config fields, so each is one CLI flag away
(`ilkit train --policy ccil --set KEY=VALUE`, or `lerobot-train --policy.KEY=VALUE`):

| Table II row | setting |
|---|---|
| w explicit ego | `ego_input=true` |
| w ego dropout | `ego_input=true ego_dropout=0.5` |
| w ego coordinate (ChauffeurNet frame) | `frame=ego` (yaw noise U(-pi/3, pi/3), `yaw_noise`) |
| std = 0, 1, 2, 3 | `sigma=0` ... `sigma=3` |
| w/o causal Trans | `temporal=mlp` |
| w/o LQR | `use_lqr=false` (evaluation only) |
| w/o regularization | `optimizer_weight_decay=0` |
| w/o auxiliary | `aux_weight=0` |
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.optim.schedulers import ConstantWithWarmupSchedulerConfig

from ilkit.policies.ccil.lqr import LQRWeights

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
)
# observation.state is read for the frame origins, the targets and the LQR's initial state, never as a
# network input (unless `ego_input`).
REQUIRED_INPUTS = (STATE_KEY, *CONTEXT_KEYS)
FRAMES = ("goal", "ego")
TEMPORAL = ("causal_transformer", "mlp")
MAP_ENCODERS = ("vectors", "flat")


@PreTrainedConfig.register_subclass("ccil")
@dataclass
class CCILConfig(PreTrainedConfig):
    """CCIL: the ego's future poses from context only, in a perturbed goal-oriented frame.

    Fields (besides LeRobot's `input_features`, `output_features`, `device`, ... of `PreTrainedConfig`):
        n_history_tokens: frame tokens the temporal model sees, the last one at the current frame [C 15].
        token_stride: frames between consecutive tokens [C 2, i.e. 0.2 s].
        horizon: future poses predicted per token, one per frame (0.1 s) [C 15].
        agent_history: history steps of each agent in its feature vector, current included [P 3].
        sigma: std of the frame origin's Gaussian noise, m, training only [P 2]. Independent per token [C].
        frame: "goal" (x-axis from the origin to the goal, CCIL [P]) or "ego" (x-axis along the ego heading
            plus U(-yaw_noise, yaw_noise) in training: the ChauffeurNet-frame ablation).
        yaw_noise: half-width of the uniform heading noise of the "ego" frame, rad [C pi/3].
        ego_input: add an explicit ego token (pose, velocity in the frame) to the global encoder (ablation).
        ego_dropout: probability of dropping the ego token per sample in training (ablation, with ego_input).
        temporal: "causal_transformer" [C] or "mlp" over the concatenated frame embeddings (ablation; it
            predicts from the current token only, so the auxiliary loss has no past predictions to use).
        d_model, n_heads, dim_feedforward, dropout: shared Transformer sizes [C 128, 8, 128, 0.1].
        map_encoder: "vectors" (per-vector embedding, map_layers Transformer layers, max-pool [C]) or "flat"
            (one MLP over a polyline's concatenated vectors: ilkit's CPU-budget option).
        map_layers: Transformer layers over the vectors of each polyline [C 3] ("vectors" only).
        global_layers: Transformer layers over a frame's goal, agent and polyline tokens [C 6].
        temporal_layers: causal Transformer layers over the history tokens [C 3].
        aux_weight: alpha, weight of the auxiliary loss over the past tokens' predictions [C 0.3].
        use_lqr: smooth the prediction with `lqr_smooth` from the true ego state before tracking [P].
        lqr_w_psi, lqr_w_omega, lqr_w_acc, lqr_w_alpha, lqr_w_jerk, lqr_w_jerk_psi: LQR cost weights
            (spec section 5) [C 1, 0.1, 0.1, 0.1, 0.01, 1e-6], except lqr_w_acc = 0.01: at 0.1 the LQR cuts the
            centripetal acceleration of highway-env's tight roundabout (v^2/R ~ 4-5 m/s^2) and, fed the expert's
            own future, left the road in 6 of 10 roundabout scenes (1 of 10 at 0.01; calibrated on seeds
            0-9, not the evaluation seeds, with benchmarks/ccil_control_oracle.py).
        position_scale: metres per unit of the network's position inputs and outputs.
        speed_scale: m/s per unit of speeds (agents, lane speed limits, ego token).
        goal_dist_scale: metres per unit of the lanes' route distance to the goal.
        width_scale: metres per unit of widths and vehicle sizes.
        normalization_mapping: IDENTITY everywhere: the model needs world-frame values, and its output is
            a trajectory that `ilkit eval` tracks, not a normalised action.
        optimizer_lr, optimizer_weight_decay, optimizer_grad_clip_norm: AdamW [C 5e-4, 1e-4 (= beta, the L2
            regulariser)]; grad clip is ilkit's.
        scheduler_warmup_steps: linear warm-up of the learning rate [C 10k; ilkit's default is 500 for
            CPU-length runs, see docs/RESULTS.md].
        push_to_hub: False, so `lerobot-train` needs no Hub repo id.
    """

    n_history_tokens: int = 15
    token_stride: int = 2
    horizon: int = 15
    agent_history: int = 3

    sigma: float = 2.0
    frame: str = "goal"
    yaw_noise: float = math.pi / 3
    ego_input: bool = False
    ego_dropout: float = 0.0
    temporal: str = "causal_transformer"

    d_model: int = 128
    n_heads: int = 8
    dim_feedforward: int = 128
    dropout: float = 0.1
    map_encoder: str = "vectors"
    map_layers: int = 3
    global_layers: int = 6
    temporal_layers: int = 3

    aux_weight: float = 0.3
    use_lqr: bool = True
    lqr_w_psi: float = LQRWeights.w_psi
    lqr_w_omega: float = LQRWeights.w_omega
    lqr_w_acc: float = LQRWeights.w_acc
    lqr_w_alpha: float = LQRWeights.w_alpha
    lqr_w_jerk: float = LQRWeights.w_jerk
    lqr_w_jerk_psi: float = LQRWeights.w_jerk_psi

    position_scale: float = 10.0
    speed_scale: float = 20.0
    goal_dist_scale: float = 100.0
    width_scale: float = 5.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    optimizer_lr: float = 5e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 500

    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.n_history_tokens, self.token_stride, self.horizon, self.agent_history) < 1:
            raise ValueError("n_history_tokens, token_stride, horizon and agent_history must be >= 1")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if self.temporal not in TEMPORAL:
            raise ValueError(f"temporal must be one of {TEMPORAL}, got {self.temporal!r}")
        if self.map_encoder not in MAP_ENCODERS:
            raise ValueError(f"map_encoder must be one of {MAP_ENCODERS}, got {self.map_encoder!r}")
        if self.sigma < 0 or self.yaw_noise < 0 or not 0.0 <= self.ego_dropout <= 1.0:
            raise ValueError("sigma and yaw_noise must be >= 0 and ego_dropout in [0, 1]")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")

    # ---- LeRobot hooks ----------------------------------------------------------------------------------
    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                           grad_clip_norm=self.optimizer_grad_clip_norm)

    def get_scheduler_preset(self) -> ConstantWithWarmupSchedulerConfig | None:
        if self.scheduler_warmup_steps <= 0:
            return None
        return ConstantWithWarmupSchedulerConfig(num_warmup_steps=self.scheduler_warmup_steps)

    @staticmethod
    def missing_inputs(available: list[str] | dict) -> list[str]:
        """The features CCIL needs that `available` (feature names) lacks."""
        return [k for k in REQUIRED_INPUTS if k not in available]

    def validate_features(self) -> None:
        """Keep only the inputs CCIL reads; check they are all there."""
        features = self.input_features or {}
        missing = self.missing_inputs(features)
        if missing:
            raise ValueError(f"the ccil policy needs dataset features that are missing: {', '.join(missing)}")
        self.input_features = {k: features[k] for k in REQUIRED_INPUTS}
        if (self.output_features or {}).get("action") is None:
            raise ValueError("the ccil policy needs the dataset's 'action' feature (LeRobot's output feature); "
                             "it is not a training target: CCIL learns future poses from observation.state")
        if self.output_features["action"].type is not FeatureType.ACTION:
            raise ValueError("the dataset's 'action' feature must be of type ACTION")

    @property
    def token_offsets(self) -> list[int]:
        """Frame offsets of the history tokens, oldest first, the last one 0 (the current frame)."""
        return [self.token_stride * (h - self.n_history_tokens + 1) for h in range(self.n_history_tokens)]

    @property
    def token_positions(self) -> list[int]:
        """Indices of the history tokens' frames in the `observation_delta_indices` window."""
        return [o - self.token_offsets[0] for o in self.token_offsets]

    @property
    def observation_delta_indices(self) -> list[int]:
        """Every frame from the oldest token to the last token's horizon: the state window that holds the
        tokens' frame origins and every token's targets (LeRobot windows every observation.* key with it)."""
        return list(range(self.token_offsets[0], self.horizon + 1))

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def vector_windows(self, fps: int) -> tuple[dict[str, list[float]], list[str]]:
        """(delta_timestamps, current-frame keys) for ilkit's in-memory loader: the state over the whole window,
        the context only at the token frames."""
        delta_timestamps = {STATE_KEY: [i / fps for i in self.observation_delta_indices]}
        delta_timestamps.update({k: [i / fps for i in self.token_offsets] for k in CONTEXT_KEYS})
        return delta_timestamps, []
