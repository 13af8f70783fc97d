"""`BCPolicy`: a small vectorised behaviour-cloning policy over ilkit's world-frame driving features.

Inputs (world frame, flat, as stored; see docs/DATASETS.md) are moved into the **ego frame** at the current
ego pose with the shared frame functions (`ilkit.policies.features.frames`), then encoded:

    ego history  (T frames of x, y, cos/sin heading, vx, vy, speed, ax, ay, yaw rate)  -> MLP
    agents       (32 x [5 history steps x (x, y, cos, sin, vx, vy, length, width, valid)]) -> MLP, masked max-pool
    lanes        (32 x [20 points x (x, y, width, goal dist, reachable, valid)] + meta)    -> MLP, masked max-pool
    route        (30 points x (x, y, valid))                                              -> MLP
    goal         (x, y, distance)                     command (embedding of 6)
    concat -> MLP head -> chunk_size x (acceleration, steering), MEAN_STD-normalised.

`forward` accepts both LeRobot's windowed batches (every observation.* key with a time axis) and ilkit's
fast loader (only observation.state windowed); context keys are read at the last (current) frame.
"""

from __future__ import annotations

from collections import deque

import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from ilkit.datasets.schema import LAYOUTS
from ilkit.policies.bc.configuration_bc import CONTEXT_KEYS, N_COMMANDS, STATE_KEY, BCConfig
from ilkit.policies.features.frames import ego_frame, to_frame

HISTORY_FEATURES = 10
AGENT_FEATURES = 9
LANE_POINT_FEATURES = 6
LANE_META_FEATURES = 5
ROUTE_FEATURES = 3
GOAL_FEATURES = 3
_FLAT_SIZE = {"observation.goal": 2, "observation.command": 1, "observation.route_mask": 30}


def _numel(key: str) -> int:
    if key in LAYOUTS:
        n = 1
        for d in LAYOUTS[key]:
            n *= d
        return n
    return _FLAT_SIZE[key]


def current_frame(x: Tensor, batch_size: int, key: str) -> Tensor:
    """A context feature at the current frame, in its logical layout: (B, *layout).

    Accepts (B, D), (B, T, D), and for 1-element features (B,) and (B, T), as LeRobot batches them.
    """
    x = x.reshape(batch_size, -1, _numel(key))[:, -1]
    return x.reshape(batch_size, *LAYOUTS[key]) if key in LAYOUTS else x


def state_history(state: Tensor, n_obs_steps: int) -> Tensor:
    """observation.state as (B, n_obs_steps, 11): a missing history repeats its oldest frame (LeRobot's clamp)."""
    if state.ndim == 2:
        state = state[:, None]
    if state.shape[1] < n_obs_steps:
        state = torch.cat([state[:, :1].expand(-1, n_obs_steps - state.shape[1], -1), state], 1)
    return state[:, -n_obs_steps:]


def ego_inputs(batch: dict[str, Tensor], config: BCConfig) -> dict[str, Tensor]:
    """Ego-frame, scaled model inputs from a world-frame batch (the frame is the current ego pose)."""
    P, V, A, W = config.position_scale, config.speed_scale, config.accel_scale, config.width_scale
    state = state_history(batch[STATE_KEY].float(), config.n_obs_steps)
    B = state.shape[0]
    ctx = {k: current_frame(batch[k], B, k) for k in CONTEXT_KEYS}
    frame = ego_frame(state[:, -1, 0:2], state[:, -1, 2])

    xy, heading, vel = to_frame(state[..., 0:2], state[..., 2], frame, velocities=state[..., 3:5])
    _, _, acc = to_frame(state[..., 0:2], None, frame, velocities=state[..., 6:8])
    history = torch.cat([xy / P, heading.cos()[..., None], heading.sin()[..., None], vel / V,
                         state[..., 5:6] / V, acc / A, state[..., 8:9]], -1)

    agents, amask = ctx["observation.agents"].float(), ctx["observation.agents_mask"].float()
    axy, ah, av = to_frame(agents[..., 0:2], agents[..., 2], frame, velocities=agents[..., 3:5], mask=amask)
    m = amask[..., None]
    agent_feats = torch.cat([axy / P, ah.cos()[..., None] * m, ah.sin()[..., None] * m, av / V,
                             agents[..., 5:7] / W * m, m], -1)

    lanes, lmask = ctx["observation.lanes"].float(), ctx["observation.lanes_mask"].float()
    lxy, _, _ = to_frame(lanes, None, frame, mask=lmask)
    goal_dist = ctx["observation.lanes_goal_dist"].float()
    reachable = (goal_dist >= 0).float() * lmask
    lane_points = torch.stack([lxy[..., 0] / P, lxy[..., 1] / P, ctx["observation.lanes_width"] / W * lmask,
                               goal_dist.clamp(min=0) / config.goal_dist_scale * reachable, reachable, lmask], -1)
    meta = ctx["observation.lanes_meta"].float()
    lane_meta = torch.cat([meta[..., 0:1], (meta[..., 1:4] >= 0).float(), meta[..., 4:5] / V], -1)
    lane_feats = torch.cat([lane_points.flatten(-2), lane_meta], -1)

    route, rmask = ctx["observation.route"].float(), ctx["observation.route_mask"].float()
    rxy, _, _ = to_frame(route, None, frame, mask=rmask)
    route_feats = torch.cat([rxy / P, rmask[..., None]], -1).flatten(-2)

    gxy, _, _ = to_frame(ctx["observation.goal"].float(), None, frame)
    goal_feats = torch.cat([gxy / P, gxy.norm(dim=-1, keepdim=True) / P], -1)

    command = ctx["observation.command"].reshape(B).long().clamp(0, N_COMMANDS - 1)
    return {
        "history": history.flatten(1),
        "agents": agent_feats.flatten(-2), "agents_valid": amask.amax(-1) > 0,
        "lanes": lane_feats, "lanes_valid": lmask.amax(-1) > 0,
        "route": route_feats, "goal": goal_feats, "command": command,
    }


