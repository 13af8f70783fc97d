"""Policy frames: planar rigid transforms from ilkit's world frame, for numpy arrays and torch tensors.

A `Frame` is an origin and the world heading of its x-axis. Frames keep the world's handedness (x right,
y down on screen, headings from +x towards +y), so in an ego frame +x is ahead and +y is the driver's right.
A frame's leading dims must be a prefix of the leading dims of what it transforms: a frame of shape
`(B,)` applies to agents `(B, 32, 5, 2)`, a frame of shape `(B, T)` to lanes `(B, T, 32, 20, 2)`.
Inputs are float numpy arrays or float tensors (not mixed). Computation runs in float64 and results keep
each input's dtype, so float32 round trips are exact to float32 resolution even far from the world origin.
"""

from __future__ import annotations

import math
from typing import NamedTuple, TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)


class Frame(NamedTuple):
    origin: np.ndarray | torch.Tensor  # (..., 2) world position of the frame's origin
    heading: np.ndarray | torch.Tensor  # (...,) world heading of the frame's x-axis, rad


def wrap_angle(angle: Array) -> Array:
    """Angle(s) wrapped to (-pi, pi]."""
    return math.pi - (math.pi - angle) % (2 * math.pi)


def ego_frame(ego_xy: Array, ego_heading: Array) -> Frame:
    """The frame at the ego with its x-axis along the ego's heading."""
    return Frame(ego_xy, ego_heading)


def goal_frame(origin_xy: Array, goal_xy: Array) -> Frame:
    """The frame at `origin_xy` with its x-axis pointing at `goal_xy` (+x of the world if they coincide)."""
    d = goal_xy - origin_xy
    atan2 = torch.atan2 if isinstance(d, torch.Tensor) else np.arctan2
    return Frame(origin_xy, atan2(d[..., 1], d[..., 0]))


def perturbed_origin(ego_xy: Array, sigma: float, rng: np.random.Generator | torch.Generator) -> Array:
    """CCIL's frame origin (spec section 2.1): `ego_xy + N(0, sigma^2 I)`, independently per position.

    numpy input draws from a `np.random.Generator`, torch input from a `torch.Generator` on its device.
    """
    if isinstance(ego_xy, torch.Tensor):
        noise = torch.randn(ego_xy.shape, generator=rng, dtype=ego_xy.dtype, device=ego_xy.device)
        return ego_xy + sigma * noise
    return ego_xy + rng.normal(0.0, sigma, ego_xy.shape).astype(ego_xy.dtype, copy=False)


def _as64(x: Array) -> Array:
    return x.to(torch.float64) if isinstance(x, torch.Tensor) else np.asarray(x, np.float64)


def _like(x: Array, ref: Array) -> Array:
    return x.to(ref.dtype) if isinstance(x, torch.Tensor) else x.astype(ref.dtype, copy=False)


def _broadcast(frame: Frame, lead: int) -> tuple[Array, Array, Array, Array]:
    """The origin `(..., 1.., 2)` and heading, cos, sin `(..., 1..)` of `frame`, float64, for `lead` dims."""
    heading = _as64(frame.heading)
    heading = heading.reshape(*heading.shape, *([1] * (lead - heading.ndim)))
    origin = _as64(frame.origin).reshape(*heading.shape, 2)
    if isinstance(heading, torch.Tensor):
        return origin, heading, heading.cos(), heading.sin()
    return origin, heading, np.cos(heading), np.sin(heading)


def _rotate(xy: Array, cos: Array, sin: Array) -> Array:
    x, y = xy[..., 0], xy[..., 1]
    out = [cos * x - sin * y, sin * x + cos * y]
    return torch.stack(out, -1) if isinstance(xy, torch.Tensor) else np.stack(out, -1)


def _masked(x: Array, mask: Array | None) -> Array:
    if mask is None:
        return x
    keep = (mask != 0).reshape(*mask.shape, *([1] * (x.ndim - mask.ndim)))
    return torch.where(keep, x, 0) if isinstance(x, torch.Tensor) else np.where(keep, x, 0)


def _transform(points_xy, headings, frame, velocities, mask, inverse: bool) -> tuple:
    origin, heading, cos, sin = _broadcast(frame, points_xy.ndim - 1)
    sign = 1 if inverse else -1
    points = _as64(points_xy)
    points = _rotate(points, cos, sin) + origin if inverse else _rotate(points - origin, cos, -sin)
    points = _masked(_like(points, points_xy), mask)
    if headings is not None:
        headings = _masked(_like(wrap_angle(_as64(headings) + sign * heading), headings), mask)
    if velocities is not None:
        velocities = _masked(_like(_rotate(_as64(velocities), cos, sign * sin), velocities), mask)
    return points, headings, velocities


def to_frame(
    points_xy: Array,
    headings: Array | None,
    frame: Frame,
    velocities: Array | None = None,
    mask: Array | None = None,
) -> tuple[Array, Array | None, Array | None]:
    """World-frame positions `(..., 2)`, headings `(...)` and velocities `(..., 2)` expressed in `frame`.

    `headings` and `velocities` are optional (None in, None out). Entries where `mask` `(...)` is 0 or
    False come out as zeros. Headings are wrapped to (-pi, pi].
    """
    return _transform(points_xy, headings, frame, velocities, mask, inverse=False)


def from_frame(
    points_xy: Array,
    headings: Array | None,
    frame: Frame,
    velocities: Array | None = None,
    mask: Array | None = None,
) -> tuple[Array, Array | None, Array | None]:
    """The inverse of `to_frame`: positions, headings and velocities in `frame` back in the world frame."""
    return _transform(points_xy, headings, frame, velocities, mask, inverse=True)
