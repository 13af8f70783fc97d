"""Privileged rule-based expert for the ilkit driving scenarios, driven by physical (acc, steer) commands.

- Lateral: follows the centreline of its planned lane and then the route's lanes, with a rate-limited
  lateral-speed command so lane changes stay comfortable; curvature ahead caps the desired speed.
- Longitudinal: IDM towards the desired speed behind the nearest vehicle along the ego's path.
- Lane changes (multi-lane roads): MOBIL-like incentive and safety test with privileged NPC intentions.
- Conflicts (urban and merge): every NPC is predicted along its known route, at constant speed and
  accelerating to its target speed, queueing behind stopped vehicles on its route; crashed NPCs stay put
  and NPCs that highway-env's regulation (`road/regulation.py`) holds for the ego are predicted to stop.
  A few IDM speed profiles of the ego (free, hold speed, stop at the junction entry, braking) are rolled
  out along its path and the most progressive one without predicted contact over HORIZON is executed;
  if none is contact-free, the one with the smallest time-discounted clearance shortfall.
- Static NPCs (single-lane scenarios): crashed NPCs, and NPCs stopped behind them (highway-env's own
  front-vehicle search), are predicted exactly where they are. If static NPCs ahead overlap the path, it
  is shifted laterally by up to 1.5 m where an exact box check clears them all by WRECK_CLEARANCE; the
  conflict check then ignores their predicted positions that stay where the box check covers them.
- Junctions: before the entry only profiles that stop before it, clear the junction or still move
  briskly are allowed, so the ego never creeps in and ends up slow inside the conflict zone; past the
  entry it no longer considers stopping at it.
- Simulated go (intersection, since version 4): while the ego holds back before a junction, every
  VERIFY_EVERY steps it steps an exact copy of the simulator (same random state, so the same spawns and NPC
  reactions) with the ego going (free IDM behind leaders); if the copy takes the ego through the junction
  with no collision and clearances kept, the ego executes that same go, which then reproduces the copy.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from highway_env.road.lane import StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.kinematics import Vehicle

from ilkit.collectors.highway.ego import ACCELERATION_RANGE, STEERING_RANGE, to_normalized
from ilkit.collectors.highway.env import DrivingEnv
from ilkit.collectors.highway.risk import box_corners, box_distance

LaneIndex = tuple[str, str, int]

DT = 0.25  # s, prediction step
HORIZON = 6.0  # s
TIMES = np.arange(1, int(HORIZON / DT) + 1) * DT
SHIFTS = np.arange(-2, 4) * DT  # s, NPC time offsets checked against the ego: a post-encroachment margin
STOPPED_SPEED = 1.0  # m/s; NPCs queue behind vehicles slower than this
QUEUE_LATERAL = 2.5  # m, how far off an NPC's lane centre a stopped vehicle still holds it up
QUEUE_GAP = 1.0  # m, the least bumper gap at which an NPC stops behind a stopped vehicle
YIELD_CREEP = 2.0  # m a yielding NPC may move between two regulation periods
NPC_DECEL_MAX = 6.0  # m/s², highway-env's IDM acceleration bound
STOP = 2  # index of the stop-at-yield-line profile
STOP_MARGIN = 1.0  # m between the ego's front and a yield line when stopped
STOP_DECEL = 2.5  # m/s², the braking with which the ego stops at a junction entry
COMMIT_SPEED = 4.0  # m/s, the least end speed of a profile that enters a junction without clearing it
DISCOUNT = 0.5  # m/s, how much a predicted clearance shortfall is forgiven per second ahead
PATH_STEP = 1.0  # m between ego path samples
DISC_OFFSETS = np.array([-3.0, -1.0, 1.0, 3.0]) / 8.0  # disc centres along a vehicle, in vehicle lengths
SMOOTH_BASE = 8  # m (integer) of path centreline smoothing
CURVE_BASE = 10  # m (integer) over which path curvature is averaged; lane joints have heading kinks
OVERSPEED_DECEL = 2.0  # m/s², IDM's free-road term when faster than desired (merge starts at 30 in a 20 zone)
CURVE_DECEL = 2.0  # m/s², comfortable braking towards a curve
KP_LATERAL = 1.0 / 0.6  # 1/s
KP_HEADING = 1.0 / 0.25  # 1/s
WRECK_OFFSETS = (0.0,) + tuple(x for k in range(1, 7) for x in (-0.25 * k, 0.25 * k))  # m, path shifts tried
STUCK_GAP = 15.0  # m, centre distance within which an NPC stopped behind a stuck vehicle counts as stuck
WRECK_STILL = 0.3  # m; predicted positions of a passed static this close to where it is are left out
WRECK_RANGE = 40.0  # m of path ahead checked for static NPCs
WRECK_CLEARANCE = 0.5  # m, the least exact box clearance to a static NPC that a shifted path must keep
VERIFY_EVERY = 5  # steps between simulated tries of going while the ego holds back before a junction
GO_HORIZON = 8.0  # s within which a simulated go must take the ego's rear past the junction exit
GO_CLEARANCE = 1.0  # m, the least box clearance to every moving vehicle throughout a simulated go


@dataclass(frozen=True)
class _Params:
    a_max: float  # IDM maximum acceleration, m/s²
    b: float  # IDM comfortable deceleration, m/s²
    headway: float  # s
    s0: float  # m, jam distance
    lat_acc: float  # m/s², caps the speed in curves
    lat_speed: float  # m/s, maximum lateral speed command towards the planned lane
    lat_rate: float  # m/s², maximum rate of change of that command
    lane_changes: bool
    conflicts: bool
    simulated_go: bool = False  # try held-back junction entries in a copy of the simulator (`_simulated_go`)


_PARAMS = {
    "highway": _Params(1.5, 3.0, 1.5, 5.0, 2.5, 1.0, 1.5, lane_changes=True, conflicts=False),
    "merge": _Params(1.5, 3.0, 1.5, 5.0, 2.5, 1.0, 1.5, lane_changes=True, conflicts=True),
    "roundabout": _Params(3.0, 3.0, 1.2, 3.0, 4.0, 3.0, 10.0, lane_changes=False, conflicts=True),
    "intersection": _Params(3.0, 3.0, 1.2, 3.0, 4.0, 3.0, 10.0, lane_changes=False, conflicts=True,
                            simulated_go=True),
}


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _unwrap(p: np.ndarray) -> np.ndarray:
    """`np.unwrap(p)`, bit for bit, without its general machinery when no step reaches pi (most calls)."""
    if np.all(np.abs(p[1:] - p[:-1]) < np.pi):
        out = p.copy()
        out[1:] += 0.0
        return out
    return np.unwrap(p)


def _pad_edge(a: np.ndarray, w: int) -> np.ndarray:
    """`np.pad(a, ((w, w), ...), mode="edge")` along the first axis."""
    return np.concatenate([np.repeat(a[:1], w, axis=0), a, np.repeat(a[-1:], w, axis=0)])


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
        if len(segs) == 1:
            index, off = segs[0]
            return self.sample(index, u - off)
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
    xy: np.ndarray  # (len(SHIFTS) + K - 1, 2) predicted centres at TIMES[0] + SHIFTS, then TIMES[1:] + SHIFTS[-1]
    psi: np.ndarray  # (K,)
    length: float
    width: float


def _discs(xy: np.ndarray, psi: np.ndarray, length: float) -> np.ndarray:
    """(..., len(DISC_OFFSETS), 2) disc centres covering a vehicle box."""
    fwd = np.stack([np.cos(psi), np.sin(psi)], -1)
    return xy[..., None, :] + DISC_OFFSETS[:, None] * length * fwd[..., None, :]


def _disc_radius(length: float, width: float) -> float:
    return float(np.hypot(length / (2 * len(DISC_OFFSETS)), width / 2.0))


def _too_close(ego, vehicles) -> bool:
    """Whether the ego's box is within GO_CLEARANCE of a moving vehicle's or WRECK_CLEARANCE of a stopped one's."""
    near = [v for v in vehicles if v is not ego and np.linalg.norm(v.position - ego.position) < 15.0]
    if not near:
        return False
    boxes = box_corners(np.array([v.position for v in near]), np.array([v.heading for v in near]),
                        np.array([v.LENGTH for v in near]), np.array([v.WIDTH for v in near]))
    ego_box = box_corners(ego.position[None], np.array([ego.heading]), np.array([ego.LENGTH]), np.array([ego.WIDTH]))[0]
    need = np.array([WRECK_CLEARANCE if abs(v.speed) < STOPPED_SPEED else GO_CLEARANCE for v in near])
    return bool((box_distance(ego_box, boxes) < need).any())


