"""CCIL's toy experiment (paper Fig. 6): BC, BC-perturb and CCIL driving on a circular road.

Spec: /work/shared/specs/ccil.md section 8 ("Toy experiment (circular road)"); results and deviations:
docs/RESULTS.md, section "CCIL toy experiment (circular road)". Command: `ilkit bench ccil-toy --output DIR`.

World and expert
    The road is a circle centred at the world origin. The expert drives it **counter-clockwise** at 1 m per
    step of arc length: at polar angle theta its pose is (R cos theta, R sin theta, theta + pi/2), and one
    step later theta grows by 1/R. Training circles have R ~ U(10, 100) m and a random start angle
    theta ~ U(-pi, pi); the test circle has R = 50 m. A pose is (x, y, yaw) in metres and radians.

History
    Every method sees H = 10 history frames t-9..t, oldest first, the current frame t included.

Policies (all three)
    An MLP with **two hidden layers of 128 units**, Linear-ReLU-Linear-ReLU-Linear ("a two-layer MLP with a
    hidden size of 128" read as two hidden layers), PyTorch's default Linear initialisation, Adam lr 1e-4,
    batch 8, L1 loss (mean over the batch and the outputs), 10,000 steps. All initialisations of a method
    train together as one batched ensemble (weights (n_inits, in, out), `torch.baddbmm`), each member with
    its own independent draws of training samples; Adam is element-wise, so members do not interact.

BC (`bc_inputs`, `sample_bc_batch`)
    Input (32): the 10 history poses in the current ego frame (origin = current position, x-axis = current
    heading; the current pose itself is (0, 0, 0)), then the nearest point of the road circle in that frame.
    Output (3): the next pose (dx, dy, dyaw) in the current ego frame. Rollout: the pose is composed with
    the prediction and appended to the history.

BC-perturb (`perturbed_recovery`, `sample_bc_batch(perturb=True)`)
    Same input. With probability 0.5 a sample's trajectory is perturbed: in road (Frenet) coordinates
    (arc length s, outward lateral offset d) the current pose gets d(0) = d0 ~ N(0, 1 m) and slope
    d'(0) = m0 ~ N(0, 0.1) (a heading error of about -m0 rad). The past blends in from the expert path
    over 10 m and the future rejoins it over 10 m, both with cubic Hermite curves, so the trajectory is
    smooth and the labels are a recovery. Output (30): the next 10 poses in the (perturbed) current ego
    frame; the rollout executes only the first of them.

CCIL (`ccil_frames`, `ccil_inputs`, `sample_ccil_batch`)
    No ego state at all. Frame k of the history has its origin at that step's ego position plus Gaussian
    noise (std 1 m per axis, independent per frame; training only) and its x-axis pointing at the circle's
    centre, the toy's "goal". Input (20): for each of the 10 frames, the nearest circle point in that
    frame. Since that point lies on the ray from the origin to the centre, it is (|o| - R, 0): the input
    is a signed radial offset per frame, its y coordinate is identically 0. Output (3): the next expert
    pose in the current (perturbed) frame. Rollout: the frame is built noise-free, with its origin at the
    true ego position, so the predicted pose *is* the next pose: new position = origin + rotation(frame
    angle) @ (x, y), new yaw = frame angle + predicted yaw. The yaw is recorded but never fed back; the
    ego state used to execute is the true position alone.

Test (`unroll`, `road_metrics`)
    Per trained network, one closed-loop rollout of 100 steps from a random angle on the R = 50 m circle,
    starting with the expert's 10-frame history (on the circle, heading tangent). All methods share the
    same start angles. The road is the band |r - 50| <= 2 m (a 4 m wide road); a rollout is off-road if
    any of its poses leaves the band (or becomes non-finite). The final radial error is |r - 50| at the
    last step.
"""

from __future__ import annotations

import json
import math
import numbers
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ilkit.policies.features import frames
from ilkit.policies.features.frames import wrap_angle

