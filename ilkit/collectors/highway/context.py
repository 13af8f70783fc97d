"""Per-frame world-frame features of a highway-env scene: ego, agents with history, lanes, goal, route, command.

Everything is in highway-env's world frame (x right, y down on screen, heading in rad, clockwise positive
on screen, metres and seconds). `docs/DATASETS.md` documents every array built here.
"""

from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import StraightLane

N_AGENTS = 32  # nearest other agents kept per frame
AGENT_HISTORY = 5  # frames per agent: index 0 = now, k = k frames back
AGENT_RADIUS = 50.0  # m
AGENT_FEATURES = ("x", "y", "heading", "vx", "vy", "length", "width")
N_LANES = 32  # lane polylines kept per frame
LANE_POINTS = 20  # points per polyline
LANE_SPACING = 3.0  # m between points
LANE_RADIUS = 50.0  # m
LANE_META = ("on_route", "left", "right", "next", "speed_limit")
ROUTE_POINTS = 30  # route centreline points ahead of the ego, LANE_SPACING apart
STATE_NAMES = ("x", "y", "heading", "vx", "vy", "speed", "ax", "ay", "yaw_rate", "length", "width")
COMMANDS = ("follow_lane", "left", "right", "straight", "change_lane_left", "change_lane_right")
COMMAND_HORIZON = 80.0  # m of route before the goal edge on which a junction command is active


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class _LaneSamples:
    index: tuple[str, str, int]
    s: np.ndarray  # (n,) arc length of each sample
    xy: np.ndarray  # (n, 2)
    width: np.ndarray  # (n,)
    goal_dist: np.ndarray  # (n,) route distance to the goal, nan where the goal is unreachable


