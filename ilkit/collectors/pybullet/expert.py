"""`ChompExpert`: a CHOMP-style receding-horizon trajectory optimiser on the drone's current LiDAR returns.

Every control step it optimises a short horizontal plan of `waypoints` velocities v_1..v_K, spaced
tau = horizon / K apart (positions w_k = p + tau * sum_{j<=k} v_j, at the current altitude), for

    U = w_smooth U_smooth + w_obs k_rep U_obs + k_att U_att
    U_smooth = sum_k ||v_k - v_{k-1}||^2 / tau^2              (v_0: the current velocity)
    U_obs    = sum_k c(d(w_k)),  c = CHOMP's obstacle cost with margin epsilon (Ratliff et al. 2009):
               c(d) = -d + eps/2 (d < 0),  (d - eps)^2 / (2 eps) (0 <= d <= eps),  0 (d > eps)
    U_att    = sum_k D(w_k)                                   (goal attraction, constant pull)

where D is the route distance to the goal (`navigation.RouteField`: a wavefront over the site map, the
teacher's privileged knowledge, so that dead ends do not trap it; the spec allows a global map for the
teacher only), and d(w) is the horizontal distance from the drone surface at w to the nearest LiDAR return in the
altitude slice (`slice_points`, the same slice as the policy's patch): a return within 0.25 m of the
drone's height is a wall, anything further above or below cannot be hit at constant altitude. Steps are covariant, as in CHOMP: v <- v - eta M^-1 grad U with M the smoothness metric,
then every v_k is clipped to `v_max`. Starts are the last plan and the straight line to the goal; when
the drone stalls (less than `stall_progress` m closer to the goal over `stall_s`) or neither start is
collision-free, fans at +-30/60/90/135 and 180 deg join them (multi-start restarts) and the obstacle
margin shrinks to `stall_epsilon`, so that gaps the full margin holds the drone off become passable. The collision-free plan ending
closest to the goal is flown, the last plan winning ties within `hysteresis` metres (picking by total cost
fails: standing still is cheapest). Within `dock_distance` of the goal, with the straight segment to it clear by `safety`, it flies straight
in (the obstacle margin would otherwise hold it off goals near obstacles). With no collision-free plan it brakes and backs away from the
nearest return at `escape_speed`. The command is v_1 in x, y, reached at most at `a_max` from the last
command, and the fixed altitude controller in z.
"""

from __future__ import annotations

import numpy as np

from ilkit.collectors.pybullet.drone import DRONE_RADIUS, slice_points
from ilkit.collectors.pybullet.env import DroneConstructionEnv
from ilkit.collectors.pybullet.navigation import RouteField
from ilkit.collectors.pybullet.site import LIFTS


