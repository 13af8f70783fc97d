"""`CCILPolicy`: context-conditioned imitation learning (../shared/specs/ccil.md), on ilkit's driving features.

Per history token h (frames t - stride (H-1-h), ..., t), from world-frame dataset features:

    frame_h   origin o_h = p_ego(t_h) + eps_h, eps_h ~ N(0, sigma^2 I) (training only, independent per token),
              x-axis from o_h to the goal (`goal_frame`; the "ego" ablation: ego heading + U(-yaw_noise, yaw_noise))
    inputs    polyline vectors, agents (agent_history steps) and the goal, in frame_h (`frame_inputs`); no ego
    encoders  polylines: Linear+LN+ReLU, map_layers Transformer layers over the vectors, max-pool
              agents, goal (and the ablation's ego token): Linear+LN+ReLU+Linear
    global    global_layers Transformer over [goal, agents, polylines] with padding masks; the goal token's
              output is the frame embedding z_h
    temporal  z_h + time embedding, temporal_layers causal Transformer (padded tokens masked), and
              Linear(d, horizon*3) on every token: token h's future poses (x, y, yaw) in frame_h

Loss (`ccil_loss`, spec section 4): L1 over (x, y, yaw) of the current token's prediction, plus aux_weight
times the L1 of every past token's prediction of its own future (`future_targets`), each averaged over
valid targets; the L2 regulariser beta is AdamW's weight decay (`CCILConfig.optimizer_weight_decay`).

Closed loop (`select_action`): the current token's frame has its origin at the true ego position; frame
embeddings of past frames are cached (they do not change), the last token's poses are smoothed by
`lqr_smooth` from the true ego state (`lqr_initial_state`) and returned as world-frame waypoints
(1, horizon, 3) for `ilkit eval`'s tracker.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import Tensor, nn

from ilkit.datasets.schema import LAYOUTS
from ilkit.policies.ccil.configuration_ccil import CONTEXT_KEYS, STATE_KEY, CCILConfig
from ilkit.policies.ccil.lqr import LQRWeights, lqr_smooth
from ilkit.policies.features.frames import Frame, from_frame, goal_frame, perturbed_origin, to_frame, wrap_angle

LANE_VECTOR_FEATURES = 13
AGENT_STEP_FEATURES = 9
GOAL_FEATURES = 2
EGO_FEATURES = 6
_FLAT_SIZE = {"observation.goal": 2}


def _numel(key: str) -> int:
    return int(np.prod(LAYOUTS[key])) if key in LAYOUTS else _FLAT_SIZE[key]


# ---- frames and inputs ------------------------------------------------------------------------------
def token_context(batch: dict[str, Tensor], config: CCILConfig) -> dict[str, Tensor]:
    """The context features at the token frames, (B, H, *layout) each.

    Accepts ilkit's loader (context windowed at the token frames only) and LeRobot's `delta_timestamps`
    batches (every observation.* key windowed over the whole state window)."""
    H = config.n_history_tokens
    positions = config.token_positions
    out = {}
    for key in CONTEXT_KEYS:
        x = batch[key]
        x = x.reshape(x.shape[0], -1, _numel(key))
        if x.shape[1] != H:
            x = x[:, positions]
        out[key] = x.reshape(*x.shape[:2], *LAYOUTS[key]) if key in LAYOUTS else x
    return out


def token_frames(state: Tensor, goal: Tensor, config: CCILConfig, training: bool) -> Frame:
    """The frames of the tokens from the ego states (..., 11) and goals (..., 2) at the token frames (spec 2.1).

    Training: origin = ego position + N(0, sigma^2 I), independently per token; "goal" frame x-axis at the
    goal, "ego" frame x-axis along the ego heading + U(-yaw_noise, yaw_noise). Inference: no noise."""
    xy = state[..., 0:2].double()
    origin = perturbed_origin(xy, config.sigma, None) if training and config.sigma > 0 else xy
    if config.frame == "goal":
        return goal_frame(origin, goal.double())
    heading = state[..., 2].double()
    if training and config.yaw_noise > 0:
        heading = heading + (torch.rand_like(heading) * 2 - 1) * config.yaw_noise
    return Frame(origin, heading)


def frame_inputs(ctx: dict[str, Tensor], frame: Frame, config: CCILConfig,
                 ego_state: Tensor | None = None) -> dict[str, Tensor]:
    """Network inputs of frames (N,) from their context (N, *layout): everything in the frame, scaled.

    lanes (N, 32, 19, 13): per polyline vector: start xy, end xy, width, route distance to the goal,
        goal reachable, on-route, has left / right / next neighbour, speed limit, order along the polyline
    lanes_valid (N, 32, 19); agents (N, 32, agent_history * 9): per step xy, cos/sin yaw, velocity,
        length, width, valid; agents_valid (N, 32); goal (N, 2); ego (N, 6) if `ego_state` is given.
    """
    P, V, W, G = config.position_scale, config.speed_scale, config.width_scale, config.goal_dist_scale
    lanes, lmask = ctx["observation.lanes"].float(), ctx["observation.lanes_mask"].float()
    lxy, _, _ = to_frame(lanes, None, frame, mask=lmask)
    start, end = lxy[..., :-1, :], lxy[..., 1:, :]
    vmask = lmask[..., :-1] * lmask[..., 1:]
    goal_dist = ctx["observation.lanes_goal_dist"].float()[..., :-1]
    reachable = (goal_dist >= 0).float() * vmask
    meta = ctx["observation.lanes_meta"].float()
    n_vec = vmask.shape[-1]
    order = torch.arange(n_vec, dtype=lanes.dtype, device=lanes.device) / n_vec
    lane_meta = torch.cat([meta[..., 0:1], (meta[..., 1:4] >= 0).float(), meta[..., 4:5] / V], -1)
    lane_feats = torch.cat([
        start / P, end / P,
        (ctx["observation.lanes_width"].float()[..., :-1] / W)[..., None],
        (goal_dist.clamp(min=0) / G * reachable)[..., None], reachable[..., None],
        lane_meta[..., None, :].expand(*vmask.shape, lane_meta.shape[-1]),
        order.expand_as(vmask)[..., None],
    ], -1) * vmask[..., None]

    agents = ctx["observation.agents"].float()[..., : config.agent_history, :]
    amask = ctx["observation.agents_mask"].float()[..., : config.agent_history]
    axy, ah, av = to_frame(agents[..., 0:2], agents[..., 2], frame, velocities=agents[..., 3:5], mask=amask)
    m = amask[..., None]
    agent_feats = torch.cat([axy / P, ah.cos()[..., None] * m, ah.sin()[..., None] * m, av / V,
                             agents[..., 5:7] / W * m, m], -1).flatten(-2)

    gxy, _, _ = to_frame(ctx["observation.goal"].float(), None, frame)
    out = {"lanes": lane_feats, "lanes_valid": vmask > 0, "agents": agent_feats,
           "agents_valid": amask[..., 0] > 0, "goal": gxy / P}
    if ego_state is not None:
        exy, eh, ev = to_frame(ego_state[..., 0:2].float(), ego_state[..., 2].float(), frame,
                               velocities=ego_state[..., 3:5].float())
        out["ego"] = torch.cat([exy / P, eh.cos()[..., None], eh.sin()[..., None], ev / V], -1)
    return out


def future_targets(state: Tensor, state_pad: Tensor, frames: Frame, config: CCILConfig) -> tuple[Tensor, Tensor]:
    """Every token's ground-truth future: poses (B, H, horizon, 3) in the token's own frame, and validity
    (B, H, horizon): the token is not padding and the future frame lies inside the episode.

    `state` (B, S, 11) and `state_pad` (B, S) cover `config.observation_delta_indices`."""
    T = config.horizon
    positions = torch.tensor(config.token_positions, device=state.device)
    idx = positions[:, None] + torch.arange(1, T + 1, device=state.device)[None]  # (H, T)
    fut = state[:, idx]  # (B, H, T, 11)
    xy, yaw, _ = to_frame(fut[..., 0:2].double(), fut[..., 2].double(), frames)
    valid = ~state_pad[:, idx] & ~state_pad[:, positions][..., None]
    return torch.cat([xy, yaw[..., None]], -1).float(), valid


# ---- loss -------------------------------------------------------------------------------------------
def pose_l1(pred: Tensor, target: Tensor) -> Tensor:
    """L1 error per pose (..., 3) -> (...,): mean of |dx|, |dy| and the wrapped |dyaw|."""
    err = (pred - target).abs()
    yaw = wrap_angle(pred[..., 2] - target[..., 2]).abs()
    return (err[..., 0] + err[..., 1] + yaw) / 3


def ccil_loss(pred: Tensor, target: Tensor, valid: Tensor, aux_weight: float) -> tuple[Tensor, Tensor, Tensor]:
    """(L, main, aux), spec section 4: L = main + alpha * aux, the L1 pose errors of the current (last) token
    and of all past tokens, each averaged over valid targets. `pred` may hold the last token only (H = 1)."""
    err = pose_l1(pred, target[:, -pred.shape[1]:])
    valid = valid[:, -pred.shape[1]:].float()
    main = (err[:, -1] * valid[:, -1]).sum() / valid[:, -1].sum().clamp(min=1)
    if pred.shape[1] > 1:
        aux = (err[:, :-1] * valid[:, :-1]).sum() / valid[:, :-1].sum().clamp(min=1)
    else:
        aux = torch.zeros((), device=pred.device)
    return main + aux_weight * aux, main, aux


# ---- network ----------------------------------------------------------------------------------------
def _encoder(config: CCILConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(config.d_model, config.n_heads, config.dim_feedforward, config.dropout,
                                       batch_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


def _embed(n_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, d), nn.LayerNorm(d), nn.ReLU())


def masked_max(x: Tensor, valid: Tensor) -> Tensor:
    """Max over axis -2 of the valid entries; zeros where none is valid."""
    pooled = x.masked_fill(~valid[..., None], float("-inf")).amax(-2)
    return torch.where(valid.any(-1, keepdim=True), pooled, torch.zeros_like(pooled))


class PolylineEncoder(nn.Module):
    """`map_encoder="vectors"` [C]: Linear+LN+ReLU per vector, `map_layers` Transformer layers over the vectors
    of each polyline, masked max-pool. `"flat"` (ilkit's CPU option): one MLP over the polyline's concatenated
    vector features (zeros where invalid), about 20x cheaper."""

    def __init__(self, config: CCILConfig, n_in: int, n_vectors: int) -> None:
        super().__init__()
        self.flat = config.map_encoder == "flat"
        if self.flat:
            self.embed = _mlp_encoder(n_in * n_vectors, config.d_model)
            self.encoder = None
        else:
            self.embed = _embed(n_in, config.d_model)
            self.encoder = _encoder(config, config.map_layers) if config.map_layers else None

    def forward(self, x: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """(N, E, V, F), (N, E, V) -> element tokens (N, E, d) and element validity (N, E)."""
        present = valid.any(-1)
        if self.flat:
            return self.embed(x.flatten(-2)), present
        out = x.new_zeros(*present.shape, self.embed[0].out_features)
        if present.any():
            h = self.embed(x[present])
            v = valid[present]
            if self.encoder is not None:
                h = self.encoder(h, src_key_padding_mask=~v)
            out[present] = masked_max(h, v)
        return out, present


def _mlp_encoder(n_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, d), nn.LayerNorm(d), nn.ReLU(), nn.Linear(d, d))


class CCILNet(nn.Module):
    """Frame encoder (element encoders + global Transformer) and temporal model (spec section 3)."""

    def __init__(self, config: CCILConfig) -> None:
        super().__init__()
        d, H, T = config.d_model, config.n_history_tokens, config.horizon
        self.config = config
        self.lanes = PolylineEncoder(config, LANE_VECTOR_FEATURES, LAYOUTS["observation.lanes"][1] - 1)
        self.agents = _mlp_encoder(AGENT_STEP_FEATURES * config.agent_history, d)
        self.goal = _mlp_encoder(GOAL_FEATURES, d)
        self.ego = _mlp_encoder(EGO_FEATURES, d) if config.ego_input else None
        self.global_encoder = _encoder(config, config.global_layers)
        if config.temporal == "causal_transformer":
            self.time_embedding = nn.Embedding(H, d)
            self.temporal = _encoder(config, config.temporal_layers)
            self.head = nn.Linear(d, T * 3)
        else:
            self.temporal_mlp = nn.Sequential(nn.Linear(H * d, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU(),
                                              nn.Linear(d, T * 3))

    def encode_frames(self, x: dict[str, Tensor], ego_keep: Tensor | None = None) -> Tensor:
        """Frame embeddings (N, d) from `frame_inputs` of N frames; `ego_keep` (N,) drops ego tokens (dropout).

        Element slots after the last valid one in the batch are cut before encoding: they are masked, so
        the result is unchanged, and the global Transformer gets shorter sequences."""
        x = dict(x)
        for key in ("lanes", "agents"):
            used = x[f"{key}_valid"].reshape(*x[f"{key}_valid"].shape[:2], -1).any(-1).any(0)
            n = int(used.nonzero().max()) + 1 if used.any() else 1
            x[key], x[f"{key}_valid"] = x[key][:, :n], x[f"{key}_valid"][:, :n]
        lanes, lanes_valid = self.lanes(x["lanes"], x["lanes_valid"])
        agents = self.agents(x["agents"])
        goal = self.goal(x["goal"])[:, None]
        tokens = [goal, agents, lanes]
        valid = [torch.ones(goal.shape[:2], dtype=torch.bool, device=goal.device), x["agents_valid"], lanes_valid]
        if self.ego is not None:
            tokens.append(self.ego(x["ego"])[:, None])
            keep = torch.ones(goal.shape[:1], dtype=torch.bool, device=goal.device) if ego_keep is None else ego_keep
            valid.append(keep[:, None])
        h = self.global_encoder(torch.cat(tokens, 1), src_key_padding_mask=~torch.cat(valid, 1))
        return h[:, 0]

    def predict(self, z: Tensor, pad: Tensor) -> Tensor:
        """Future poses (B, H', horizon, 3) from frame embeddings z (B, H, d) with padding (B, H): H' = H for
        the causal Transformer (every token), 1 for the MLP ablation (the current token only)."""
        B, H, _ = z.shape
        T, P = self.config.horizon, self.config.position_scale
        if self.config.temporal == "causal_transformer":
            h = z + self.time_embedding.weight[None, -H:]
            i = torch.arange(H, device=z.device)
            allowed = (i[None, :, None] >= i[None, None, :]) & (~pad[:, None, :] | (i[:, None] == i[None, :])[None])
            mask = (~allowed).repeat_interleave(self.config.n_heads, 0)
            out = self.head(self.temporal(h, mask=mask)).reshape(B, H, T, 3)
        else:
            flat = torch.where(pad[..., None], torch.zeros_like(z), z).reshape(B, -1)
            out = self.temporal_mlp(flat).reshape(B, 1, T, 3)
        return torch.cat([out[..., :2] * P, out[..., 2:]], -1)


# ---- closed loop helpers ----------------------------------------------------------------------------
def lqr_initial_state(states: np.ndarray, frame: Frame, dt: float) -> np.ndarray:
    """The LQR's x0 (9,) in `frame`: pose, velocity and acceleration of the ego centre (and of its heading) by
    finite differences over the last 3 frames `states` (k, 11) of observation.state, oldest first (spec
    section 5): v = (3 p_t - 4 p_t-1 + p_t-2) / (2 dt), a = (p_t - 2 p_t-1 + p_t-2) / dt^2.

    Differences of positions, not the simulator's velocity: highway-env's bicycle moves its centre along
    heading + slip angle while its `velocity` points along the heading, ~1 m/s sideways in the roundabout.
    With fewer than 3 frames (episode start) the velocity is the simulator's and the acceleration 0."""
    states = np.asarray(states, dtype=np.float64)
    xy, yaw, vel = to_frame(states[:, 0:2], states[:, 2], frame, velocities=states[:, 3:5])
    pose = np.concatenate([xy, np.unwrap(yaw)[:, None]], -1)
    if len(pose) >= 3:
        p2, p1, p0 = pose[-3], pose[-2], pose[-1]
        v = (3 * p0 - 4 * p1 + p2) / (2 * dt)
        a = (p0 - 2 * p1 + p2) / dt**2
    else:
        p0 = pose[-1]
        v = np.array([*vel[-1], states[-1, 8]])
        a = np.zeros(3)
    return np.concatenate([p0, v, a])


def unwrap_from(yaw0: float, yaws: np.ndarray) -> np.ndarray:
    """Headings continuous along the horizon and starting next to `yaw0`."""
    first = yaw0 + wrap_angle(yaws[0] - yaw0)
    return np.unwrap(np.concatenate([[first], yaws[1:]]))


class CCILPolicy(PreTrainedPolicy):
    """CCIL. `forward` returns the training loss; `select_action` gets the current observation only (LeRobot's
    closed-loop convention), keeps its own frame-embedding history (cleared by `reset`) and returns the
    world-frame waypoints (1, horizon, 3) that `ilkit eval` tracks."""

    config_class = CCILConfig
    name = "ccil"

    def __init__(self, config: CCILConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.model = CCILNet(config)
        self.lqr_weights = LQRWeights(config.lqr_w_psi, config.lqr_w_omega, config.lqr_w_acc, config.lqr_w_alpha,
                                      config.lqr_w_jerk, config.lqr_w_jerk_psi)
        self.dt = 0.1 if dataset_meta is None else 1.0 / dataset_meta.fps
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        span = self.config.token_offsets[-1] - self.config.token_offsets[0] + 1
        self._embeddings: deque[Tensor] = deque(maxlen=span)
        self._states: deque[np.ndarray] = deque(maxlen=3)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        cfg = self.config
        state = batch[STATE_KEY].float()
        state = state.reshape(state.shape[0], -1, state.shape[-1])
        B = state.shape[0]
        pad = batch.get(f"{STATE_KEY}_is_pad")
        pad = torch.zeros(state.shape[:2], dtype=torch.bool, device=state.device) if pad is None else pad.bool()
        positions = cfg.token_positions
        ctx = token_context(batch, cfg)
        token_state = state[:, positions]
        frames = token_frames(token_state, ctx["observation.goal"], cfg, training=self.training)
        inputs = frame_inputs({k: v.flatten(0, 1) for k, v in ctx.items()},
                              Frame(frames.origin.flatten(0, 1), frames.heading.flatten(0, 1)), cfg,
                              ego_state=token_state.flatten(0, 1) if cfg.ego_input else None)
        ego_keep = None
        if cfg.ego_input and self.training and cfg.ego_dropout > 0:
            ego_keep = (torch.rand(B, device=state.device) >= cfg.ego_dropout).repeat_interleave(len(positions))
        z = self.model.encode_frames(inputs, ego_keep).reshape(B, len(positions), -1)
        token_pad = pad[:, positions]
        pred = self.model.predict(z, token_pad)
        target, valid = future_targets(state, pad, frames, cfg)
        loss, main, aux = ccil_loss(pred, target, valid, cfg.aux_weight)
        if reduction == "none":
            err = pose_l1(pred, target[:, -pred.shape[1]:])[:, -1]
            v = valid[:, -1].float()
            return (err * v).sum(1) / v.sum(1).clamp(min=1), {}
        return loss, {"main_l1": main.item(), "aux_l1": aux.item()}

    # ---- closed loop ------------------------------------------------------------------------------------
    @torch.no_grad()
    def predict_poses(self, batch: dict[str, Tensor]) -> tuple[Tensor, Frame]:
        """The current token's predicted poses (1, horizon, 3) in its frame, and that frame (origin = the true
        ego position); appends the current frame's embedding to the history."""
        cfg = self.config
        state = batch[STATE_KEY].float().reshape(1, -1)
        ctx = {}
        for key in CONTEXT_KEYS:
            x = batch[key].reshape(1, -1)[:, -_numel(key):]
            ctx[key] = x.reshape(1, *LAYOUTS[key]) if key in LAYOUTS else x
        frame = token_frames(state, ctx["observation.goal"], cfg, training=False)
        inputs = frame_inputs(ctx, frame, cfg, ego_state=state if cfg.ego_input else None)
        self._embeddings.append(self.model.encode_frames(inputs))
        history = list(self._embeddings)
        z, pad = [], []
        for offset in cfg.token_offsets:  # offsets <= 0 from the current frame (the deque's last entry)
            i = len(history) - 1 + offset
            z.append(history[i] if i >= 0 else torch.zeros_like(history[-1]))
            pad.append(i < 0)
        pad_t = torch.tensor([pad], device=state.device)
        pred = self.model.predict(torch.stack(z, 1), pad_t)[:, -1]
        return pred, frame

    @torch.no_grad()
    def finish_chunk(self, pred: Tensor, frame: Frame, batch: dict[str, Tensor]) -> Tensor:
        """World-frame waypoints (1, horizon, 3) from `predict_poses`' output: LQR-smoothed from the true ego
        state unless `use_lqr` is off."""
        poses = pred[0].double().cpu().numpy()
        self._states.append(batch[STATE_KEY].reshape(-1)[-11:].double().cpu().numpy())
        frame = Frame(frame.origin.reshape(2).double().cpu().numpy(), frame.heading.reshape(()).double().cpu().numpy())
        if self.config.use_lqr:
            x0 = lqr_initial_state(np.stack(self._states), frame, self.dt)
            targets = poses.copy()
            targets[:, 2] = unwrap_from(x0[2], poses[:, 2])
            poses = lqr_smooth(targets, x0, self.dt, self.lqr_weights)[:, :3]
        xy, yaw, _ = from_frame(poses[:, :2], poses[:, 2], frame)
        xy, yaw = torch.from_numpy(xy), torch.from_numpy(yaw)
        return torch.cat([xy, yaw[:, None]], -1).float()[None].to(batch[STATE_KEY].device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """World-frame waypoints (1, horizon, 3) for the current observation (updates the history)."""
        pred, frame = self.predict_poses(batch)
        return self.finish_chunk(pred, frame, batch)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        return self.predict_action_chunk(batch)