def mlp(*dims: int, dropout: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers += [nn.ReLU(), nn.Dropout(dropout)] if dropout else [nn.ReLU()]
    return nn.Sequential(*layers)


def masked_max(x: Tensor, valid: Tensor) -> Tensor:
    """Max over the element axis (1) of the valid elements; zeros where none is valid."""
    pooled = x.masked_fill(~valid[..., None], float("-inf")).amax(1)
    return torch.where(valid.any(1, keepdim=True), pooled, torch.zeros_like(pooled))


class BCNet(nn.Module):
    """Element encoders, masked max-pooling per element type, and an MLP action head."""

    def __init__(self, config: BCConfig) -> None:
        super().__init__()
        H = config.hidden_dim
        n_agents, history, _ = LAYOUTS["observation.agents"]
        n_lanes, points, _ = LAYOUTS["observation.lanes"]
        route_points = LAYOUTS["observation.route"][0]
        self.chunk_size = config.chunk_size
        self.history = mlp(config.n_obs_steps * HISTORY_FEATURES, H, H)
        self.agents = mlp(history * AGENT_FEATURES, H, H)
        self.lanes = mlp(points * LANE_POINT_FEATURES + LANE_META_FEATURES, H, H)
        self.route = mlp(route_points * ROUTE_FEATURES, H, H)
        self.command = nn.Embedding(N_COMMANDS, config.command_dim)
        self.head = mlp(4 * H + GOAL_FEATURES + config.command_dim, config.head_dim, config.head_dim,
                        config.chunk_size * 2, dropout=config.dropout)

    def forward(self, x: dict[str, Tensor]) -> Tensor:
        z = torch.cat([
            self.history(x["history"]),
            masked_max(self.agents(x["agents"]), x["agents_valid"]),
            masked_max(self.lanes(x["lanes"]), x["lanes_valid"]),
            self.route(x["route"]),
            x["goal"],
            self.command(x["command"]),
        ], -1)
        return self.head(z).reshape(-1, self.chunk_size, 2)


class BCPolicy(PreTrainedPolicy):
    """Behaviour cloning. `forward` returns the loss on normalised actions; `select_action` follows LeRobot's
    closed-loop convention: it gets the current observation only (preprocessed, batch of B), keeps its own
    observation history (cleared by `reset`), and returns the normalised action (B, 2), which the
    postprocessor turns into physical (acceleration m/s^2, steering rad)."""

    config_class = BCConfig
    name = "bc"

    def __init__(self, config: BCConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = BCNet(config)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._states: deque[Tensor] = deque(maxlen=self.config.n_obs_steps)
        self._actions: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def predict(self, batch: dict[str, Tensor]) -> Tensor:
        """Normalised action chunk (B, chunk_size, 2) from a (preprocessed) world-frame batch."""
        return self.model(ego_inputs(batch, self.config))

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        pred = self.predict(batch)
        target = batch["action"].reshape(pred.shape[0], -1, 2)[:, : self.config.chunk_size]
        pad = batch.get("action_is_pad")
        valid = torch.ones(target.shape[:2], device=target.device) if pad is None else (~pad.bool()).float()
        err = F.l1_loss(pred, target, reduction="none") if self.config.loss == "l1" else \
            F.mse_loss(pred, target, reduction="none")
        per_sample = (err.mean(-1) * valid).sum(1) / valid.sum(1).clamp(min=1)
        if reduction == "none":
            return per_sample, {}
        loss = per_sample.mean()
        return loss, {f"{self.config.loss}_loss": loss.item()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The chunk from the current observation plus the kept history (updates the history)."""
        state = batch[STATE_KEY]
        state = state.reshape(state.shape[0], -1, state.shape[-1])[:, -1]
        if not self._states:
            self._states.extend([state] * self.config.n_obs_steps)  # episode start: LeRobot's clamp
        else:
            self._states.append(state)
        return self.predict({**batch, STATE_KEY: torch.stack(list(self._states), 1)})

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        if not self._actions:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._actions.extend(chunk.transpose(0, 1))
        else:
            state = batch[STATE_KEY]
            self._states.append(state.reshape(state.shape[0], -1, state.shape[-1])[:, -1])
        return self._actions.popleft()
