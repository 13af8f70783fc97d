"""Privileged rule-based expert for the ilkit driving scenarios, driven by physical (acc, steer) commands.

- Lateral: follows the centreline of its planned lane and then the route's lanes, with a rate-limited
  lateral-speed command so lane changes stay comfortable; curvature ahead caps the desired speed.
- Longitudinal: IDM towards the desired speed behind the nearest vehicle along the ego's path.
- Lane changes (multi-lane roads): MOBIL-like incentive and safety test with privileged NPC intentions.
- Conflicts (urban and merge): every NPC is predicted along its known route at constant speed; a few IDM
  speed profiles of the ego (free, speed-capped, stop at the next yield line, braking) are rolled out
  along its path and the most progressive one without predicted contact over HORIZON is executed.
  Stopping inside a conflict zone is never conflict-free, so a committed ego keeps going.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import StraightLane

from ilkit.collectors.highway.ego import ACCELERATION_RANGE, STEERING_RANGE
from ilkit.collectors.highway.env import DrivingEnv

LaneIndex = tuple[str, str, int]

DT = 0.25  # s, prediction step
HORIZON = 6.0  # s
TIMES = np.arange(1, int(HORIZON / DT) + 1) * DT
PATH_STEP = 1.0  # m between ego path samples
DISC_OFFSETS = np.array([-1.0, 0.0, 1.0]) / 3.0  # disc centres along a vehicle, in vehicle lengths
LAT_ACC_MAX = 2.5  # m/s², caps the speed in curves
CURVE_DECEL = 2.0  # m/s², comfortable braking towards a curve
LAT_SPEED_MAX = 1.0  # m/s, lateral speed command towards the planned lane
LAT_SPEED_RATE = 1.5  # m/s² of change of that command
KP_LATERAL = 1.0 / 0.6  # 1/s
KP_HEADING = 1.0 / 0.25  # 1/s


@dataclass(frozen=True)
class _Params:
    a_max: float  # IDM maximum acceleration, m/s²
    b: float  # IDM comfortable deceleration, m/s²
    headway: float  # s
    s0: float  # m, jam distance
    lane_changes: bool
    conflicts: bool


_PARAMS = {
    "highway": _Params(1.5, 3.0, 1.5, 5.0, lane_changes=True, conflicts=False),
    "merge": _Params(1.5, 3.0, 1.5, 5.0, lane_changes=True, conflicts=True),
    "roundabout": _Params(2.0, 3.0, 1.2, 3.0, lane_changes=False, conflicts=True),
    "intersection": _Params(2.0, 3.0, 1.2, 3.0, lane_changes=False, conflicts=True),
}


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class _Lanes:
    """Vectorised centreline samples of a static road network (curved lanes cached densely)."""

    DENSE_STEP = 0.5

    def __init__(self, network) -> None:
        self.network = network
        self._dense: dict[LaneIndex, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def sample(self, index: LaneIndex, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 2) and headings (n,) at arc lengths s, extrapolated straight past either end."""
        lane = self.network.get_lane(index)
        if type(lane) is StraightLane:
            return lane.start + s[:, None] * lane.direction, np.full(len(s), lane.heading)
        if index not in self._dense:
            grid = np.arange(0.0, lane.length + self.DENSE_STEP, self.DENSE_STEP)
            grid[-1] = lane.length
            xy = np.array([lane.position(g, 0.0) for g in grid])
            psi = np.unwrap([lane.heading_at(g) for g in grid])
            self._dense[index] = (grid, xy, psi)
        grid, xy, psi = self._dense[index]
        sc = np.clip(s, 0.0, grid[-1])
        h = np.interp(sc, grid, psi)
        out = np.stack([np.interp(sc, grid, xy[:, 0]), np.interp(sc, grid, xy[:, 1])], -1)
        out += (s - sc)[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
        return out, h

    def successor(self, index: LaneIndex, route: list) -> LaneIndex | None:
        """The lane after `index`: along `route` where it says, else the only (or straightest) road."""
        a, b, i = index
        outs = self.network.graph.get(b, {})
        if not outs:
            return None
        nxt = next((e[1] for e in route if e[0] == b and e[1] in outs), None)
        if nxt is None:
            lane = self.network.get_lane(index)
            end_heading = lane.heading_at(lane.length)
            nxt = min(outs, key=lambda c: abs(_wrap(outs[c][0].heading_at(0.0) - end_heading)))
        if len(outs[nxt]) == len(self.network.graph[a][b]):
            return b, nxt, i
        end = self.network.get_lane(index).position(self.network.get_lane(index).length, 0.0)
        return b, nxt, int(np.argmin([ln.distance(end) for ln in outs[nxt]]))

    def trace(self, index: LaneIndex, s0: float, length: float, route: list) -> list[tuple[LaneIndex, float]]:
        """Lanes covering `length` metres from arc length s0 of `index`: (lane, path arc length at its s=0)."""
        segs = [(index, -s0)]
        covered = self.network.get_lane(index).length - s0
        while covered < length:
            nxt = self.successor(segs[-1][0], route)
            if nxt is None:
                break
            segs.append((nxt, covered))
            covered += self.network.get_lane(nxt).length
        return segs

    def along(self, segs: list[tuple[LaneIndex, float]], u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and headings at path arc lengths u over the traced lanes."""
        xy, psi = np.empty((len(u), 2)), np.empty(len(u))
        starts = np.array([off for _, off in segs])
        which = np.clip(np.searchsorted(starts, u, side="right") - 1, 0, len(segs) - 1)
        for k, (index, off) in enumerate(segs):
            m = which == k
            if m.any():
                xy[m], psi[m] = self.sample(index, u[m] - off)
        return xy, psi


@dataclass
class _Agent:
    xy: np.ndarray  # (K, 2) predicted centres at TIMES
    psi: np.ndarray  # (K,)
    length: float
    width: float


def _discs(xy: np.ndarray, psi: np.ndarray, length: float) -> np.ndarray:
    """(..., 3, 2) disc centres covering a vehicle box."""
    fwd = np.stack([np.cos(psi), np.sin(psi)], -1)
    return xy[..., None, :] + DISC_OFFSETS[:, None] * length * fwd[..., None, :]


def _disc_radius(length: float, width: float) -> float:
    return float(np.hypot(length / 6.0, width / 2.0))


class Expert:
    name: str = "ilkit-privileged-expert"
    version: str = "1"

    def __init__(self) -> None:
        self.planned_lane_id: int | None = None

    def reset(self, env: DrivingEnv) -> None:
        sim = env.sim
        self.params = _PARAMS[env.scenario]
        self.lanes = _Lanes(sim.road.network)
        self.route = [(a, b) for a, b in sim.route]
        self.lane: LaneIndex = sim.vehicle.lane_index
        self.lat_cmd = 0.0
        self.lane_change_timer = 0.0
        self.dt = env.dt
        self.planned_lane_id = self.lane[2]

    # ---- lanes and path -------------------------------------------------------------------------
    def _advance_lane(self, ego) -> None:
        lane = self.lanes.network.get_lane(self.lane)
        while lane.local_coordinates(ego.position)[0] >= lane.length:
            nxt = self.lanes.successor(self.lane, self.route)
            if nxt is None:
                return
            self.lane = nxt
            lane = self.lanes.network.get_lane(nxt)

    def _path(self, index: LaneIndex, ego, length: float) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
        s0 = self.lanes.network.get_lane(index).local_coordinates(ego.position)[0]
        segs = self.lanes.trace(index, s0, length, self.route)
        s = np.arange(0.0, length, PATH_STEP)
        xy, psi = self.lanes.along(segs, s)
        return segs, s, xy, psi

    # ---- control --------------------------------------------------------------------------------
    def _steer(self, ego, xy: np.ndarray, psi: np.ndarray) -> float:
        v = max(ego.speed, 1.0)
        d = ego.position - xy[0]
        lat_err = -np.sin(psi[0]) * d[0] + np.cos(psi[0]) * d[1]
        target = float(np.clip(-KP_LATERAL * lat_err, -LAT_SPEED_MAX, LAT_SPEED_MAX))
        step = LAT_SPEED_RATE * self.dt
        self.lat_cmd = float(np.clip(target, self.lat_cmd - step, self.lat_cmd + step))
        k = min(int(round(v * 0.1 / PATH_STEP)), len(psi) - 1)
        heading_ref = psi[k] + np.arcsin(np.clip(self.lat_cmd / v, -1, 1))
        rate = KP_HEADING * _wrap(heading_ref - ego.heading)
        slip = np.arcsin(np.clip(ego.LENGTH / 2 / v * rate, -1, 1))
        return float(np.arctan(2 * np.tan(slip)))

    def _desired_speed(self, ego, s: np.ndarray, psi: np.ndarray) -> float:
        limit = self.lanes.network.get_lane(self.lane).speed_limit or 20.0
        curvature = np.abs(np.gradient(np.unwrap(psi), s)) + 1e-6
        v_curve = np.sqrt(LAT_ACC_MAX / curvature)
        dist = np.maximum(s - ego.LENGTH / 2, 0.0)
        return float(min(limit, np.min(np.sqrt(v_curve ** 2 + 2 * CURVE_DECEL * dist))))

    def _idm(self, v: np.ndarray | float, v0: float, gap, v_lead) -> np.ndarray:
        p = self.params
        acc = p.a_max * (1 - (np.asarray(v) / max(v0, 0.1)) ** 4)
        if gap is not None:
            dv = v - v_lead
            s_star = p.s0 + np.maximum(v * p.headway + v * dv / (2 * np.sqrt(p.a_max * p.b)), 0.0)
            acc = acc - p.a_max * (s_star / np.maximum(gap, 0.5)) ** 2
        return acc

    # ---- scene ----------------------------------------------------------------------------------
    def _on_path(self, ego, others, xy: np.ndarray, psi: np.ndarray, s: np.ndarray) -> list[tuple[float, object]]:
        """(bumper gap along the path, vehicle) of vehicles on the path ahead and heading along it."""
        out = []
        for o in others:
            d = o.position - xy
            k = int(np.argmin(np.einsum("ij,ij->i", d, d)))
            if k == len(s) - 1 or (k == 0 and np.dot(d[0], [np.cos(psi[0]), np.sin(psi[0])]) < 0):
                continue
            lat = -np.sin(psi[k]) * d[k, 0] + np.cos(psi[k]) * d[k, 1]
            if abs(lat) > (ego.WIDTH + o.WIDTH) / 2 + 0.3 or abs(_wrap(o.heading - psi[k])) > np.pi / 3:
                continue
            gap = s[k] + np.cos(psi[k]) * d[k, 0] + np.sin(psi[k]) * d[k, 1] - (ego.LENGTH + o.LENGTH) / 2
            out.append((float(gap), o))
        return sorted(out, key=lambda g: g[0])

    def _is_follower(self, ego, o) -> bool:
        lane = self.lanes.network.get_lane(self.lane)
        s_e = lane.local_coordinates(ego.position)[0]
        s_o, r_o = lane.local_coordinates(o.position)
        return bool(-40.0 < s_o - s_e < 0.0 and abs(r_o) < (ego.WIDTH + o.WIDTH) / 2 + 0.3
                    and abs(_wrap(o.heading - lane.heading_at(s_o))) < np.pi / 6)

    def _predict(self, o) -> _Agent:
        index = getattr(o, "target_lane_index", None) or o.lane_index
        lane = self.lanes.network.get_lane(index)
        s0, r0 = lane.local_coordinates(o.position)
        v = max(o.speed, 0.0)
        segs = self.lanes.trace(index, 0.0, s0 + v * HORIZON + 1.0, list(getattr(o, "route", None) or []))
        xy, psi = self.lanes.along(segs, s0 + v * TIMES)
        r = r0 * np.exp(-TIMES / 1.0)
        xy = xy + r[:, None] * np.stack([-np.sin(psi), np.cos(psi)], -1)
        return _Agent(xy, psi, o.LENGTH, o.WIDTH)

    def _yield_distance(self, segs: list) -> float | None:
        """Path arc length of the end of the first lane ending at a junction node (merge or split)."""
        graph = self.lanes.network.graph
        for index, off in segs:
            end = off + self.lanes.network.get_lane(index).length
            node = index[1]
            in_degree = sum(node in outs for outs in graph.values())
            if end > 0 and (in_degree > 1 or len(graph.get(node, {})) > 1):
                return end
        return None

    # ---- profiles -------------------------------------------------------------------------------
    def _rollouts(self, ego, v_des: float, leader, stop_at: float | None):
        """Ego arc lengths (C, K) and first accelerations (C,) of the candidate speed profiles."""
        caps = [self.params.a_max, 0.0, None, -2.0, -4.0, -6.0]
        v = np.full(len(caps), ego.speed)
        pos = np.zeros(len(caps))
        cap = np.array([c if c is not None else self.params.a_max for c in caps])
        is_stop = np.array([c is None for c in caps])
        first = None
        out = np.empty((len(caps), len(TIMES)))
        h = DT / 2  # integration step
        for k in range(2 * len(TIMES)):
            t = k * h
            gap = np.full(len(caps), np.inf)
            v_lead = np.zeros(len(caps))
            if leader is not None:
                gap = leader[0] + leader[1] * t - pos
                v_lead[:] = leader[1]
            if stop_at is not None:
                sgap = stop_at - ego.LENGTH / 2 - 1.0 - pos
                use = is_stop & (sgap < gap)
                gap = np.where(use, sgap, gap)
                v_lead = np.where(use, 0.0, v_lead)
            acc = np.clip(np.minimum(self._idm(v, v_des, gap, v_lead), cap), *ACCELERATION_RANGE)
            if first is None:
                first = acc
            v_new = np.maximum(v + acc * h, 0.0)
            pos = pos + (v + v_new) / 2 * h
            v = v_new
            if k % 2:
                out[:, k // 2] = pos
        valid = ~is_stop | (stop_at is not None and stop_at - ego.LENGTH / 2 - 1.0 > -0.5)
        return out, first, valid

    def _choose(self, ego, s_prof: np.ndarray, valid: np.ndarray, s: np.ndarray, xy, psi, agents) -> int:
        if not agents:
            return 0
        px = np.interp(s_prof, s, xy[:, 0])
        py = np.interp(s_prof, s, xy[:, 1])
        ph = np.interp(s_prof, s, np.unwrap(psi))
        ego_d = _discs(np.stack([px, py], -1), ph, ego.LENGTH)  # (C, K, 3, 2)
        r_e = _disc_radius(ego.LENGTH, ego.WIDTH)
        margin = 0.4 + 0.1 * TIMES  # (K,)
        first_hit = np.full(len(s_prof), np.inf)
        for a in agents:
            ad = _discs(a.xy, a.psi, a.length)  # (K, 3, 2)
            diff = ego_d[:, :, :, None, :] - ad[None, :, None, :, :]
            dist = np.sqrt((diff ** 2).sum(-1)).min((-1, -2))  # (C, K)
            hit = dist < r_e + _disc_radius(a.length, a.width) + margin
            t_hit = np.where(hit.any(1), TIMES[np.argmax(hit, 1)], np.inf)
            first_hit = np.minimum(first_hit, t_hit)
        free = np.flatnonzero((first_hit == np.inf) & valid)
        if len(free):
            return int(free[0])
        cand = np.where(valid, first_hit, -1.0)
        return int(np.argmax(cand))

    # ---- lane changes ---------------------------------------------------------------------------
    def _lane_change(self, ego, others, v_des: float) -> None:
        net = self.lanes.network
        a, b, i = self.lane
        lane = net.get_lane(self.lane)
        if abs(lane.local_coordinates(ego.position)[1]) > 0.5 or self.lane_change_timer > 0:
            return

        def accel(index: LaneIndex) -> tuple[float, float]:
            _, s, xy, psi = self._path(index, ego, 150.0)
            near = self._on_path(ego, others, xy, psi, s)
            if near:
                return float(self._idm(ego.speed, v_des, near[0][0], near[0][1].speed)), near[0][0]
            return float(self._idm(ego.speed, v_des, None, None)), np.inf

        a_now, _ = accel(self.lane)
        best, best_gain = None, 0.4
        for j in (i - 1, i + 1):
            if not 0 <= j < len(net.graph[a][b]) or net.get_lane((a, b, j)).forbidden:
                continue
            target = net.get_lane((a, b, j))
            s_e = target.local_coordinates(ego.position)[0]
            if not self._gap_safe(ego, others, target, (a, b, j), s_e):
                continue
            a_new, gap = accel((a, b, j))
            gain = a_new - a_now + (0.1 if j > i else 0.0)
            if gap > 15.0 and gain > best_gain:
                best, best_gain = (a, b, j), gain
        if best is not None:
            self.lane = best
            self.lane_change_timer = 4.0

    def _gap_safe(self, ego, others, target, index: LaneIndex, s_e: float) -> bool:
        for o in others:
            s_o, r_o = target.local_coordinates(o.position)
            heads_there = o.lane_index == index or getattr(o, "target_lane_index", None) == index
            if not heads_there and abs(r_o) > 3.0:
                continue
            gap = s_o - s_e
            if -ego.LENGTH - 1.0 < gap < ego.LENGTH + 1.0:
                return False
            if gap < 0:  # follower: it must not brake harder than b for us
                g = -gap - (ego.LENGTH + o.LENGTH) / 2
                if self._idm(o.speed, max(o.target_speed if hasattr(o, "target_speed") else o.speed, 1.0),
                             g, ego.speed) < -2.0:
                    return False
            elif gap - (ego.LENGTH + o.LENGTH) / 2 < max(8.0, 0.8 * ego.speed) or o.speed < ego.speed - 8:
                return False
        return True

    # ---- main -----------------------------------------------------------------------------------
    def act(self, env: DrivingEnv) -> np.ndarray:
        sim = env.sim
        ego = sim.vehicle
        self._advance_lane(ego)
        self.lane_change_timer = max(self.lane_change_timer - self.dt, 0.0)
        length = max(50.0, ego.speed * HORIZON + 30.0)
        radius = length + 20.0
        others = [o for o in list(sim.road.vehicles) + list(sim.road.objects)
                  if o is not ego and np.linalg.norm(o.position - ego.position) < radius]
        segs, s, xy, psi = self._path(self.lane, ego, length)
        v_des = self._desired_speed(ego, s, psi)
        if self.params.lane_changes:
            self._lane_change(ego, others, v_des)
            segs, s, xy, psi = self._path(self.lane, ego, length)
        steer = self._steer(ego, xy, psi)

        near = self._on_path(ego, others, xy, psi, s)
        if ego.lane_index != self.lane:
            _, s2, xy2, psi2 = self._path(ego.lane_index, ego, length)
            near = sorted(near + self._on_path(ego, others, xy2, psi2, s2), key=lambda g: g[0])
        leader = (near[0][0], max(near[0][1].speed, 0.0)) if near else None
        if self.params.conflicts:
            on_path = {id(o) for _, o in near}
            agents = [self._predict(o) for o in sim.road.vehicles
                      if o is not ego and id(o) not in on_path and not self._is_follower(ego, o)
                      and np.linalg.norm(o.position - ego.position) < radius]
            prof, first, valid = self._rollouts(ego, v_des, leader, self._yield_distance(segs))
            acc = float(first[self._choose(ego, prof, valid, s, xy, psi, agents)])
        else:
            acc = float(self._idm(ego.speed, v_des, *(leader if leader else (None, None))))
        self.planned_lane_id = self.lane[2]
        return np.array([np.clip(acc, *ACCELERATION_RANGE), np.clip(steer, *STEERING_RANGE)], np.float32)