def chomp_cost(d: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """CHOMP's obstacle cost c(d) and its derivative dc/dd."""
    inside = d < 0
    near = (d >= 0) & (d <= eps)
    c = np.where(inside, -d + eps / 2, np.where(near, (d - eps) ** 2 / (2 * eps), 0.0))
    dc = np.where(inside, -1.0, np.where(near, (d - eps) / eps, 0.0))
    return c, dc


class ChompExpert:
    """The privileged teacher: `act(env)` returns the velocity command (3,) for the env's current state."""

    name = "chomp-receding-horizon"
    version = "1"

    def __init__(self, horizon_s: float = 2.0, waypoints: int = 12, iterations: int = 20, k_att: float = 1.5,
                 k_rep: float = 0.8, w_obs: float = 30.0, w_smooth: float = 0.5, epsilon: float = 0.4,
                 v_max: float = 1.0, a_max: float = 3.0, step: float = 0.25, hysteresis: float = 0.3,
                 safety: float = 0.05, stall_epsilon: float = 0.2, dock_distance: float = 1.0, escape_speed: float = 0.3, stall_s: float = 1.0, stall_progress: float = 0.3,
                 fan_deg: tuple[float, ...] = (30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 135.0, -135.0, 180.0)) -> None:
        self.K, self.tau = waypoints, horizon_s / waypoints
        self.iterations, self.k_att, self.k_rep = iterations, k_att, k_rep
        self.w_obs, self.w_smooth, self.eps = w_obs, w_smooth, epsilon
        self.v_max, self.a_max, self.step, self.hysteresis, self.safety = v_max, a_max, step, hysteresis, safety
        self.stall_s, self.stall_progress, self.escape_speed = stall_s, stall_progress, escape_speed
        self.dock_distance, self.stall_epsilon = dock_distance, stall_epsilon
        self.fans = np.deg2rad(np.asarray(fan_deg))
        first_diff = np.eye(waypoints) - np.eye(waypoints, k=-1)
        hessian = 2 * w_smooth / self.tau ** 2 * first_diff.T @ first_diff  # of U_smooth in v
        self.metric_inv = np.linalg.inv(hessian + np.eye(waypoints))
        self.cum = np.tril(np.ones((waypoints, waypoints)))  # w = p + tau * cum @ v
        self.plan: np.ndarray | None = None

    def reset(self, env: DroneConstructionEnv | None = None) -> None:
        self.plan = None
        self.distances: list[float] = []
        self.route = None if env is None else RouteField(env.sim.layout, LIFTS[env.lift], env.goal)

    def _starts(self, p: np.ndarray, g: np.ndarray, fans: bool) -> np.ndarray:
        to_goal = g[:2] - p[:2]
        ahead = -self._pull(p[:2], g)
        heading = np.arctan2(ahead[1], ahead[0])
        speed = min(self.v_max, np.linalg.norm(to_goal) / (self.K * self.tau) + 1e-3)
        angles = np.concatenate([[heading], heading + self.fans]) if fans else np.array([heading])
        lines = speed * np.stack([np.cos(angles), np.sin(angles)], -1)
        starts = np.repeat(lines[:, None], self.K, 1)
        return starts if self.plan is None else np.concatenate([self.plan[None], starts])

    @staticmethod
    def _distance(w: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface distance (M, K) to the nearest slice return and its gradient (M, K, 2)."""
        if len(points) == 0:
            return np.full(w.shape[:2], np.inf), np.zeros_like(w)
        flat = w.reshape(-1, 2)
        sq = (flat ** 2).sum(1)[:, None] + (points ** 2).sum(1)[None] - 2 * flat @ points.T
        nearest = sq.argmin(1)
        vec = flat - points[nearest]
        dn = np.linalg.norm(vec, axis=1)
        return (dn - DRONE_RADIUS).reshape(w.shape[:2]), (vec / np.maximum(dn, 1e-9)[:, None]).reshape(w.shape)

    def optimise(self, p: np.ndarray, v0: np.ndarray, g: np.ndarray, points: np.ndarray,
                 fans: bool = False, eps: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All starts after the covariant iterations: velocities (M, K, 2), positions (M, K, 2), clearance (M, K).

        `points` are the slice returns' xy."""
        eps = self.eps if eps is None else eps
        reach = self.v_max * self.K * self.tau + eps + DRONE_RADIUS
        points = points[np.linalg.norm(points - p[:2], axis=1) <= reach]
        v = self._starts(p, g, fans)
        tau = self.tau
        for _ in range(self.iterations):
            w = p[:2] + tau * np.einsum("kj,mjd->mkd", self.cum, v)
            d, grad_d = self._distance(w, points)
            _, dc = chomp_cost(d, eps)
            grad_w = self.w_obs * self.k_rep * dc[..., None] * grad_d + self.k_att * self._pull(w, g)
            grad_v = tau * np.einsum("kj,mkd->mjd", self.cum, grad_w)
            prev = np.concatenate([np.broadcast_to(v0[:2], (len(v), 1, 2)), v[:, :-1]], 1)
            nxt_diff = np.concatenate([v[:, 1:] - v[:, :-1], np.zeros((len(v), 1, 2))], 1)
            grad_v += self.w_smooth * 2 * ((v - prev) - nxt_diff) / tau ** 2
            v = v - self.step * np.einsum("kj,mjd->mkd", self.metric_inv, grad_v)
            speed = np.linalg.norm(v, axis=-1, keepdims=True)
            v = v * np.minimum(1.0, self.v_max / np.maximum(speed, 1e-9))
        w = p[:2] + tau * np.einsum("kj,mjd->mkd", self.cum, v)
        d, _ = self._distance(w, points)
        return v, w, d

    def _pull(self, w: np.ndarray, g: np.ndarray) -> np.ndarray:
        if self.route is not None:
            return self.route.direction(w)
        to_goal = w - g[:2]
        return to_goal / np.maximum(np.linalg.norm(to_goal, axis=-1, keepdims=True), 1e-9)

    def _remaining(self, xy: np.ndarray, g: np.ndarray) -> np.ndarray:
        return self.route.distance(xy) if self.route is not None else np.linalg.norm(xy - g[:2], axis=-1)

    def _stalled(self, distance: float, fps: float) -> bool:
        self.distances.append(distance)
        window = int(round(self.stall_s * fps))
        return len(self.distances) > window and self.distances[-1 - window] - distance < self.stall_progress

    def _direct(self, p: np.ndarray, to_goal: np.ndarray, points: np.ndarray) -> bool:
        """Terminal approach: the goal is within `dock_distance` and the straight segment keeps `safety`."""
        dist = float(np.linalg.norm(to_goal))
        if dist > self.dock_distance:
            return False
        if len(points) == 0:
            return True
        samples = p[:2] + np.linspace(0, 1, 11)[:, None] * to_goal
        d = np.linalg.norm(samples[:, None] - points[None], axis=-1).min() - DRONE_RADIUS
        return bool(d > self.safety)

    def _escape(self, p: np.ndarray, points: np.ndarray) -> np.ndarray:
        """No collision-free plan: brake and back away from the nearest return, slowly."""
        if len(points) == 0:
            return np.zeros(2)
        away = p[:2] - points[np.argmin(np.linalg.norm(points - p[:2], axis=1))]
        return self.escape_speed * away / max(np.linalg.norm(away), 1e-9)

    def act(self, env: DroneConstructionEnv) -> np.ndarray:
        p, g = env.position, env.goal
        points = slice_points(p, env.points)
        if self.route is None or not np.allclose(self.route.goal, g[:2]):
            self.reset(env)
        fans = self._stalled(float(self._remaining(p[:2], g)), 1.0 / env.dt)
        eps = self.stall_epsilon if fans else self.eps
        v, w, d = self.optimise(p, env.velocity, g, points, fans, eps)
        feasible = d.min(1) > self.safety
        if not fans and not feasible.any():
            v, w, d = self.optimise(p, env.velocity, g, points, True, self.stall_epsilon)
            feasible = d.min(1) > self.safety
        end = self._remaining(w[:, -1], g)
        if self.plan is not None:
            end[0] -= self.hysteresis
        to_goal = g[:2] - p[:2]
        if self._direct(p, to_goal, points):
            self.plan, target = None, to_goal / max(np.linalg.norm(to_goal), 1e-9) * min(self.v_max, np.linalg.norm(to_goal))
        elif feasible.any():
            best = int(np.argmin(np.where(feasible, end, np.inf)))
            self.plan, target = v[best], v[best, 0]
        else:
            self.plan, target = None, self._escape(p, points)
        step = target - env.velocity[:2]
        limit = self.a_max * env.dt
        norm = np.linalg.norm(step)
        u = env.velocity[:2] + (step * min(1.0, limit / norm) if norm > 0 else step)
        return np.array([*u, env.altitude_command()], np.float32)
