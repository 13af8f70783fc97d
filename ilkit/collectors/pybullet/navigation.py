"""The expert's privileged route knowledge: a geodesic distance-to-goal field over the site, per lift.

The site's parts that reach into the lift's height band are rasterised (0.1 m cells) with their footprints
grown by `INFLATE`, and an 8-connected wavefront from the goal gives every free cell its route distance.
The expert's attraction follows this field instead of the straight line, so dead ends in the clutter do not
trap it; obstacle avoidance itself stays on the current LiDAR returns.
"""

from __future__ import annotations

import numpy as np

from ilkit.collectors.pybullet.site import SITE_SIZE, Part, SiteLayout

CELL = 0.1
INFLATE = 0.2
BAND = 0.25  # parts within this height of the lift band count
_N = int(round(SITE_SIZE / CELL))
_CENTRES = (np.arange(_N) + 0.5) * CELL


def _footprint(part: Part, grow: float) -> tuple[slice, slice, np.ndarray] | None:
    """Grid window and mask of a part's grown footprint."""
    c, h = part.centre, part.half
    if part.axis == "z":
        rx = ry = h[0] + grow
    else:
        along = h[0] if part.axis == "x" else h[1]
        rx, ry = along + grow, h[2] + grow
    if part.kind in ("pallet", "beam"):
        rx, ry = h[0] + grow, h[1] + grow
    reach = np.hypot(rx, ry)
    i0, i1 = max(int((c[0] - reach) / CELL), 0), min(int((c[0] + reach) / CELL) + 1, _N)
    j0, j1 = max(int((c[1] - reach) / CELL), 0), min(int((c[1] + reach) / CELL) + 1, _N)
    if i0 >= i1 or j0 >= j1:
        return None
    x, y = np.meshgrid(_CENTRES[i0:i1] - c[0], _CENTRES[j0:j1] - c[1], indexing="ij")
    if part.axis == "z" and part.kind not in ("pallet", "beam"):
        return slice(i0, i1), slice(j0, j1), x ** 2 + y ** 2 <= rx ** 2
    cs, sn = np.cos(part.yaw), np.sin(part.yaw)
    u, v = cs * x + sn * y, -sn * x + cs * y
    return slice(i0, i1), slice(j0, j1), (np.abs(u) <= rx) & (np.abs(v) <= ry)


def occupancy(layout: SiteLayout, band: tuple[float, float], grow: float = INFLATE) -> np.ndarray:
    """Boolean grid (x index, y index) of the cells blocked for a drone flying in the height band."""
    grid = np.zeros((_N, _N), bool)
    lo, hi = band[0] - BAND, band[1] + BAND
    for part in layout.parts:
        if part.centre[2] + part.half[2] < lo or part.centre[2] - part.half[2] > hi:
            continue
        window = _footprint(part, grow)
        if window is not None:
            si, sj, mask = window
            grid[si, sj] |= mask
    return grid


def cell_of(xy: np.ndarray) -> tuple[int, int]:
    i, j = np.clip((np.asarray(xy) / CELL).astype(int), 0, _N - 1)
    return int(i), int(j)


def wavefront(blocked: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    """Route distance (m) from every free cell to the goal cell, 8-connected; inf where unreachable."""
    dist = np.full(blocked.shape, np.inf)
    dist[cell_of(goal_xy)] = 0.0
    free = ~blocked
    free[cell_of(goal_xy)] = True
    while True:
        new = dist.copy()
        for (di, dj), cost in _STEPS:
            src = dist[max(-di, 0):_N - max(di, 0), max(-dj, 0):_N - max(dj, 0)] + cost * CELL
            dst = new[max(di, 0):_N - max(-di, 0), max(dj, 0):_N - max(-dj, 0)]
            np.minimum(dst, src, out=dst)
        new[~free] = np.inf
        if np.array_equal(new, dist):
            return dist
        dist = new


_STEPS = [((1, 0), 1.0), ((-1, 0), 1.0), ((0, 1), 1.0), ((0, -1), 1.0),
          ((1, 1), 2 ** 0.5), ((1, -1), 2 ** 0.5), ((-1, 1), 2 ** 0.5), ((-1, -1), 2 ** 0.5)]


def descent(dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cell, the unit ascent direction (pointing away from the cheapest 8-neighbour) and whether a
    finite neighbour below the cell exists."""
    padded = np.pad(dist, 1, constant_values=np.inf)
    neighbours = np.stack([padded[1 + di:1 + di + _N, 1 + dj:1 + dj + _N] for (di, dj), _ in _STEPS])
    best = neighbours.argmin(0)
    offsets = np.array([[di, dj] for (di, dj), _ in _STEPS], float)
    offsets /= np.linalg.norm(offsets, axis=1, keepdims=True)
    valid = np.isfinite(dist) & (neighbours.min(0) < dist)
    return -offsets[best], valid


class RouteField:
    """Route distance to the goal and its descent direction at any xy (falls back to the straight line)."""

    def __init__(self, layout: SiteLayout, band: tuple[float, float], goal: np.ndarray) -> None:
        self.goal = np.asarray(goal[:2], float)
        dist = wavefront(occupancy(layout, band), self.goal)
        self.dist = dist
        self.grad, self.valid = descent(dist)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Route distance at xy (..., 2); the straight-line distance where the grid has no route."""
        ij = np.clip((xy / CELL).astype(int), 0, _N - 1)
        route = self.dist[ij[..., 0], ij[..., 1]]
        straight = np.linalg.norm(xy - self.goal, axis=-1)
        return np.where(np.isfinite(route), route, straight)

    def direction(self, xy: np.ndarray) -> np.ndarray:
        """Unit ascent direction of the route distance at xy (..., 2) (the attraction pulls against it)."""
        ij = np.clip((xy / CELL).astype(int), 0, _N - 1)
        ok = self.valid[ij[..., 0], ij[..., 1]]
        straight = xy - self.goal
        straight = straight / np.maximum(np.linalg.norm(straight, axis=-1, keepdims=True), 1e-9)
        near = np.linalg.norm(xy - self.goal, axis=-1) < 2 * CELL
        use = (ok & ~near)[..., None]
        return np.where(use, self.grad[ij[..., 0], ij[..., 1]], straight)
