"""The kinematic drone in a PyBullet site: LiDAR, the local distance patch, clearance and collision.

World frame: x east, y north, z up, metres. The drone is a mass-0 sphere (radius 0.18 m) moved with
`resetBasePositionAndOrientation`, so PyBullet only answers geometric queries (no dynamics step).

- LiDAR: 72 azimuths (every 5 deg, from +x counter-clockwise) x 5 elevations (-20, -10, 0, 10, 20 deg, the
  spec's [D]), 10 m range, in one `rayTestBatch`. Rays start just outside the drone sphere; ranges are
  measured from the drone centre, and a miss reads the maximum range.
- Patch: 7 x 7 cells of 0.25 m (a 1.75 m square, world-axis aligned, centred on the drone). Each cell holds
  the horizontal distance from its centre to the nearest LiDAR return in the slice |dz| <= 0.25 m around
  the drone's altitude, capped at 2 m (`distance_patch`).
- Clearance: the drone-surface-to-obstacle distance from `getClosestPoints` (capped at `CLEARANCE_CAP`);
  collision is any closest point at distance <= 0 (`getContactPoints` sees nothing for a mass-0 body).
"""

from __future__ import annotations

import numpy as np

from ilkit.collectors.pybullet.site import SiteLayout, load_site

DRONE_RADIUS = 0.18
LIDAR_RANGE = 10.0
N_AZIMUTH = 72
ELEVATIONS_DEG = (-20.0, -10.0, 0.0, 10.0, 20.0)
N_RAYS = N_AZIMUTH * len(ELEVATIONS_DEG)
PATCH_SIZE = 7
PATCH_CELL = 0.25
PATCH_SLICE = 0.25
PATCH_CAP = 2.0
CLEARANCE_CAP = 1.0
_RAY_START = DRONE_RADIUS + 0.01
_MAX_BATCH = 16_383  # rayTestBatch returns nothing, silently, at 16384 rays


def lidar_directions() -> np.ndarray:
    """Unit ray directions (N_RAYS, 3), elevation-major: ray k = elevation k // 72, azimuth (k % 72) * 5 deg."""
    az = np.deg2rad(np.arange(N_AZIMUTH) * 360.0 / N_AZIMUTH)
    el = np.deg2rad(np.asarray(ELEVATIONS_DEG))
    e, a = np.meshgrid(el, az, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)


DIRECTIONS = lidar_directions()
_CELL_OFFSETS = (np.arange(PATCH_SIZE) - PATCH_SIZE // 2) * PATCH_CELL
PATCH_CENTRES = np.stack(np.meshgrid(_CELL_OFFSETS, _CELL_OFFSETS, indexing="xy"), -1).reshape(-1, 2)


def hit_points(position: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """World positions (M, 3) of the LiDAR returns (rays shorter than the maximum range)."""
    hit = ranges < LIDAR_RANGE
    return position + DIRECTIONS[hit] * ranges[hit, None]


def slice_points(position: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The returns' xy (M, 2) in the horizontal slice |dz| <= PATCH_SLICE around the drone's altitude.

    The slice is what a drone holding its altitude can hit: 0.25 m is the radius (0.18 m) plus a margin,
    and small enough that ledgers above and below a lift (>= 0.29 m away) and the ground stay out."""
    return points[np.abs(points[:, 2] - position[2]) <= PATCH_SLICE, :2]


def distance_patch(position: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The 7 x 7 patch (row-major: row = y offset -0.75..0.75, column = x offset), flat (49,)."""
    near = slice_points(position, points) - position[:2]
    if len(near) == 0:
        return np.full(PATCH_SIZE * PATCH_SIZE, PATCH_CAP, np.float32)
    d = np.sqrt(((PATCH_CENTRES[:, None, :] - near[None]) ** 2).sum(-1)).min(1)
    return np.minimum(d, PATCH_CAP).astype(np.float32)


def lidar_d_min(ranges: np.ndarray, radius: float = DRONE_RADIUS) -> float:
    """The spec's d_min: the shortest ray minus the drone radius, clipped at 0."""
    return float(max(ranges.min() - radius, 0.0))


def risk_label(d_min: float | np.ndarray, gamma: float = 2.0):
    """R = exp(-gamma d_min) in [0, 1] (eq. 7, gamma = 2)."""
    return np.exp(-gamma * np.asarray(d_min, np.float64))


class DroneSim:
    """One PyBullet DIRECT client holding a site and the drone sphere."""

    def __init__(self, visual: bool = False) -> None:
        import pybullet as p

        self.p = p
        self.visual = visual
        self.client = p.connect(p.DIRECT)
        self.obstacles: list[int] = []
        self.drone = -1
        self.layout: SiteLayout | None = None

    def load(self, layout: SiteLayout) -> None:
        p = self.p
        p.resetSimulation(physicsClientId=self.client)
        self.obstacles = load_site(self.client, layout, visual=self.visual)
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=DRONE_RADIUS, physicsClientId=self.client)
        self.drone = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=sphere, basePosition=[0, 0, -5],
                                       physicsClientId=self.client)
        self.layout = layout

    def place(self, position: np.ndarray) -> None:
        self.p.resetBasePositionAndOrientation(self.drone, [float(v) for v in position], [0, 0, 0, 1],
                                               physicsClientId=self.client)

    def lidar(self, position: np.ndarray) -> np.ndarray:
        """Ranges (N_RAYS,) in metres from the drone centre; max range where nothing is hit."""
        starts = position + DIRECTIONS * _RAY_START
        ends = position + DIRECTIONS * LIDAR_RANGE
        assert len(starts) <= _MAX_BATCH
        results = self.p.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=self.client)
        fraction = np.array([r[2] if r[0] >= 0 else 1.0 for r in results])
        return (_RAY_START + fraction * (LIDAR_RANGE - _RAY_START)).astype(np.float32)

    def clearance(self, position: np.ndarray, cap: float = CLEARANCE_CAP) -> float:
        """Distance from the drone surface to the nearest obstacle (negative when penetrating), at most `cap`."""
        self.place(position)
        best = cap
        for body in self.obstacles:
            for c in self.p.getClosestPoints(self.drone, body, cap, physicsClientId=self.client):
                best = min(best, c[8])
        return float(best)

    def collides(self, position: np.ndarray, margin: float = 0.0) -> bool:
        self.place(position)
        return any(self.p.getClosestPoints(self.drone, body, margin, physicsClientId=self.client)
                   for body in self.obstacles)

    def camera(self, position: np.ndarray, heading: float, size: int) -> np.ndarray:
        """An onboard RGB image (size, size, 3) looking along `heading` (rad from +x), 90 deg field of view."""
        p = self.p
        forward = np.array([np.cos(heading), np.sin(heading), 0.0])
        view = p.computeViewMatrix((position + forward * 0.2).tolist(), (position + forward).tolist(), [0, 0, 1])
        proj = p.computeProjectionMatrixFOV(90, 1.0, 0.05, LIDAR_RANGE)
        _, _, rgba, _, _ = p.getCameraImage(size, size, view, proj, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, np.uint8).reshape(size, size, 4)[..., :3]

    def close(self) -> None:
        if self.client >= 0:
            self.p.disconnect(physicsClientId=self.client)
            self.client = -1
