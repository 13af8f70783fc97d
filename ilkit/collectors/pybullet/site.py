"""A procedurally generated, seeded construction site (22 m x 22 m) as one static PyBullet triangle mesh.

Layout (world frame: x east, y north, z up, metres; the site spans [0, 22] x [0, 22]):
- scaffolding: a 15 x 15 grid of 1 m bays centred in the site, uprights 2.5 m tall and ledger pipes along
  both axes at 1.0 m and 2.0 m, all of radius 0.06 m;
- 40 pallets (0.6 x 0.5 x 0.15 m, some stacked two or three high), and 80 debris items: steel beams
  (boxes lying flat), upright cylinders (drums, spools) and pipes lying on the ground.

Every part is merged into one concave triangle mesh (shared/notes/drone_pybullet.md: compound shapes
silently keep 16 children, a mesh without indices becomes a convex hull, and ~1800 separate bodies make
the LiDAR 5x slower). The ground is a separate plane. The two "lifts" a drone can fly in are the height
bands between ledger levels (`LIFTS`); debris never reaches the middle lift.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SITE_SIZE = 22.0
BAYS = 15
BAY = 1.0
PIPE_RADIUS = 0.06
UPRIGHT_HEIGHT = 2.5
LEDGER_HEIGHTS = (1.0, 2.0)
N_PALLETS = 40
N_DEBRIS = 80
PALLET_SIZE = (0.6, 0.5, 0.15)
DEBRIS_MAX_TOP = 1.05
LIFTS = ((0.35, 0.65), (1.35, 1.65))  # centre heights a drone of radius 0.18 m can hold between ledgers
SCAFFOLD_ORIGIN = ((SITE_SIZE - BAYS * BAY) / 2,) * 2
_SEGMENTS = 8


@dataclass
class Part:
    """One obstacle, kept for spawning and visualisation: kind, centre (3), half extents (3), yaw, top z."""

    kind: str
    centre: np.ndarray
    half: np.ndarray
    yaw: float = 0.0
    axis: str = "z"  # cylinders: "z" upright, "x"/"y" (after yaw) lying

    @property
    def top(self) -> float:
        return float(self.centre[2] + self.half[2])


@dataclass
class SiteLayout:
    seed: int
    parts: list[Part] = field(default_factory=list)
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    indices: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int32))

    def ground_parts(self) -> list[Part]:
        """Pallets and debris (what a drone can spawn on top of)."""
        return [p for p in self.parts if p.kind not in ("upright", "ledger")]


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def box_mesh(centre: np.ndarray, half: np.ndarray, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and triangles (12, 3) of an oriented box."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    v = (signs * half) @ _rot_z(yaw).T + centre
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, faces


def cylinder_mesh(a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A capped cylinder from point a to point b with `_SEGMENTS` sides: vertices and triangles."""
    axis = b - a
    axis = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    ang = np.linspace(0, 2 * np.pi, _SEGMENTS, endpoint=False)
    ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    v = np.concatenate([a + ring, b + ring, [a, b]])
    n = _SEGMENTS
    k = np.arange(n)
    k1 = (k + 1) % n
    sides = np.concatenate([np.stack([k, k1, n + k1], 1), np.stack([k, n + k1, n + k], 1)])
    caps = np.concatenate([np.stack([np.full(n, 2 * n), k1, k], 1), np.stack([np.full(n, 2 * n + 1), n + k, n + k1], 1)])
    return v, np.concatenate([sides, caps])


def _scaffold(parts: list[Part]) -> None:
    ox, oy = SCAFFOLD_ORIGIN
    nodes = [(ox + i * BAY, oy + j * BAY) for i in range(BAYS + 1) for j in range(BAYS + 1)]
    r = PIPE_RADIUS
    for x, y in nodes:
        parts.append(Part("upright", np.array([x, y, UPRIGHT_HEIGHT / 2]), np.array([r, r, UPRIGHT_HEIGHT / 2])))
    for z in LEDGER_HEIGHTS:
        for i in range(BAYS + 1):
            for j in range(BAYS):
                parts.append(Part("ledger", np.array([ox + i * BAY, oy + (j + 0.5) * BAY, z]),
                                  np.array([r, BAY / 2, r]), axis="y"))
                parts.append(Part("ledger", np.array([ox + (j + 0.5) * BAY, oy + i * BAY, z]),
                                  np.array([BAY / 2, r, r]), axis="x"))


