"""`BCPerturbPolicy`: BC's model trained on perturbed ego poses with corrective action labels.

Recipe (`perturb_batch`), after the l5kit/ChauffeurNet trajectory perturbation named by the spec
(../shared/specs/ccil.md sections 9 and 11: "BC-perturb: ... ego history and perturbation"; "BC ... with
and without perturbation or DART noise"), adapted to a policy that outputs actions instead of poses:

1. With probability `perturb_prob` per sample, draw a lateral offset e ~ N(0, lateral_sigma^2) clipped to
   +-lateral_max (m, + = the driver's right) and a heading offset dpsi ~ N(0, heading_sigma^2) clipped to
   +-heading_max (rad, + = turned right).
2. Displace the ego history in the world frame, ramping in: history frame j of T (0 = oldest,
   T-1 = current) gets w_j = j / (T-1) of the offset (w = 1 when T = 1): position += w_j e n, with n the
   driver's-right unit vector of the recorded current pose; heading += w_j dpsi; velocity and acceleration
   vectors rotate by w_j dpsi. The oldest frame stays on the recorded path, the current pose is fully
   perturbed, as if the ego had drifted off it. Everything else (agents, lanes, route, goal) stays in the
   world frame, so the ego frame built from the perturbed pose sees the scene from the off-path pose.
3. Relabel the steering with a Stanley-style correction back to the recorded path:
       steering* = clip(steering + c_i (-dpsi - atan(stanley_gain e / max(speed, min_speed))), +-steering_limit)
   for chunk step i, with c_i = max(0, 1 - i / (recovery_s fps)) fading the correction along a chunk.
   The acceleration label is kept (the perturbation is lateral only).

Training then minimises BC's loss on the perturbed batch; inference is BC's (no perturbation).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ilkit.policies.bc.configuration_bc import STATE_KEY
from ilkit.policies.bc.modeling_bc import BCPolicy, state_history
from ilkit.policies.bc_perturb.configuration_bc_perturb import BCPerturbConfig
from ilkit.policies.features.frames import wrap_angle


def _rotate(v: Tensor, angle: Tensor) -> Tensor:
    c, s = angle.cos(), angle.sin()
    return torch.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], -1)


def perturb_batch(batch: dict[str, Tensor], config: BCPerturbConfig, action_mean: Tensor, action_std: Tensor,
                  generator: torch.Generator | None = None) -> tuple[dict[str, Tensor], Tensor]:
    """The batch with perturbed ego history and corrected (normalised) steering labels (module docstring).

    `batch` is preprocessed (world-frame observations, MEAN_STD-normalised `action` (B, chunk, 2)); the
    action stats are those the preprocessor used. Returns (new batch, perturbed mask (B,)).
    """
    state = state_history(batch[STATE_KEY].float(), config.n_obs_steps)
    B, T, _ = state.shape
    dev = state.device
    gen = dict(generator=generator, device=dev)
    chosen = torch.rand(B, **gen) < config.perturb_prob
    e = (torch.randn(B, **gen) * config.lateral_sigma).clamp(-config.lateral_max, config.lateral_max) * chosen
    dpsi = (torch.randn(B, **gen) * config.heading_sigma).clamp(-config.heading_max, config.heading_max) * chosen

    w = torch.arange(T, device=dev, dtype=state.dtype) / (T - 1) if T > 1 else torch.ones(1, device=dev)
    heading0 = state[:, -1, 2]
    right = torch.stack([-heading0.sin(), heading0.cos()], -1)  # driver's right in the world frame
    turn = w[None] * dpsi[:, None]  # (B, T)
    new_state = state.clone()
    new_state[..., 0:2] = state[..., 0:2] + (w[None] * e[:, None])[..., None] * right[:, None]
    new_state[..., 2] = wrap_angle(state[..., 2] + turn)
    new_state[..., 3:5] = _rotate(state[..., 3:5], turn)
    new_state[..., 6:8] = _rotate(state[..., 6:8], turn)

    action = batch["action"].reshape(B, -1, 2)
    speed = state[:, -1, 5].abs().clamp(min=config.min_speed)
    correction = -dpsi - torch.atan(config.stanley_gain * e / speed)  # (B,)
    steps = torch.arange(action.shape[1], device=dev, dtype=action.dtype)
    fade = (1 - steps / (config.recovery_s * config.fps)).clamp(min=0)  # (chunk,)
    steering = action[..., 1] * action_std[1] + action_mean[1]
    corrected = (steering + fade[None] * correction[:, None]).clamp(-config.steering_limit, config.steering_limit)
    steering = torch.where(chosen[:, None], corrected, steering)
    new_action = torch.stack([action[..., 0], (steering - action_mean[1]) / action_std[1]], -1)
    return {**batch, STATE_KEY: new_state, "action": new_action}, chosen


class BCPerturbPolicy(BCPolicy):
    """BC whose training batches go through `perturb_batch` (inference unchanged).

    The action mean/std are kept as buffers (saved with the weights) because the corrective labels are
    computed in physical units and the batch's actions arrive normalised by LeRobot's preprocessor.
    """

    config_class = BCPerturbConfig
    name = "bc_perturb"

    def __init__(self, config: BCPerturbConfig, dataset_stats: dict | None = None, dataset_meta=None,
                 **kwargs) -> None:
        super().__init__(config, dataset_stats=dataset_stats, dataset_meta=dataset_meta, **kwargs)
        mean, std = torch.zeros(2), torch.ones(2)
        if dataset_stats and "action" in dataset_stats:
            mean = torch.as_tensor(dataset_stats["action"]["mean"], dtype=torch.float32).reshape(2)
            std = torch.as_tensor(dataset_stats["action"]["std"], dtype=torch.float32).reshape(2)
        self.register_buffer("action_mean", mean)
        self.register_buffer("action_std", std + 1e-8)  # LeRobot's MEAN_STD divides by std + eps, eps = 1e-8

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if not self.training:
            return super().forward(batch, reduction)
        batch, chosen = perturb_batch(batch, self.config, self.action_mean, self.action_std)
        loss, info = super().forward(batch, reduction)
        if reduction != "none":
            info["perturbed_share"] = chosen.float().mean().item()
        return loss, info