METHODS = ("bc", "bc_perturb", "ccil")
LABELS = {"bc": "BC", "bc_perturb": "BC-perturb", "ccil": "CCIL"}
# A closed-loop policy: a batch of flat inputs (n, in) -> flat outputs (n, out), float32.
Policy = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class ToyConfig:
    """Fixed settings of the toy experiment (the ones the paper or the spec state, or our choices)."""

    direction: str = "counter-clockwise"
    speed: float = 1.0  # m of arc length per step
    train_radius: tuple[float, float] = (10.0, 100.0)  # m, uniform
    test_radius: float = 50.0  # m
    road_half_width: float = 2.0  # m: road = |r - test_radius| <= half width (4 m wide)
    history: int = 10  # frames t-9..t, current included
    horizon: int = 10  # BC-perturb predicts this many future steps
    hidden: int = 128
    hidden_layers: int = 2
    lr: float = 1e-4
    batch: int = 8
    ccil_noise_std: float = 1.0  # m, per axis, per history frame, training only
    perturb_prob: float = 0.5
    perturb_lateral_std: float = 1.0  # m
    perturb_slope_std: float = 0.1  # d'(0), ~ heading error in rad
    perturb_ramp_in: float = 10.0  # m of arc over which the past blends into the perturbation
    perturb_recovery: float = 10.0  # m of arc over which the future rejoins the expert path
    chunk_steps: int = 10  # training steps whose samples are drawn at once (small: stays in cache)