def _pallets(rng: np.random.Generator, parts: list[Part]) -> None:
    sx, sy, sz = PALLET_SIZE
    placed = 0
    while placed < N_PALLETS:
        x, y = rng.uniform(0.5, SITE_SIZE - 0.5, 2)
        yaw = float(rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.1))
        stack = min(int(rng.choice([1, 1, 1, 2, 2, 3])), N_PALLETS - placed)
        for level in range(stack):
            parts.append(Part("pallet", np.array([x, y, sz / 2 + level * sz]), np.array([sx / 2, sy / 2, sz / 2]), yaw))
        placed += stack


def _debris(rng: np.random.Generator, parts: list[Part]) -> None:
    for _ in range(N_DEBRIS):
        x, y = rng.uniform(0.3, SITE_SIZE - 0.3, 2)
        yaw = float(rng.uniform(0, np.pi))
        kind = rng.choice(["beam", "cylinder", "pipe"], p=[0.35, 0.3, 0.35])
        if kind == "beam":
            half = np.array([rng.uniform(0.5, 1.5), rng.uniform(0.08, 0.15), rng.uniform(0.08, 0.2)])
            parts.append(Part("beam", np.array([x, y, half[2]]), half, yaw))
        elif kind == "cylinder":
            radius, height = rng.uniform(0.15, 0.4), rng.uniform(0.3, DEBRIS_MAX_TOP)
            parts.append(Part("cylinder", np.array([x, y, height / 2]), np.array([radius, radius, height / 2])))
        else:
            radius, length = rng.uniform(0.04, 0.15), rng.uniform(1.0, 3.0)
            parts.append(Part("pipe", np.array([x, y, radius]), np.array([length / 2, radius, radius]), yaw, axis="x"))


def part_mesh(part: Part) -> tuple[np.ndarray, np.ndarray]:
    if part.kind in ("pallet", "beam"):
        return box_mesh(part.centre, part.half, part.yaw)
    if part.axis == "z":
        a, b = part.centre.copy(), part.centre.copy()
        a[2] -= part.half[2]
        b[2] += part.half[2]
        return cylinder_mesh(a, b, float(part.half[0]))
    direction = _rot_z(part.yaw) @ (np.array([1.0, 0, 0]) if part.axis == "x" else np.array([0, 1.0, 0]))
    length = part.half[0] if part.axis == "x" else part.half[1]
    return cylinder_mesh(part.centre - direction * length, part.centre + direction * length, float(part.half[2]))


def generate_site(seed: int) -> SiteLayout:
    """The site of `seed` (deterministic: its own `default_rng(seed)` stream, no global RNG)."""
    rng = np.random.default_rng([seed, 0])
    parts: list[Part] = []
    _scaffold(parts)
    _pallets(rng, parts)
    _debris(rng, parts)
    return merge_parts(seed, parts)


def merge_parts(seed: int, parts: list[Part]) -> SiteLayout:
    """`parts` merged into one triangle mesh (the layout PyBullet loads as a single concave body)."""
    verts, tris, offset = [], [], 0
    for part in parts:
        v, f = part_mesh(part)
        verts.append(v)
        tris.append(f + offset)
        offset += len(v)
    return SiteLayout(seed, list(parts), np.concatenate(verts), np.concatenate(tris).astype(np.int32).reshape(-1))


def load_site(client: int, layout: SiteLayout, visual: bool = False) -> list[int]:
    """Create the site's static bodies in PyBullet client `client`: [mesh body, ground plane].

    `visual` adds a render shape from the same triangles (cameras see only visual shapes; the LiDAR and the
    distance queries need none, so it is off unless images are recorded)."""
    import pybullet as p

    verts, idx = layout.vertices.tolist(), layout.indices.tolist()
    shape = p.createCollisionShape(p.GEOM_MESH, vertices=verts, indices=idx,
                                   flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
    look = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=[0.85, 0.55, 0.2, 1],
                               physicsClientId=client) if visual else -1
    mesh = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, baseVisualShapeIndex=look,
                             physicsClientId=client)
    plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    ground_look = p.createVisualShape(p.GEOM_BOX, halfExtents=[SITE_SIZE / 2, SITE_SIZE / 2, 0.01],
                                      visualFramePosition=[SITE_SIZE / 2, SITE_SIZE / 2, -0.01],
                                      rgbaColor=[0.45, 0.45, 0.45, 1], physicsClientId=client) if visual else -1
    ground = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=plane, baseVisualShapeIndex=ground_look,
                               physicsClientId=client)
    return [mesh, ground]