class Expert:
    name: str = "ilkit-privileged-expert"
    version: str = "4"

    def __init__(self) -> None:
        self.planned_lane_id: int | None = None

    def reset(self, env: DrivingEnv) -> None:
        sim = env.sim
        self.params = _PARAMS[env.scenario]
        self.road = sim.road
        self.lanes = _Lanes(sim.road.network)
        self.route = [(a, b) for a, b in sim.route]
        self.lane: LaneIndex = sim.vehicle.lane_index
        self.lat_cmd = 0.0
        self.lane_change_timer = 0.0
        self.dt = env.dt
        self.planned_lane_id = self.lane[2]
        self.offset = 0.0
        self.steps = 0
        self.go_steps = 0  # steps left of a simulated go being executed
        self.simulate = True  # False in the expert's own simulated copies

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
        """Traced lanes, arc lengths, positions and headings of the path from the ego along `index`.

        The centreline is smoothed over SMOOTH_BASE: highway-env's lane joints have position and heading
        kinks (up to ~4 m and ~50 degrees at roundabout exits) that no car can follow."""
        s0 = self.lanes.network.get_lane(index).local_coordinates(ego.position)[0]
        segs = self.lanes.trace(index, s0, length, self.route)
        s = np.arange(0.0, length, PATH_STEP)
        xy, _ = self.lanes.along(segs, s)
        w = SMOOTH_BASE // 2
        kernel = np.ones(2 * w + 1) / (2 * w + 1)
        padded = _pad_edge(xy, w)
        xy = np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(2)], -1)
        d = np.empty_like(xy)  # np.gradient(xy, axis=0)
        d[1:-1] = (xy[2:] - xy[:-2]) / 2.0
        d[0], d[-1] = xy[1] - xy[0], xy[-1] - xy[-2]
        return segs, s, xy, _unwrap(np.arctan2(d[:, 1], d[:, 0]))

    def _wreck_offset(self, ego, others, s: np.ndarray, xy: np.ndarray, psi: np.ndarray) -> tuple[float, list]:
        """Lateral path shift (m) that passes the static NPCs ahead (crashed or stuck behind a wreck, and not
        leading along the path) with WRECK_CLEARANCE of exact box clearance, and the statics it passes: the current
        shift kept while it still does, else the smallest one that does; 0 when none does (the ego waits).

        highway-env freezes crashed vehicles, so wrecks in a junction, and the NPCs queued behind them,
        block it for good; many leave a gap within the lane that a shifted path can use. The conservative
        disc cover of the conflict check cannot see such gaps."""
        statics = [o for o in others if isinstance(o, Vehicle)
                   and np.linalg.norm(o.position - ego.position) < WRECK_RANGE + 10.0 and self._stuck(o, ego)]
        m = s <= WRECK_RANGE
        if not statics or not m.any():
            return 0.0, []
        normal = np.stack([-np.sin(psi[m]), np.cos(psi[m])], -1)
        fwd = np.stack([np.cos(psi[m]), np.sin(psi[m])], -1)
        u = np.arange(-ego.LENGTH / 2, ego.LENGTH / 2 + 1e-6, 0.25)
        w = np.arange(-ego.WIDTH / 2, ego.WIDTH / 2 + 1e-6, 0.25)
        outline = np.concatenate([np.stack([u, np.full_like(u, sg * ego.WIDTH / 2)], -1) for sg in (-1, 1)]
                                 + [np.stack([np.full_like(w, sg * ego.LENGTH / 2), w], -1) for sg in (-1, 1)])

        def clearance(off: float) -> np.ndarray:
            """Exact clearance (0 when overlapping) of each static to the ego's box along the shifted path."""
            centre = xy[m] + off * normal
            pts = (centre[:, None] + outline[None, :, :1] * fwd[:, None] + outline[None, :, 1:] * normal[:, None])
            pts = pts.reshape(-1, 2)
            out = []
            for o in statics:
                c, sn = np.cos(o.heading), np.sin(o.heading)
                d = pts - o.position
                lx, ly = d[:, 0] * c + d[:, 1] * sn, -d[:, 0] * sn + d[:, 1] * c
                ex_ = np.maximum(np.abs(lx) - o.LENGTH / 2, 0.0)
                ey = np.maximum(np.abs(ly) - o.WIDTH / 2, 0.0)
                out.append(float(np.hypot(ex_, ey).min()))
            return np.array(out)

        base = clearance(0.0)
        if (base >= WRECK_CLEARANCE).all():
            return 0.0, []
        candidates = ([self.offset] if self.offset else []) + list(WRECK_OFFSETS[1:])
        for off in candidates:
            cl = clearance(off)
            if (cl >= WRECK_CLEARANCE).all():
                return off, statics
        return 0.0, []

    # ---- control --------------------------------------------------------------------------------
    def _steer(self, ego, xy: np.ndarray, psi: np.ndarray) -> float:
        v = max(ego.speed, 1.0)
        d = ego.position - xy[0]
        lat_err = -np.sin(psi[0]) * d[0] + np.cos(psi[0]) * d[1]
        target = float(min(max(-KP_LATERAL * lat_err, -self.params.lat_speed), self.params.lat_speed))
        step = self.params.lat_rate * self.dt
        self.lat_cmd = float(min(max(target, self.lat_cmd - step), self.lat_cmd + step))
        k = min(int(round(v * 0.1 / PATH_STEP)), len(psi) - 4)
        heading_ref = psi[k] + np.arcsin(np.clip(self.lat_cmd / v, -1, 1))
        feedforward = v * (psi[k + 3] - psi[k]) / (3 * PATH_STEP)
        rate = feedforward + KP_HEADING * _wrap(heading_ref - ego.heading)
        slip = np.arcsin(np.clip(ego.LENGTH / 2 / v * rate, -1, 1))
        return float(np.arctan(2 * np.tan(slip)))

    def _desired_speed(self, ego, s: np.ndarray, psi: np.ndarray) -> float:
        limit = self.lanes.network.get_lane(self.lane).speed_limit or 20.0
        w = CURVE_BASE // 2
        padded = _pad_edge(_unwrap(psi), w)
        curvature = np.abs(padded[2 * w:] - padded[:-2 * w]) / CURVE_BASE + 1e-6
        v_curve = np.sqrt(self.params.lat_acc / curvature)
        dist = np.maximum(s - ego.LENGTH / 2, 0.0)
        return float(min(limit, np.min(np.sqrt(v_curve ** 2 + 2 * CURVE_DECEL * dist))))

    def _idm(self, v: np.ndarray | float, v0: float, gap, v_lead) -> np.ndarray:
        p = self.params
        acc = np.maximum(p.a_max * (1 - (np.asarray(v) / max(v0, 0.1)) ** 4), -OVERSPEED_DECEL)
        if gap is not None:
            dv = v - v_lead
            s_star = p.s0 + np.maximum(v * p.headway + v * dv / (2 * np.sqrt(p.a_max * p.b)), 0.0)
            acc = acc - p.a_max * (s_star / np.maximum(gap, 0.5)) ** 2
        return acc

    # ---- scene ----------------------------------------------------------------------------------
    def _on_path(self, ego, others, xy: np.ndarray, psi: np.ndarray, s: np.ndarray) -> list[tuple[float, object]]:
        """(bumper gap along the path, vehicle) of vehicles on the path ahead and heading along it."""
        if not others:
            return []
        d_all = np.array([o.position for o in others])[:, None, :] - xy[None]
        nearest = np.argmin(np.einsum("nij,nij->ni", d_all, d_all), axis=1)
        d = d_all[np.arange(len(others)), nearest]  # (n, 2) from each vehicle's nearest path sample
        c, sn = np.cos(psi[nearest]), np.sin(psi[nearest])
        lat = -sn * d[:, 0] + c * d[:, 1]
        width = np.array([o.WIDTH for o in others])
        heading = np.array([o.heading for o in others], dtype=np.float64)
        keep = ((nearest != len(s) - 1) & (np.abs(lat) <= (ego.WIDTH + width) / 2 + 0.3)
                & (np.abs(_wrap(heading - psi[nearest])) <= np.pi / 3))
        gap = s[nearest] + c * d[:, 0] + sn * d[:, 1]
        out = []
        for i in np.flatnonzero(keep).tolist():
            o = others[i]
            if nearest[i] == 0 and np.dot(d_all[i, 0], [np.cos(psi[0]), np.sin(psi[0])]) < 0:
                continue
            out.append((float(gap[i] - (ego.LENGTH + o.LENGTH) / 2), o))
        return sorted(out, key=lambda g: g[0])

    def _is_follower(self, ego, o) -> bool:
        lane = self.lanes.network.get_lane(self.lane)
        s_e = lane.local_coordinates(ego.position)[0]
        s_o, r_o = lane.local_coordinates(o.position)
        return bool(-40.0 < s_o - s_e < 0.0 and abs(r_o) < (ego.WIDTH + o.WIDTH) / 2 + 0.3
                    and abs(_wrap(o.heading - lane.heading_at(s_o))) < np.pi / 6)

    def _predict(self, o, stopped: list, ego) -> list[_Agent]:
        """The NPC along its route at constant speed and, if it differs, accelerating to its target speed;
        either way it stops behind the first `stopped` vehicle on its route (IDM queues behind it). Crashed
        NPCs stay where they are.

        An NPC that is yielding and that highway-env's regulation makes yield to the ego is predicted to
        stop: it is held again every regulation period while its path conflicts with the ego's."""
        index = o.lane_index
        target = getattr(o, "target_lane_index", None)
        if target is not None and target[:2] == index[:2]:  # lane change in progress
            index = target
        lane = self.lanes.network.get_lane(index)
        s0, r0 = lane.local_coordinates(o.position)
        v = max(o.speed, 0.0)
        times = np.concatenate([TIMES[0] + SHIFTS, TIMES[1:] + SHIFTS[-1]])
        arcs = [v * times]
        v_target = getattr(o, "target_speed", v)
        if o.crashed or self._stuck(o, ego):  # highway-env freezes crashed vehicles: exactly where they are
            return [_Agent(np.tile(o.position, (len(times), 1)), np.full(len(times), o.heading), o.LENGTH, o.WIDTH)]
        if getattr(o, "is_yielding", False) and RegulatedRoad.respect_priorities(ego, o) is o:
            arcs = [np.minimum(arcs[0], v ** 2 / (2 * NPC_DECEL_MAX) + YIELD_CREEP)]
        elif abs(v_target - v) > 0.5:
            a_max = getattr(o, "COMFORT_ACC_MAX", 3.0)
            acc = float(np.clip(a_max * (1 - (v / max(v_target, 0.1)) ** 4), -NPC_DECEL_MAX, a_max))
            t_end = (v_target - v) / acc
            tc = np.clip(times, None, t_end)
            arcs.append(v * tc + acc * tc ** 2 / 2 + v_target * (times - tc))
        reach = max(arc[-1] for arc in arcs) + 1.0
        segs = self.lanes.trace(index, 0.0, s0 + reach, list(getattr(o, "route", None) or []))
        room = self._room(o, segs, s0, reach, stopped)
        r = r0 * np.exp(-np.maximum(times, 0.0) / 1.0)
        out = []
        for arc in arcs:
            xy, psi = self.lanes.along(segs, s0 + np.minimum(arc, room))
            xy = xy + r[:, None] * np.stack([-np.sin(psi), np.cos(psi)], -1)
            out.append(_Agent(xy, psi, o.LENGTH, o.WIDTH))
        return out

    def _stuck(self, o, ego, depth: int = 3) -> bool:
        """Whether the NPC is stopped for good: crashed, or stopped behind (highway-env's own front-vehicle
        search, which its IDM brakes for) a vehicle stopped for good. Single-lane scenarios only: there
        NPCs cannot change lanes around it."""
        if o.crashed:
            return True
        if self.params.lane_changes or depth == 0 or abs(o.speed) >= STOPPED_SPEED or not hasattr(o, "route"):
            return False
        front, _ = self.road.neighbour_vehicles(o, o.lane_index)
        if front is None or front is ego or np.linalg.norm(front.position - o.position) > STUCK_GAP:
            return False
        return self._stuck(front, ego, depth - 1)

    def _room(self, o, segs: list, s0: float, reach: float, stopped: list) -> float:
        """How far the NPC can move along its traced lanes before it reaches a stopped vehicle on them."""
        others = [b for b in stopped if b is not o]
        if not others:
            return np.inf
        u = s0 + np.arange(0.0, reach + PATH_STEP, PATH_STEP)
        xy, psi = self.lanes.along(segs, u)
        room = np.inf
        for b in others:
            d = b.position - xy
            k = int(np.argmin(np.einsum("ij,ij->i", d, d)))
            lat = -np.sin(psi[k]) * d[k, 0] + np.cos(psi[k]) * d[k, 1]
            if 0 < k < len(u) - 1 and abs(lat) < QUEUE_LATERAL:
                room = min(room, u[k] - s0 - (o.LENGTH + b.LENGTH) / 2 - QUEUE_GAP)
        return max(room, 0.0)

    def _junction(self, segs: list) -> tuple[float, float] | None:
        """Path arc lengths where the ego enters and leaves the next junction (a node that merges or splits
        lanes; it is left at the end of the lane that starts there).

        None on multi-lane roads (no yielding there) and once inside a junction (no stopping there)."""
        if self.params.lane_changes:
            return None
        graph = self.lanes.network.graph

        def junction(node: str) -> bool:
            return sum(node in outs for outs in graph.values()) > 1 or len(graph.get(node, {})) > 1

        for k, (index, off) in enumerate(segs):
            if junction(index[0]):
                return None
            end = off + self.lanes.network.get_lane(index).length
            if end > 0 and junction(index[1]):
                if k + 1 == len(segs):
                    return end, np.inf
                nxt, nxt_off = segs[k + 1]
                return end, nxt_off + self.lanes.network.get_lane(nxt).length
        return None

    @staticmethod
    def _unpin(a: _Agent, o) -> _Agent:
        """The prediction without the samples where a passed static NPC is still (nearly) where it is now:
        the shifted path clears those by the exact box check, which the disc cover overestimates."""
        still = np.linalg.norm(a.xy - o.position, axis=1) < WRECK_STILL
        return _Agent(np.where(still[:, None], 1e6, a.xy), a.psi, a.length, a.width)

    # ---- profiles -------------------------------------------------------------------------------
    def _rollouts(self, ego, v_des: float, leader, junction: tuple[float, float] | None):
        """Ego arc lengths (C, K) at TIMES, first accelerations (C,) and validity of the candidate profiles.

        Candidates: IDM capped at a_max, 0 (hold speed), a stop at the junction entry (IDM until braking at
        STOP_DECEL is needed, so the ego arrives late and keeps the option to go), and IDM capped at -2, -4,
        -6 m/s². While the ego's front is before the entry, a profile is valid only if it stops before the
        entry, clears the junction within HORIZON or is still moving briskly at its end: creeping into a
        junction would leave the ego slow inside the conflict zone. Past the entry, stopping there is not."""
        caps = np.array([self.params.a_max, 0.0, self.params.a_max, -2.0, -4.0, -6.0])
        is_stop = np.arange(len(caps)) == STOP
        entry = None if junction is None else junction[0] - ego.LENGTH / 2  # ego front to the entry
        v = np.full(len(caps), ego.speed)
        pos = np.zeros(len(caps))
        first = None
        out = np.empty((len(caps), len(TIMES)))
        h = DT / 2  # integration step
        for k in range(2 * len(TIMES)):
            if leader is None:
                acc = self._idm(v, v_des, None, None)
            else:
                acc = self._idm(v, v_des, leader[0] + leader[1] * k * h - pos, leader[1])
            acc = np.minimum(acc, caps)
            if entry is not None:
                room = entry - STOP_MARGIN - pos
                brake = np.where(room > 0.1, -v ** 2 / (2 * np.maximum(room, 0.1)), -v / h)
                acc = np.where(is_stop & (brake <= -STOP_DECEL), np.minimum(acc, brake), acc)
            acc = np.clip(acc, *ACCELERATION_RANGE)
            if first is None:
                first = acc
            v_new = np.maximum(v + acc * h, 0.0)
            pos = pos + (v + v_new) / 2 * h
            v = v_new
            if k % 2:
                out[:, k // 2] = pos
        if entry is None or entry < 0:
            return out, first, ~is_stop
        valid = (pos <= entry) | (pos >= junction[1] + ego.LENGTH / 2) | (v >= COMMIT_SPEED)
        return out, first, valid if valid.any() else ~is_stop

    def _choose(self, ego, s_prof: np.ndarray, valid: np.ndarray, s: np.ndarray, xy, psi, agents) -> int:
        """The first valid candidate without predicted contact, else the valid one whose clearance
        shortfall, discounted by how far ahead it occurs, is smallest."""
        if not agents:
            return int(np.flatnonzero(valid)[0])
        px = np.interp(s_prof, s, xy[:, 0])
        py = np.interp(s_prof, s, xy[:, 1])
        ph = np.interp(s_prof, s, np.unwrap(psi))
        ego_d = _discs(np.stack([px, py], -1), ph, ego.LENGTH)  # (C, K, D, 2)
        r_e = _disc_radius(ego.LENGTH, ego.WIDTH)
        margin = 0.3 + 0.05 * TIMES  # (K,) m; time uncertainty is covered by SHIFTS
        k = len(TIMES)
        clearance = np.full(s_prof.shape, np.inf)  # (C, K) m beyond the required distance
        for a in agents:
            ad = _discs(a.xy, a.psi, a.length)  # (S + K - 1, D, 2)
            # the NPC at each time shift: the ego must stay out of where it is shortly before and after
            shifted = np.stack([ad[j:j + k] for j in range(len(SHIFTS))], 1)  # (K, S, D, 2)
            diff = ego_d[:, :, None, :, None, :] - shifted[None, :, :, None, :, :]
            dist = np.sqrt((diff ** 2).sum(-1)).min((-1, -2, -3))  # (C, K)
            clearance = np.minimum(clearance, dist - r_e - _disc_radius(a.length, a.width) - margin)
        free = np.flatnonzero((clearance >= 0).all(1) & valid)
        if len(free):
            return int(free[0])
        score = np.where(valid, np.minimum(clearance + DISCOUNT * TIMES, 0.0).min(1), -np.inf)
        return int(np.argmax(score))

    @staticmethod
    def _simulated_go(snapshot: tuple, env: DrivingEnv, clear_at: float) -> int:
        """Steps a go takes in an exact copy of the simulator (`snapshot`: the sim and this expert, copied
        before this step) to take the ego's rear `clear_at` metres along its path, with free-road IDM behind
        leaders and no conflict logic; 0 if it collides, leaves the road, comes too close to another vehicle
        (`_too_close`) or does not get there within GO_HORIZON.

        The privileged expert knows highway-env exactly: it steps a copy with the same random state, so the
        copied NPCs react to the ego (IDM braking, regulated yielding) as the real ones will, and executing
        the same go afterwards reproduces the simulated one."""
        sim, me = snapshot
        me.simulate, me.go_steps = False, 10 ** 9
        probe = SimpleNamespace(sim=sim, scenario=env.scenario, dt=env.dt)
        travelled = 0.0
        for k in range(1, int(round(GO_HORIZON / env.dt)) + 1):
            sim.step(to_normalized(me.act(probe)))
            ego = sim.vehicle
            if ego.crashed or sim.is_offroad() or _too_close(ego, sim.road.vehicles):
                return 0
            travelled += ego.speed * env.dt
            if travelled >= clear_at:
                return k
        return 0

    # ---- lane changes ---------------------------------------------------------------------------
    def _lane_change(self, ego, others, v_des: float) -> None:
        net = self.lanes.network
        a, b, i = self.lane
        lane = net.get_lane(self.lane)
        if abs(lane.local_coordinates(ego.position)[1]) > 0.5 or self.lane_change_timer > 0:
            return

        def accel(index: LaneIndex) -> float:
            _, s, xy, psi = self._path(index, ego, 150.0)
            near = self._on_path(ego, others, xy, psi, s)
            if near:
                return float(self._idm(ego.speed, v_des, near[0][0], near[0][1].speed))
            return float(self._idm(ego.speed, v_des, None, None))

        a_now = None
        best, best_gain = None, 0.4
        for j in (i - 1, i + 1):
            if not 0 <= j < len(net.graph[a][b]) or net.get_lane((a, b, j)).forbidden:
                continue
            target = net.get_lane((a, b, j))
            s_e = target.local_coordinates(ego.position)[0]
            if not self._gap_safe(ego, others, target, (a, b, j), s_e):
                continue
            a_now = accel(self.lane) if a_now is None else a_now
            a_new = accel((a, b, j))
            gain = a_new - a_now + (0.1 if j > i else 0.0)
            if gain > best_gain:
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
            elif gap - (ego.LENGTH + o.LENGTH) / 2 < max(5.0, 0.5 * ego.speed + 2.0 * max(ego.speed - o.speed, 0.0)):
                return False
        return True

    # ---- main -----------------------------------------------------------------------------------
    def act(self, env: DrivingEnv) -> np.ndarray:
        sim = env.sim
        ego = sim.vehicle
        snapshot = None
        if self.simulate and self.params.simulated_go and self.go_steps == 0 and self.steps % VERIFY_EVERY == 0:
            snapshot = copy.deepcopy((sim, self))
        self.steps += 1
        self._advance_lane(ego)
        self.lane_change_timer = max(self.lane_change_timer - self.dt, 0.0)
        length = max(50.0, ego.speed * HORIZON + 30.0)
        radius = length + 20.0
        others = [o for o in list(sim.road.vehicles) + list(sim.road.objects) if o is not ego]
        if others:
            d = np.array([o.position for o in others]) - ego.position
            others = [o for o, near in zip(others, np.hypot(d[:, 0], d[:, 1]) < radius) if near]
        segs, s, xy, psi = self._path(self.lane, ego, length)
        v_des = self._desired_speed(ego, s, psi)
        if self.params.lane_changes:
            lane = self.lane
            self._lane_change(ego, others, v_des)
            if self.lane != lane:
                segs, s, xy, psi = self._path(self.lane, ego, length)
        near = self._on_path(ego, others, xy, psi, s)
        passed = []
        if not self.params.lane_changes:
            leaders = {id(o) for _, o in near}
            self.offset, passed = self._wreck_offset(ego, [o for o in others if id(o) not in leaders], s, xy, psi)
            if self.offset:
                xy = xy + self.offset * np.stack([-np.sin(psi), np.cos(psi)], -1)
                near = self._on_path(ego, others, xy, psi, s)
        steer = self._steer(ego, xy, psi)

        if self.params.lane_changes and ego.lane_index[:2] == self.lane[:2] and ego.lane_index != self.lane:
            _, s2, xy2, psi2 = self._path(ego.lane_index, ego, length)
            near = sorted(near + self._on_path(ego, others, xy2, psi2, s2), key=lambda g: g[0])
        leader = (near[0][0], max(near[0][1].speed, 0.0)) if near else None
        if self.params.conflicts:
            junction = self._junction(segs)
            prof, first, valid = self._rollouts(ego, v_des, leader, junction)
            if self.go_steps > 0:
                self.go_steps -= 1
                choice = 0
            else:
                on_path = {id(o) for _, o in near}
                stopped = [o for o in others if o.speed < STOPPED_SPEED]
                passed_ids = {id(o) for o in passed}
                agents = [a if id(o) not in passed_ids else self._unpin(a, o)
                          for o in others if isinstance(o, Vehicle) and id(o) not in on_path
                          and not self._is_follower(ego, o) for a in self._predict(o, stopped, ego)]
                choice = self._choose(ego, prof, valid, s, xy, psi, agents)
                if choice != 0 and snapshot is not None and junction is not None:
                    steps = self._simulated_go(snapshot, env, junction[1] + ego.LENGTH)
                    if steps:
                        self.go_steps, choice = steps - 1, 0
            acc = float(first[choice])
        else:
            acc = float(self._idm(ego.speed, v_des, *(leader if leader else (None, None))))
        self.planned_lane_id = self.lane[2]
        return np.array([np.clip(acc, *ACCELERATION_RANGE), np.clip(steer, *STEERING_RANGE)], np.float32)
