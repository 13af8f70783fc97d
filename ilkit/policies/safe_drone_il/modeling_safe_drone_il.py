"""`SafeDroneILPolicy`: residual MLP policy + safety critic, trained with BC, barrier cost and CVaR.

The paper's equations, one function each (../shared/specs/safe_drone_il.md, Sec. 4):
    features      f(s) = [patch / 2 m, v_curr / 1 m/s, clip(goal_delta / 4 m)]            (55-d)
    residual      u = v_curr + pi(f(s)) + u_PID^z                                   (`final_command`)
    critic        R_gt = exp(-2 d_min), d_min from the LiDAR (= risk.score), L_critic = (r(s) - R_gt)^2  (eq. 7, 8)
    barrier       B(s, u) = r(s) * ||u_final||^2, r detached                       (`barrier_cost`, eq. 10)
    CVaR          CVaR_alpha(B) = mean of the top ceil(alpha * batch) values of B   (`cvar`, eq. 5)
    policy loss   ||pi(s) - du*||^2 + lambda1 mean(B) + lambda2 CVaR_0.1(B),  du* = u*_xy - v_xy  (`policy_loss`, eq. 9)

The critic has its own loss and receives no gradient from the policy loss; both are summed into the one
loss LeRobot's training loop minimises (their parameters are disjoint).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from ilkit.policies.safe_drone_il.configuration_safe_drone_il import (
    GOAL_KEY, LIDAR_KEY, PATCH_KEY, STATE_KEY, SafeDroneILConfig)

FEATURE_DIM = 55


def drone_features(batch: dict[str, Tensor], config: SafeDroneILConfig) -> Tensor:
    """f(s): the 55-d scaled input (B, 55) from world-frame dataset features (world axes: no yaw is modelled)."""
    patch = batch[PATCH_KEY].float().reshape(-1, 49) / config.patch_scale
    velocity = batch[STATE_KEY].float().reshape(-1, 6)[:, 3:6] / config.velocity_scale
    goal = batch[GOAL_KEY].float().reshape(-1, 3) / config.goal_scale
    goal = goal * (config.goal_clip / goal.norm(dim=-1, keepdim=True).clamp(min=config.goal_clip))
    return torch.cat([patch, velocity, goal], -1)


def altitude_command(batch: dict[str, Tensor], config: SafeDroneILConfig) -> Tensor:
    """u_PID^z (B,): the fixed altitude controller on the goal height."""
    dz = batch[GOAL_KEY].float().reshape(-1, 3)[:, 2]
    return (config.altitude_kp * dz).clamp(-config.altitude_v_max, config.altitude_v_max)


def final_command(batch: dict[str, Tensor], residual: Tensor, config: SafeDroneILConfig) -> Tensor:
    """u_final = v_curr + [pi(f(s)), 0] + [0, 0, u_PID^z]  (B, 3); the z residual is 0 ([D])."""
    v = batch[STATE_KEY].float().reshape(-1, 6)[:, 3:6]
    return torch.cat([v[:, :2] + residual, altitude_command(batch, config)[:, None]], -1)


def barrier_cost(risk: Tensor, command: Tensor) -> Tensor:
    """B(s, u) = r(s) * ||u_final||^2 (B,); the risk is detached, so the gradient reaches pi through u."""
    return risk.detach() * (command ** 2).sum(-1)


def cvar(values: Tensor, alpha: float) -> Tensor:
    """CVaR_alpha: the mean of the top ceil(alpha * n) values (the worst alpha fraction of the batch)."""
    k = max(1, math.ceil(alpha * values.numel()))
    return torch.topk(values.reshape(-1), k).values.mean()


def risk_target(batch: dict[str, Tensor], config: SafeDroneILConfig) -> Tensor:
    """R_gt = exp(-gamma d_min) (B,), d_min = min LiDAR range - radius, clipped at 0 (eq. 7)."""
    d_min = (batch[LIDAR_KEY].float().reshape(batch[LIDAR_KEY].shape[0], -1).amin(-1) - config.drone_radius).clamp(min=0)
    return torch.exp(-config.risk_gamma * d_min)


def expert_residual(batch: dict[str, Tensor]) -> Tensor:
    """du* = u*_xy - v_curr,xy (B, 2): the expert's command relative to the current velocity."""
    return batch["action"].float().reshape(-1, 3)[:, :2] - batch[STATE_KEY].float().reshape(-1, 6)[:, 3:5]


def policy_loss(residual: Tensor, target: Tensor, barrier: Tensor, config: SafeDroneILConfig) -> tuple[Tensor, dict]:
    """Eq. 9 for the configured variant; returns the loss and its terms."""
    bc = ((residual - target) ** 2).sum(-1).mean()
    mean_b, tail = barrier.mean(), cvar(barrier, config.cvar_alpha)
    loss = bc + (config.lambda1 * mean_b if config.uses_barrier_mean else 0) \
        + (config.lambda2 * tail if config.uses_cvar else 0)
    return loss, {"bc_loss": bc.item(), "barrier_mean": mean_b.item(), "barrier_cvar": tail.item()}


def mlp(config: SafeDroneILConfig, out: int) -> nn.Sequential:
    h, s = config.hidden_dim, config.leaky_slope
    return nn.Sequential(nn.Linear(FEATURE_DIM, h), nn.LeakyReLU(s), nn.Linear(h, h), nn.LeakyReLU(s), nn.Linear(h, out))


class SafeDroneILPolicy(PreTrainedPolicy):
    """`forward` returns policy loss + critic loss; `select_action` returns the physical command (B, 3) m/s."""

    config_class = SafeDroneILConfig
    name = "safe_drone_il"

    def __init__(self, config: SafeDroneILConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.policy_net = mlp(config, 2)
        self.critic_net = mlp(config, 1)

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        pass

    def residual(self, features: Tensor) -> Tensor:
        """pi(f(s)) (B, 2): the xy velocity correction, tanh-limited to `residual_limit`."""
        return self.config.residual_limit * torch.tanh(self.policy_net(features) / self.config.residual_limit)

    def risk(self, features: Tensor) -> Tensor:
        """r(s) in [0, 1] (B,)."""
        return torch.sigmoid(self.critic_net(features))[:, 0]

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        f = drone_features(batch, self.config)
        residual = self.residual(f)
        risk = self.risk(f)
        barrier = barrier_cost(risk, final_command(batch, residual, self.config))
        loss, info = policy_loss(residual, expert_residual(batch), barrier, self.config)
        critic = F.mse_loss(risk, risk_target(batch, self.config))
        info["critic_loss"] = critic.item()
        return loss + critic, info

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        return final_command(batch, self.residual(drone_features(batch, self.config)), self.config)
