"""Risk labels of one frame: box clearance, time-to-collision and a scalar risk in [0, 1].

Definitions (also in docs/DATASETS.md):
- `min_dist`: smallest distance between the ego's box and any other agent's box (0 when they overlap),
  over agents within the context radius; `NO_AGENT_DIST` when there are none.
- `ttc`: the first time at which two discs of radius R = (L_ego + L_other)/4 + (W_ego + W_other)/4 around the
  box centres touch, both moving at constant velocity; capped at `TTC_MAX` (no conflict predicted).
- `proximity = max(1 - ttc/TTC_MAX, 1 - min_dist/SAFE_DIST)` clipped to [0, 1];
- `risk.score` of a frame is 1 when its action ends in a collision or off-road (`next.collision`,
  `next.offroad`), else the frame's proximity.
"""

from __future__ import annotations

import numpy as np

TTC_MAX = 10.0  # s
SAFE_DIST = 10.0  # m
NO_AGENT_DIST = 100.0  # m


def box_corners(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """(n, 4, 2) corners of oriented boxes."""
    c, s = np.cos(heading), np.sin(heading)
    fwd = np.stack([c, s], -1) * (length / 2)[:, None]
    left = np.stack([-s, c], -1) * (width / 2)[:, None]
    return np.stack([xy + fwd + left, xy + fwd - left, xy - fwd - left, xy - fwd + left], axis=1)


def _point_segment_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


def _inside(p: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Whether points p (..., 2) lie inside convex boxes (..., 4, 2) given counter- or clockwise."""
    e = np.roll(box, -1, axis=-2) - box
    rel = p[..., None, :] - box
    cross = e[..., 0] * rel[..., 1] - e[..., 1] * rel[..., 0]
    return np.all(cross >= 0, -1) | np.all(cross <= 0, -1)


def _edges_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether any edge of boxes a (n, 4, 2) properly crosses any edge of boxes b (n, 4, 2)."""
    p, r = a[:, :, None, :], (np.roll(a, -1, axis=1) - a)[:, :, None, :]
    q, s = b[:, None, :, :], (np.roll(b, -1, axis=1) - b)[:, None, :, :]

    def cross(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    denom = cross(r, s)
    ok = np.abs(denom) > 1e-12
    t = np.where(ok, cross(q - p, s) / np.where(ok, denom, 1.0), -1.0)
    u = np.where(ok, cross(q - p, r) / np.where(ok, denom, 1.0), -1.0)
    return np.any((t >= 0) & (t <= 1) & (u >= 0) & (u <= 1), axis=(1, 2))


def box_distance(ego_box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance between one box (4, 2) and n boxes (n, 4, 2); 0 where they overlap."""
    if len(boxes) == 0:
        return np.zeros(0)
    ego = np.broadcast_to(ego_box, boxes.shape)
    d = np.full(len(boxes), np.inf)
    for src, dst in ((ego, boxes), (boxes, ego)):
        a, b = dst[:, None, :, :], np.roll(dst, -1, axis=1)[:, None, :, :]  # (n, 1, 4 edges, 2)
        d = np.minimum(d, _point_segment_dist(src[:, :, None, :], a, b).min(axis=(1, 2)))
    overlap = (np.any(_inside(boxes, ego_box[None]), axis=-1) | np.any(_inside(ego, boxes[:, None]), axis=-1)
               | _edges_cross(ego, boxes))
    return np.where(overlap, 0.0, d)


def time_to_collision(dp: np.ndarray, dv: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """First t >= 0 with |dp + dv t| <= radius, per agent; TTC_MAX when never within TTC_MAX."""
    a = np.sum(dv * dv, -1)
    b = 2 * np.sum(dp * dv, -1)
    c = np.sum(dp * dp, -1) - radius**2
    ttc = np.full(len(dp), TTC_MAX)
    ttc[c <= 0] = 0.0
    disc = b * b - 4 * a * c
    ok = (c > 0) & (a > 1e-9) & (disc >= 0)
    t = (-b[ok] - np.sqrt(disc[ok])) / (2 * a[ok])
    ttc[ok] = np.where(t >= 0, np.minimum(t, TTC_MAX), TTC_MAX)
    return ttc


def risk_labels(ego_state: np.ndarray, agents_now: np.ndarray, agents_valid: np.ndarray) -> dict[str, float]:
    """min_dist, ttc and proximity from the ego state (STATE_NAMES) and current agent slots (N, AGENT_FEATURES)."""
    a = agents_now[agents_valid > 0]
    if len(a):
        ego_box = box_corners(ego_state[None, :2], ego_state[None, 2], ego_state[None, 9], ego_state[None, 10])[0]
        boxes = box_corners(a[:, :2], a[:, 2], a[:, 5], a[:, 6])
        min_dist = float(box_distance(ego_box, boxes).min())
        radius = (ego_state[9] + a[:, 5]) / 4 + (ego_state[10] + a[:, 6]) / 4
        ttc = float(time_to_collision(a[:, :2] - ego_state[:2], a[:, 3:5] - ego_state[3:5], radius).min())
    else:
        min_dist, ttc = NO_AGENT_DIST, TTC_MAX
    proximity = float(np.clip(max(1 - ttc / TTC_MAX, 1 - min_dist / SAFE_DIST), 0.0, 1.0))
    return {"min_dist": min_dist, "ttc": ttc, "proximity": proximity}


def risk_score(proximity: float, next_collision: bool, next_offroad: bool) -> float:
    return 1.0 if (next_collision or next_offroad) else proximity