# ---- geometry: the shared frame layer on float64 tensors; points (..., 2), poses (..., 3) = x, y, yaw
def to_frame(points: torch.Tensor, origin: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """World points (..., 2) in the frame with origin `origin` (..., 2) and x-axis at `angle` (...)."""
    return frames.to_frame(points, None, frames.Frame(origin, angle))[0]


def from_frame(points: torch.Tensor, origin: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Inverse of `to_frame`: frame points (..., 2) back to the world."""
    return frames.from_frame(points, None, frames.Frame(origin, angle))[0]


def frame_relative(poses: torch.Tensor, origin: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Poses (..., K, 3) in the frame (origin (..., 2), angle (...)), yaw relative to the frame's x-axis."""
    xy = to_frame(poses[..., :2], origin[..., None, :], angle[..., None])
    yaw = wrap_angle(poses[..., 2] - angle[..., None])
    return torch.cat([xy, yaw[..., None]], dim=-1)


def relative_poses(poses: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Poses (..., K, 3) in the ego frame of `ref` (..., 3): origin at its position, x-axis along its yaw."""
    return frame_relative(poses, ref[..., :2], ref[..., 2])


def compose(pose: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Apply an ego-frame displacement `delta` (..., 3) to `pose` (..., 3): the pose one step later."""
    xy = from_frame(delta[..., :2], pose[..., :2], pose[..., 2])
    return torch.cat([xy, wrap_angle(pose[..., 2] + delta[..., 2])[..., None]], dim=-1)


def frenet_poses(radius: torch.Tensor, theta0: torch.Tensor, s: torch.Tensor, d: torch.Tensor,
                 dd: torch.Tensor) -> torch.Tensor:
    """Poses of a path given in road coordinates on a counter-clockwise circle.

    `radius`, `theta0` (...): the circle and the polar angle of arc length 0. `s` (K,) or (..., K): arc
    length along the centre line (m, positive = driving direction); `d`, `dd` (..., K): outward lateral
    offset and its derivative d'(s). The point is (R + d)(cos theta, sin theta) with theta = theta0 + s / R,
    and the heading is the direction of dP/ds = d' u_r + (R + d) / R u_theta."""
    radius, theta0 = radius[..., None], theta0[..., None]
    theta = theta0 + s / radius
    r = radius + d
    yaw = theta + torch.atan2(r / radius, dd)
    return torch.stack([r * torch.cos(theta), r * torch.sin(theta), wrap_angle(yaw)], dim=-1)


def expert_poses(radius: torch.Tensor, theta0: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """The expert's poses at arc lengths `s` (1 step = `speed` m) on the circle: on the centre line, tangent."""
    s = s.expand(*radius.shape, s.shape[-1])
    zero = torch.zeros_like(s)
    return frenet_poses(radius, theta0, s, zero, zero)


def history_arc(cfg: ToyConfig) -> torch.Tensor:
    """Arc lengths of the history frames t-9..t relative to the current frame (oldest first)."""
    return torch.arange(-(cfg.history - 1), 1, dtype=torch.float64) * cfg.speed


def future_arc(cfg: ToyConfig, n: int) -> torch.Tensor:
    """Arc lengths of the next `n` steps t+1..t+n."""
    return torch.arange(1, n + 1, dtype=torch.float64) * cfg.speed


# ---- BC and BC-perturb -----------------------------------------------------------------------------------
def recovery_profile(s: torch.Tensor, d0: torch.Tensor, m0: torch.Tensor, ramp_in: float,
                     recovery: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Lateral offset d(s) and slope d'(s) of a perturbed trajectory, (..., K) for arc lengths `s` (K,).

    Cubic Hermite pieces: for s <= 0 from (d, d') = (0, 0) at s = -ramp_in to (d0, m0) at s = 0; for s >= 0
    from (d0, m0) at s = 0 back to (0, 0) at s = recovery, the expert path, where it stays."""
    d0, m0 = d0[..., None], m0[..., None]
    past = s <= 0
    u_p = ((s + ramp_in) / ramp_in).clamp(0, 1)  # past piece: 0 at s = -ramp_in, 1 at s = 0
    u_f = (s / recovery).clamp(0, 1)  # future piece: 0 at s = 0, 1 at s = recovery
    # past: d = d0 h01 + L m0 h11
    h01, h11 = -2 * u_p**3 + 3 * u_p**2, u_p**3 - u_p**2
    dh01, dh11 = -6 * u_p**2 + 6 * u_p, 3 * u_p**2 - 2 * u_p
    d_past = d0 * h01 + ramp_in * m0 * h11
    dd_past = (d0 * dh01 + ramp_in * m0 * dh11) / ramp_in
    # future: d = d0 h00 + L m0 h10
    h00, h10 = 2 * u_f**3 - 3 * u_f**2 + 1, u_f**3 - 2 * u_f**2 + u_f
    dh00, dh10 = 6 * u_f**2 - 6 * u_f, 3 * u_f**2 - 4 * u_f + 1
    d_fut = d0 * h00 + recovery * m0 * h10
    dd_fut = (d0 * dh00 + recovery * m0 * dh10) / recovery
    return torch.where(past, d_past, d_fut), torch.where(past, dd_past, dd_fut)


def perturbed_recovery(radius: torch.Tensor, theta0: torch.Tensor, d0: torch.Tensor, m0: torch.Tensor,
                       cfg: ToyConfig, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """BC-perturb's trajectory perturbation: (history (..., H, 3), recovery future (..., horizon, 3)).

    The current pose (arc length 0, polar angle `theta0`) is moved `d0` m outwards with lateral slope
    `m0`; the history blends smoothly into it and the future is a recovery that rejoins the expert path
    (`recovery_profile`). d0 = m0 = 0 gives the expert's own history and future."""
    s = torch.cat([history_arc(cfg), future_arc(cfg, horizon)])
    d, dd = recovery_profile(s, d0, m0, cfg.perturb_ramp_in, cfg.perturb_recovery)
    poses = frenet_poses(radius, theta0, s.expand_as(d), d, dd)
    return poses[..., : cfg.history, :], poses[..., cfg.history:, :]


def bc_inputs(history: torch.Tensor, radius: torch.Tensor | float) -> torch.Tensor:
    """BC's input (..., 3H + 2): the H history poses (oldest first, current last) in the current ego frame,
    then the nearest point of the road circle (radius `radius`, centred at the origin) in that frame."""
    cur = history[..., -1, :]
    rel = relative_poses(history, cur).flatten(-2)
    radius = torch.as_tensor(radius, dtype=history.dtype)
    nearest = cur[..., :2] / cur[..., :2].norm(dim=-1, keepdim=True) * radius[..., None]
    return torch.cat([rel, to_frame(nearest, cur[..., :2], cur[..., 2])], dim=-1)


def sample_bc_batch(gen: torch.Generator, shape: tuple[int, ...], cfg: ToyConfig,
                    perturb: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Training samples for BC (`perturb=False`: 1-step targets (..., 3)) or BC-perturb (`perturb=True`:
    perturbed with probability `perturb_prob`, `horizon`-step recovery targets (..., 3 horizon))."""
    lo, hi = cfg.train_radius
    radius = lo + (hi - lo) * torch.rand(shape, generator=gen, dtype=torch.float64)
    theta0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * math.pi
    horizon = cfg.horizon if perturb else 1
    if perturb:
        on = torch.rand(shape, generator=gen, dtype=torch.float64) < cfg.perturb_prob
        d0 = torch.randn(shape, generator=gen, dtype=torch.float64) * cfg.perturb_lateral_std * on
        m0 = torch.randn(shape, generator=gen, dtype=torch.float64) * cfg.perturb_slope_std * on
    else:
        d0 = m0 = torch.zeros(shape, dtype=torch.float64)
    hist, fut = perturbed_recovery(radius, theta0, d0, m0, cfg, horizon)
    targets = relative_poses(fut, hist[..., -1, :]).flatten(-2)
    return bc_inputs(hist, radius), targets


# ---- CCIL --------------------------------------------------------------------------------------------------
def ccil_frames(positions: torch.Tensor, noise_std: float,
                gen: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """CCIL's per-frame coordinate frames: origins (..., H, 2) and x-axis angles (..., H).

    origin = ego position + N(0, noise_std^2 I2), drawn independently per frame (noise_std = 0 at test
    time); the x-axis points from the origin at the goal, the circle's centre (0, 0)."""
    origins = positions
    if noise_std > 0:
        noise = torch.randn(positions.shape, generator=gen, dtype=positions.dtype)
        origins = positions + noise_std * noise
    angles = torch.atan2(-origins[..., 1], -origins[..., 0])
    return origins, angles


def ccil_inputs(origins: torch.Tensor, angles: torch.Tensor, radius: torch.Tensor | float) -> torch.Tensor:
    """CCIL's input (..., 2H): for each history frame the nearest point of the road circle in that frame.

    No ego state enters. With the x-axis pointing at the centre, the point is (|o| - R, 0)."""
    radius = torch.as_tensor(radius, dtype=origins.dtype)
    nearest = origins / origins.norm(dim=-1, keepdim=True) * radius[..., None, None]
    return to_frame(nearest, origins, angles).flatten(-2)


def sample_ccil_batch(gen: torch.Generator, shape: tuple[int, ...],
                      cfg: ToyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """CCIL training samples: inputs (..., 2H) from noisy frames, targets (..., 3) = the expert's next pose
    in the current (last, noisy) frame."""
    lo, hi = cfg.train_radius
    radius = lo + (hi - lo) * torch.rand(shape, generator=gen, dtype=torch.float64)
    theta0 = (2 * torch.rand(shape, generator=gen, dtype=torch.float64) - 1) * math.pi
    hist = expert_poses(radius, theta0, history_arc(cfg))
    nxt = expert_poses(radius, theta0, future_arc(cfg, 1))
    origins, angles = ccil_frames(hist[..., :2], cfg.ccil_noise_std, gen)
    targets = frame_relative(nxt, origins[..., -1, :], angles[..., -1]).flatten(-2)
    return ccil_inputs(origins, angles, radius), targets


# ---- batched ensemble MLP and training ---------------------------------------------------------------------
def io_dims(method: str, cfg: ToyConfig) -> tuple[int, int]:
    """(input, output) sizes of a method's network."""
    if method == "bc":
        return 3 * cfg.history + 2, 3
    if method == "bc_perturb":
        return 3 * cfg.history + 2, 3 * cfg.horizon
    if method == "ccil":
        return 2 * cfg.history, 3
    raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")


def sample_batch(method: str, gen: torch.Generator, shape: tuple[int, ...],
                 cfg: ToyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Training (inputs, targets) of `method`, float64, leading dims `shape`."""
    if method == "ccil":
        return sample_ccil_batch(gen, shape, cfg)
    return sample_bc_batch(gen, shape, cfg, perturb=method == "bc_perturb")


class EnsembleMLP:
    """`n` independent MLPs evaluated at once: weights (n, in, out), biases (n, 1, out), ReLU between layers.

    Each member is initialised like `torch.nn.Linear` (weights and biases ~ U(-1/sqrt(in), 1/sqrt(in)))."""

    def __init__(self, n: int, sizes: list[int], gen: torch.Generator) -> None:
        self.weights: list[torch.Tensor] = []
        self.biases: list[torch.Tensor] = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            w = (2 * torch.rand(n, fan_in, fan_out, generator=gen) - 1) * bound
            b = (2 * torch.rand(n, 1, fan_out, generator=gen) - 1) * bound
            self.weights.append(w.requires_grad_())
            self.biases.append(b.requires_grad_())

    def parameters(self) -> list[torch.Tensor]:
        """All weight and bias tensors (each holds every member)."""
        return self.weights + self.biases

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """x (n, batch, in) -> (n, batch, out); member i sees only x[i]."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def policy(self) -> Policy:
        """The ensemble as a closed-loop policy: (n, in) -> (n, out), member i driving rollout i."""

        def act(x: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return self(x.float()[:, None, :])[:, 0]

        return act


def _seed(seed: int, *keys: int) -> int:
    """A 63-bit seed derived from `seed` and integer keys (independent streams per method and purpose)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1, dtype=np.uint64)[0]) & ((1 << 63) - 1)


def train_ensemble(method: str, inits: int, steps: int, seed: int, cfg: ToyConfig,
                   progress: bool = True) -> tuple[EnsembleMLP, np.ndarray]:
    """Train `inits` random initialisations of `method` for `steps` Adam steps each, as one ensemble.

    Returns the ensemble and each member's mean training L1 loss over its last min(100, steps) steps."""
    from tqdm import tqdm

    m = METHODS.index(method)
    in_dim, out_dim = io_dims(method, cfg)
    sizes = [in_dim] + [cfg.hidden] * cfg.hidden_layers + [out_dim]
    net = EnsembleMLP(inits, sizes, torch.Generator().manual_seed(_seed(seed, m, 0)))
    data_gen = torch.Generator().manual_seed(_seed(seed, m, 1))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, fused=True)  # element-wise: members independent
    tail = min(100, steps)
    tail_loss = torch.zeros(inits)
    bar = tqdm(total=steps, desc=LABELS[method], disable=not progress, leave=True)
    done = 0
    while done < steps:
        k = min(cfg.chunk_steps, steps - done)
        x, y = sample_batch(method, data_gen, (inits, k, cfg.batch), cfg)
        # (inits, k, batch, dim) -> (k, inits, batch, dim): step j's batch of every member is x[j].
        x = x.float().transpose(0, 1).contiguous()
        y = y.float().transpose(0, 1).contiguous()
        for j in range(k):
            per_member = (net(x[j]) - y[j]).abs().mean(dim=(1, 2))  # (inits,) L1, each member's own loss
            opt.zero_grad(set_to_none=True)
            per_member.sum().backward()  # the sum keeps every member's gradient equal to its own loss's
            opt.step()
            if done + j >= steps - tail:
                tail_loss += per_member.detach()
        done += k
        bar.update(k)
        bar.set_postfix(l1=f"{per_member.detach().mean().item():.4f}")
    bar.close()
    return net, (tail_loss / tail).numpy()


# ---- closed-loop test --------------------------------------------------------------------------------------
def start_histories(theta: torch.Tensor, cfg: ToyConfig) -> torch.Tensor:
    """The expert's 10-frame histories (n, H, 3) ending at polar angles `theta` (n,) on the test circle."""
    radius = torch.full_like(theta, cfg.test_radius)
    return expert_poses(radius, theta, history_arc(cfg))


def unroll(method: str, policy: Policy, theta: torch.Tensor, cfg: ToyConfig, steps: int) -> np.ndarray:
    """Closed-loop rollouts on the test circle, one per policy member: poses (n, steps + 1, 3), start first.

    BC / BC-perturb: input `bc_inputs` of the pose history, the first predicted step (dx, dy, dyaw) is
    composed with the current pose. CCIL: noise-free frames at the true positions (`ccil_frames` with
    std 0), the prediction is the next pose in the current frame, so it is mapped straight to the world."""
    hist = start_histories(theta.to(torch.float64), cfg)
    out_poses = [hist[:, -1]]
    with torch.no_grad():
        for _ in range(steps):
            if method == "ccil":
                origins, angles = ccil_frames(hist[..., :2], 0.0)
                pred = policy(ccil_inputs(origins, angles, cfg.test_radius).float()).double()
                xy = from_frame(pred[:, :2], origins[:, -1], angles[:, -1])
                new = torch.cat([xy, wrap_angle(angles[:, -1] + pred[:, 2])[:, None]], dim=-1)
            elif method in ("bc", "bc_perturb"):
                pred = policy(bc_inputs(hist, cfg.test_radius).float()).double()
                new = compose(hist[:, -1], pred[:, :3])  # BC-perturb: execute the first of its 10 steps
            else:
                raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
            hist = torch.cat([hist[:, 1:], new[:, None]], dim=1)
            out_poses.append(new)
    return torch.stack(out_poses, dim=1).numpy()


def road_metrics(traj: np.ndarray, cfg: ToyConfig) -> dict[str, Any]:
    """Off-road and radial-error statistics of rollouts `traj` (n, T, 3) on the test circle.

    Off-road: some pose has |r - R| > road half-width, or is not finite. Final radial error: |r - R| at
    the last pose; its statistics cover the finite rollouts (`n_diverged` counts the others)."""
    err = np.abs(np.hypot(traj[..., 0], traj[..., 1]) - cfg.test_radius)
    bad = ~np.isfinite(err)
    outside = bad | (np.where(bad, 0.0, err) > cfg.road_half_width)  # (n, T)
    off = outside.any(axis=1)
    final = err[:, -1]
    ok = np.isfinite(final)
    fin = final[ok] if ok.any() else np.array([np.nan])
    first_off = [int(np.argmax(row)) for row in outside[off]]  # step index of the first exit
    return {
        "n_inits": int(len(traj)),
        "off_road_fraction": float(off.mean()),
        "n_off_road": int(off.sum()),
        "mean_final_radial_error_m": float(fin.mean()),
        "std_final_radial_error_m": float(fin.std()),
        "median_final_radial_error_m": float(np.median(fin)),
        "mean_max_radial_error_m": float(np.nanmax(np.where(bad, np.nan, err), axis=1)[ok].mean())
        if ok.any() else float("nan"),
        "median_first_off_road_step": float(np.median(first_off)) if first_off else None,
        "n_diverged": int((~ok).sum()),
    }


# ---- outputs -----------------------------------------------------------------------------------------------
def plot_fig6(trajectories: dict[str, np.ndarray], methods: dict[str, dict], cfg: ToyConfig,
              path: Path) -> None:
    """Fig. 6: one panel per method, the road band and every closed-loop trajectory overlaid."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Wedge

    r, hw = cfg.test_radius, cfg.road_half_width
    lim = 2 * r
    fig = Figure(figsize=(15, 5.4), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(trajectories), sharex=True, sharey=True)
    for ax, (m, traj) in zip(np.atleast_1d(axes), trajectories.items()):
        ax.add_patch(Wedge((0, 0), r + hw, 0, 360, width=2 * hw, facecolor="0.82", edgecolor="none",
                           label=f"road ({2 * hw:g} m wide)"))
        ax.add_patch(Circle((0, 0), r, fill=False, linestyle="--", linewidth=0.6, edgecolor="0.35"))
        for tr in traj:
            ax.plot(tr[:, 0], tr[:, 1], linewidth=0.8, alpha=0.75)
        ax.scatter(traj[:, 0, 0], traj[:, 0, 1], s=5, c="k", zorder=3, label="start")
        res = methods[m]
        ax.set_title(f"{LABELS[m]}: off-road {100 * res['off_road_fraction']:.0f} %, "
                     f"final |r-{r:g}| {res['mean_final_radial_error_m']:.2f} m")
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    np.atleast_1d(axes)[0].set_ylabel("y (m)")
    np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=8)
    n = len(next(iter(trajectories.values())))
    steps = next(iter(trajectories.values())).shape[1] - 1
    fig.suptitle(f"CCIL toy (paper Fig. 6): {n} initialisations per method, one {steps}-step closed-loop "
                 f"rollout each on the R = {r:g} m circle ({cfg.direction})")
    fig.tight_layout()
    fig.savefig(path)


def results_markdown(results: dict[str, Any]) -> str:
    """The per-method results as a small markdown table."""
    c = results["config"]
    lines = [
        f"CCIL toy (circular road): {c['inits']} inits x {c['steps']} steps per method, seed {c['seed']}, "
        f"{c['rollout_steps']}-step rollouts on R = {c['test_radius']:g} m, road |r - R| <= "
        f"{c['road_half_width']:g} m.",
        "",
        "| Method | Off-road % (n) | Final radial error m, mean ± std | median | Max radial error m, mean "
        "| Train L1 (last 100 steps) |",
        "|---|---|---|---|---|---|",
    ]
    for m, r in results["methods"].items():
        lines.append(
            f"| {LABELS[m]} | {100 * r['off_road_fraction']:.0f} ({r['n_off_road']}/{r['n_inits']}) "
            f"| {r['mean_final_radial_error_m']:.3f} ± {r['std_final_radial_error_m']:.3f} "
            f"| {r['median_final_radial_error_m']:.3f} | {r['mean_max_radial_error_m']:.3f} "
            f"| {r['final_train_l1']:.4f} |")
    lines += ["", f"Wall time {results['wall_time_s']:.0f} s ({c['torch_threads']} torch threads)."]
    return "\n".join(lines) + "\n"


def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def run_toy(output: Path, inits: int = 100, steps: int = 10_000, seed: int = 0, rollout_steps: int = 100,
            progress: bool = True) -> dict:
    """Run the toy experiment: train `inits` initialisations of BC, BC-perturb and CCIL for `steps` steps,
    roll each out once for `rollout_steps` steps on the R = 50 m circle, and write to `output`:
    `fig6.png` (Fig. 6), `toy_results.json`, `toy_results.md` and `toy_trajectories.npz` (every rollout,
    (inits, rollout_steps + 1, 3) per method, world x, y, yaw).

    Returns the results: {"config": ..., "methods": {method: {off_road_fraction, n_off_road,
    mean/std/median_final_radial_error_m, mean_max_radial_error_m, n_inits, final_train_l1, ...}},
    "wall_time_s": ...}. Deterministic given `seed` (and the torch build / thread count).

    Raises ValueError if inits, steps or rollout_steps is not an integer >= 1, or seed is not an integer
    >= 0."""
    inits = _check_count("inits", inits)
    steps = _check_count("steps", steps)
    rollout_steps = _check_count("rollout_steps", rollout_steps)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    output = Path(output)
    if output.exists() and not output.is_dir():
        raise ValueError(f"output {output} exists and is not a directory")
    output.mkdir(parents=True, exist_ok=True)
    cfg = ToyConfig()

    t0 = time.perf_counter()
    prev_threads = torch.get_num_threads()
    # One thread: each step is small batched matmuls plus a fused Adam, where extra threads mostly add
    # synchronisation (on the shared 2-core machine 2 threads ran 3.6-8.6x slower than 1).
    threads = 1
    torch.set_num_threads(threads)
    try:
        theta = (2 * torch.rand(inits, generator=torch.Generator().manual_seed(_seed(seed, 99)),
                                dtype=torch.float64) - 1) * math.pi  # shared start angles
        trajectories: dict[str, np.ndarray] = {}
        methods: dict[str, dict] = {}
        for m in METHODS:
            t_m = time.perf_counter()
            net, tail = train_ensemble(m, inits, steps, seed, cfg, progress)
            traj = unroll(m, net.policy(), theta, cfg, rollout_steps)
            in_dim, out_dim = io_dims(m, cfg)
            methods[m] = {"label": LABELS[m], **road_metrics(traj, cfg),
                          "final_train_l1": float(tail.mean()), "input_dim": in_dim, "output_dim": out_dim,
                          "time_s": time.perf_counter() - t_m}
            trajectories[m] = traj
    finally:
        torch.set_num_threads(prev_threads)

    config = {**asdict(cfg), "inits": inits, "steps": steps, "seed": seed, "rollout_steps": rollout_steps,
              "torch_threads": threads,
              "network": f"Linear-ReLU x{cfg.hidden_layers} ({cfg.hidden}) + Linear, Adam, L1, batch {cfg.batch}",
              "torch_version": torch.__version__}
    results = {"config": config, "methods": methods, "wall_time_s": time.perf_counter() - t0}
    plot_fig6(trajectories, methods, cfg, output / "fig6.png")
    np.savez_compressed(output / "toy_trajectories.npz", **{m: t.astype(np.float32) for m, t in trajectories.items()},
                        start_theta=theta.numpy())
    results["wall_time_s"] = time.perf_counter() - t0
    (output / "toy_results.json").write_text(json.dumps(results, indent=2) + "\n")
    (output / "toy_results.md").write_text(results_markdown(results))
    return results