class MapCache:
    """Static lane samples and route distances of one episode's road network (roads never move)."""

    def __init__(self, network, goal, route: list[tuple[str, str]]) -> None:
        self.network = network
        self.route = route
        node_dist = self._distances_to_goal(goal)
        self.lanes: list[_LaneSamples] = []
        for index, lane in network.lanes_dict().items():
            s = np.arange(0.0, lane.length + 1e-6, LANE_SPACING)
            if type(lane) is StraightLane:  # its `position` and `width_at`, for all samples at once
                xy = lane.start + s[:, None] * lane.direction + 0.0 * lane.direction_lateral
                width = np.full(len(s), lane.width_at(0.0))
            else:
                xy = np.array([lane.position(si, 0.0) for si in s])
                width = np.array([lane.width_at(si) for si in s])
            if index[:2] == goal.edge:
                goal_dist = goal.s - s
            elif index[1] in node_dist:
                goal_dist = node_dist[index[1]] + lane.length - s
            else:
                goal_dist = np.full_like(s, np.nan)
            self.lanes.append(_LaneSamples(index, s, xy, width, goal_dist))
        self._lane_pos = {ls.index: li for li, ls in enumerate(self.lanes)}
        self.all_xy = np.concatenate([ls.xy for ls in self.lanes])
        self._offsets = np.cumsum([0] + [len(ls.s) for ls in self.lanes])
        self.route_xy = self._route_polyline()
        self._lane_index = _PointIndex(self.all_xy)
        self._route_index = _PointIndex(self.route_xy)

    def _distances_to_goal(self, goal) -> dict[str, float]:
        """Dijkstra backwards over the lane graph: metres from each node to the goal point."""
        reverse: dict[str, list[tuple[str, float]]] = {}
        for a, outs in self.network.graph.items():
            for b, lanes in outs.items():
                reverse.setdefault(b, []).append((a, lanes[0].length))
        dist = {goal.edge[0]: goal.s}
        heap = [(goal.s, goal.edge[0])]
        while heap:
            d, node = heapq.heappop(heap)
            if d > dist.get(node, np.inf):
                continue
            for prev, length in reverse.get(node, []):
                if d + length < dist.get(prev, np.inf):
                    dist[prev] = d + length
                    heapq.heappush(heap, (d + length, prev))
        return dist

    def _route_polyline(self) -> np.ndarray:
        """Route centreline samples (on lane 0 of each route edge), in order."""
        return np.concatenate([self.lanes[self._lane_pos[(a, b, 0)]].xy for a, b in self.route])

    def polylines_near(self, center: np.ndarray) -> dict[str, np.ndarray]:
        """The N_LANES nearest polylines: runs of up to LANE_POINTS samples within LANE_RADIUS."""
        dist = np.full(len(self.all_xy), np.inf)
        box = self._lane_index.within_box(center, LANE_RADIUS)
        dist[box] = np.linalg.norm(self.all_xy[box] - center, axis=1)
        near = dist <= LANE_RADIUS
        chunks = []  # (min distance, lane, start, stop)
        for li in np.flatnonzero(np.logical_or.reduceat(near, self._offsets[:-1])):
            lo = self._offsets[li]
            idx = np.flatnonzero(near[lo:self._offsets[li + 1]])
            for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
                for start in range(run[0], run[-1] + 1, LANE_POINTS):
                    stop = min(start + LANE_POINTS, run[-1] + 1)
                    chunks.append((dist[lo + start:lo + stop].min(), int(li), start, stop))
        chunks.sort(key=lambda c: c[0])
        chunks = chunks[:N_LANES]
        out = {
            "points": np.zeros((N_LANES, LANE_POINTS, 2), np.float32),
            "width": np.zeros((N_LANES, LANE_POINTS), np.float32),
            "goal_dist": np.zeros((N_LANES, LANE_POINTS), np.float32),
            "mask": np.zeros((N_LANES, LANE_POINTS), np.float32),
            "meta": np.full((N_LANES, len(LANE_META)), -1.0, np.float32),
        }
        slots: dict[int, list[tuple[int, int, int]]] = {}
        for k, (_, li, start, stop) in enumerate(chunks):
            slots.setdefault(li, []).append((start, stop, k))
        route_edges = set(self.route)
        for k, (_, li, start, stop) in enumerate(chunks):
            ls = self.lanes[li]
            n = stop - start
            out["points"][k, :n] = ls.xy[start:stop]
            out["width"][k, :n] = ls.width[start:stop]
            reachable = np.isfinite(ls.goal_dist[start:stop])
            out["goal_dist"][k, :n] = np.where(reachable, ls.goal_dist[start:stop], -1.0)
            out["mask"][k, :n] = 1.0
            lane = self.network.get_lane(ls.index)
            out["meta"][k] = (float(ls.index[:2] in route_edges),
                              self._neighbour_slot(ls.index, -1, start, stop, slots),
                              self._neighbour_slot(ls.index, +1, start, stop, slots),
                              self._next_slot(li, stop, slots),
                              lane.speed_limit or 0.0)
        return out

    def _neighbour_slot(self, index, step: int, start: int, stop: int, slots) -> float:
        """Slot of the chunk on the side lane (lane id + step) that overlaps this chunk's samples."""
        li = self._lane_pos.get((index[0], index[1], index[2] + step))
        for s0, s1, slot in slots.get(li, []):
            if s0 < stop and start < s1:
                return float(slot)
        return -1.0

    def _next_slot(self, li: int, stop: int, slots) -> float:
        ls = self.lanes[li]
        if stop < len(ls.s):
            return next((float(k) for s0, _, k in slots.get(li, []) if s0 == stop), -1.0)
        for b_next, lanes in self.network.graph.get(ls.index[1], {}).items():
            nli = self._lane_pos.get((ls.index[1], b_next, min(ls.index[2], len(lanes) - 1)))
            slot = next((k for s0, _, k in slots.get(nli, []) if s0 == 0), None)
            if slot is not None:
                return float(slot)
        return -1.0

    def route_ahead(self, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ROUTE_POINTS route samples from the one nearest the ego onward, with a validity mask."""
        box = self._route_index.within_box(position, LANE_RADIUS)
        dist = np.linalg.norm(self.route_xy[box] - position, axis=1)
        if len(box) and dist.min() <= LANE_RADIUS:  # then the nearest sample is in the box
            i = int(box[np.argmin(dist)])
        else:
            i = int(np.argmin(np.linalg.norm(self.route_xy - position, axis=1)))
        pts = self.route_xy[i:i + ROUTE_POINTS]
        out = np.zeros((ROUTE_POINTS, 2), np.float32)
        mask = np.zeros(ROUTE_POINTS, np.float32)
        out[:len(pts)] = pts
        mask[:len(pts)] = 1.0
        return out, mask


class _PointIndex:
    """Points sorted by x, to find those near a centre without measuring the distance to all of them."""

    def __init__(self, xy: np.ndarray) -> None:
        self.xy = xy
        self.order = np.argsort(xy[:, 0], kind="stable")
        self.x = xy[self.order, 0]

    def within_box(self, center: np.ndarray, half: float) -> np.ndarray:
        """Indices, ascending, of a superset of the points within `half` of `center` (a 1 m wider box)."""
        lo, hi = np.searchsorted(self.x, [center[0] - half - 1.0, center[0] + half + 1.0])
        idx = self.order[lo:hi]
        return np.sort(idx[np.abs(self.xy[idx, 1] - center[1]) <= half + 1.0])


VEHICLE_COLUMNS = ("x", "y", "heading", "vx", "vy", "length", "width")  # rows of `scene_vehicles`


def scene_vehicles(vehicles, ego) -> tuple[np.ndarray, np.ndarray]:
    """Identity keys (n,) and VEHICLE_COLUMNS rows (n, 7, float64) of every highway-env vehicle but the ego.

    The velocity is highway-env's own `Vehicle.velocity`, speed times (cos, sin) of the heading, computed for
    all vehicles at once (numpy's array and scalar cos/sin agree bit for bit here)."""
    others = [v for v in vehicles if v is not ego]
    keys = np.array([id(v) for v in others], dtype=np.int64)
    rows = np.empty((len(others), len(VEHICLE_COLUMNS)))
    if others:
        heading = np.array([v.heading for v in others], dtype=np.float64)
        speed = np.array([v.speed for v in others], dtype=np.float64)
        rows[:, :2] = [v.position for v in others]
        rows[:, 2] = heading
        rows[:, 3] = speed * np.cos(heading)
        rows[:, 4] = speed * np.sin(heading)
        rows[:, 5] = [v.LENGTH for v in others]
        rows[:, 6] = [v.WIDTH for v in others]
    return keys, rows


class AgentTracker:
    """Keeps each NPC's last AGENT_HISTORY states, keyed by identity (intersection adds and removes cars)."""

    def __init__(self) -> None:
        self.ids: dict[int, int] = {}
        self.history: dict[int, deque] = {}
        self.next_id = 0

    def update(self, keys: np.ndarray, rows: np.ndarray) -> None:
        """One frame of `scene_vehicles`."""
        keys = keys.tolist()
        for key, row in zip(keys, rows):
            if key not in self.ids:
                self.ids[key] = self.next_id
                self.next_id += 1
                self.history[key] = deque(maxlen=AGENT_HISTORY)
            self.history[key].appendleft(row)
        seen = set(keys)
        for key in list(self.history):
            if key not in seen:  # removed from the road; CPython may reuse its id() for a new car
                del self.history[key]
                del self.ids[key]

    def nearest(self, center: np.ndarray) -> dict[str, np.ndarray]:
        keys = list(self.history)
        now = np.array([self.history[k][0][:2] for k in keys]).reshape(-1, 2)
        dist = np.hypot(now[:, 0] - center[0], now[:, 1] - center[1])
        order = [keys[i] for i in np.argsort(dist, kind="stable") if dist[i] <= AGENT_RADIUS]
        out = {
            "agents": np.zeros((N_AGENTS, AGENT_HISTORY, len(AGENT_FEATURES)), np.float32),
            "mask": np.zeros((N_AGENTS, AGENT_HISTORY), np.float32),
            "id": np.full((N_AGENTS,), -1, np.int64),
        }
        for slot, key in enumerate(order[:N_AGENTS]):
            hist = np.array(self.history[key], dtype=np.float32)
            out["agents"][slot, :len(hist)] = hist
            out["mask"][slot, :len(hist)] = 1.0
            out["id"][slot] = self.ids[key]
        return out


def ego_state(ego, prev: np.ndarray | None, dt: float) -> np.ndarray:
    """STATE_NAMES of the ego; acceleration and yaw rate are backward differences (zero on the first frame)."""
    vx, vy = ego.velocity
    ax = ay = yaw_rate = 0.0
    if prev is not None:
        ax, ay = (vx - prev[3]) / dt, (vy - prev[4]) / dt
        yaw_rate = float(wrap_angle(ego.heading - prev[2])) / dt
    return np.array([ego.position[0], ego.position[1], wrap_angle(ego.heading), vx, vy, ego.speed,
                     ax, ay, yaw_rate, ego.LENGTH, ego.WIDTH], dtype=np.float32)


def navigation_command(env, target_lane_id: int | None) -> int:
    """High-level command from the route (COMMANDS); lane-change commands come from the planned lane."""
    ego = env.vehicle
    if target_lane_id is not None and target_lane_id != ego.lane_index[2]:
        return COMMANDS.index("change_lane_left" if target_lane_id < ego.lane_index[2] else "change_lane_right")
    route = env.route
    edge = ego.lane_index[:2]
    if edge == env.goal.edge or edge not in route:
        return COMMANDS.index("follow_lane")
    ahead = route[route.index(edge):]
    branches = any(len(env.road.network.graph.get(a, {})) > 1 for a, _ in ahead[1:])
    lane = env.road.network.get_lane(ego.lane_index)
    dist = lane.length - lane.local_coordinates(ego.position)[0]
    dist += sum(env.road.network.get_lane((a, b, 0)).length for a, b in ahead[1:-1])
    if not branches or dist > COMMAND_HORIZON:
        return COMMANDS.index("follow_lane")
    start = env.road.network.get_lane((*route[0], 0))
    goal_lane = env.road.network.get_lane((*env.goal.edge, 0))
    turn = float(wrap_angle(goal_lane.heading_at(goal_lane.length) - start.heading_at(start.length)))
    if turn > np.pi / 4:
        return COMMANDS.index("right")  # y points down: a positive heading change turns right
    if turn < -np.pi / 4:
        return COMMANDS.index("left")
    return COMMANDS.index("straight")
