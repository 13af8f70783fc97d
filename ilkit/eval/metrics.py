"""Closed-loop driving metrics: per episode, and aggregated with 95 % confidence intervals.

Every metric is defined in docs/METRICS.md. Trajectories are ego-centre positions (T, 2) and headings (T,)
sampled every `dt` = 0.1 s in highway-env's world frame (metres, radians).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

DT = 0.1  # s
DISCOMFORT_ACC = 3.0  # m/s², CCIL's threshold on the acceleration vector norm
# nuPlan's ego comfort bounds (nuplan-devkit's `ego_is_comfortable` metric); (low, high) per signal.
NUPLAN_COMFORT: dict[str, tuple[float, float]] = {
    "lat_acc": (-4.89, 4.89),  # m/s²
    "lon_acc": (-4.05, 2.40),  # m/s²
    "jerk": (-8.37, 8.37),  # m/s³, norm of the jerk vector
    "lon_jerk": (-4.13, 4.13),  # m/s³
    "yaw_rate": (-0.95, 0.95),  # rad/s
    "yaw_acc": (-1.93, 1.93),  # rad/s²
}
# Two-sided 97.5 % quantiles of Student's t for 1..30 degrees of freedom (standard table values).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)


# ---- per-episode metrics ----------------------------------------------------------------------------
def discomfort_share(xy: np.ndarray, dt: float = DT, threshold: float = DISCOMFORT_ACC) -> float:
    """CCIL discomfort: share of steps whose acceleration-vector norm exceeds `threshold`.

    The acceleration is the second finite difference of the centre positions, (p[t+1] - 2 p[t] + p[t-1]) / dt²,
    so an episode of T frames has T - 2 acceleration samples (0 when T < 3)."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) < 3:
        return 0.0
    acc = np.diff(xy, n=2, axis=0) / dt**2
    return float(np.mean(np.linalg.norm(acc, axis=1) > threshold))


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over `window` samples (rounded up to odd). The ends are padded by point reflection
    (2 x[0] - x[k]), which continues a linear trend, so constant-velocity motion stays unchanged."""
    half = min(window // 2, len(x) - 1)
    if half < 1:
        return x
    pad = np.pad(x, [(half, half)] + [(0, 0)] * (x.ndim - 1), mode="reflect", reflect_type="odd")
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    return np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="valid"), 0, pad)


def comfort_signals(xy: np.ndarray, heading: np.ndarray, dt: float = DT, smooth: int = 0) -> dict[str, np.ndarray]:
    """The six nuPlan comfort signals of a trajectory, by central finite differences (`np.gradient`, one-sided at
    the ends) at spacing `dt`. With `smooth` > 1 the positions and the unwrapped heading are first smoothed by a
    centred moving average of `smooth` samples (default 0: raw differences, no smoothing)."""
    xy = _smooth(np.asarray(xy, dtype=np.float64), smooth)
    yaw = _smooth(np.unwrap(np.asarray(heading, dtype=np.float64)), smooth)
    if len(xy) < 2:
        return {k: np.zeros(0) for k in NUPLAN_COMFORT}
    vel = np.gradient(xy, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    jerk = np.gradient(acc, dt, axis=0)
    forward = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    lon_acc = np.sum(acc * forward, axis=1)
    yaw_rate = np.gradient(yaw, dt)
    return {"lat_acc": np.sum(acc * left, axis=1), "lon_acc": lon_acc, "jerk": np.linalg.norm(jerk, axis=1),
            "lon_jerk": np.gradient(lon_acc, dt), "yaw_rate": yaw_rate, "yaw_acc": np.gradient(yaw_rate, dt)}


def comfort_check(signals: dict[str, np.ndarray],
                  bounds: dict[str, tuple[float, float]] = NUPLAN_COMFORT) -> tuple[bool, dict[str, float]]:
    """(every signal within its bounds at every step, per-signal maximum of |value|)."""
    ok, maxima = True, {}
    for name, (lo, hi) in bounds.items():
        s = signals[name]
        maxima[name] = float(np.max(np.abs(s))) if len(s) else 0.0
        ok &= bool(np.all((s >= lo) & (s <= hi)))
    return ok, maxima


def l2_to_reference(xy: np.ndarray, ref_xy: np.ndarray) -> float:
    """Mean distance (m) between two centre trajectories over their common time span (nan if empty)."""
    n = min(len(xy), len(ref_xy))
    if n == 0:
        return float("nan")
    return float(np.mean(np.linalg.norm(np.asarray(xy[:n], float) - np.asarray(ref_xy[:n], float), axis=1)))


def route_progress(route_dist: np.ndarray, goal_reached: bool) -> float:
    """Fraction of the route driven: (d[0] - min_t d[t]) / d[0], clipped to [0, 1], where d[t] is the route
    distance to the goal at frame t (nan off the goal's lane graph, ignored); 1 once the goal is reached."""
    d = np.asarray(route_dist, dtype=np.float64)
    if goal_reached:
        return 1.0
    if len(d) == 0 or not np.isfinite(d[0]) or d[0] <= 0:
        return float("nan")
    return float(np.clip((d[0] - np.nanmin(d)) / d[0], 0.0, 1.0))


def latency_stats(seconds: np.ndarray) -> tuple[float, float]:
    """(mean, 95th percentile) of per-step inference latencies, in milliseconds."""
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    if len(ms) == 0:
        return float("nan"), float("nan")
    return float(np.mean(ms)), float(np.percentile(ms, 95))


def episode_metrics(xy: np.ndarray, heading: np.ndarray, *, collision: bool, offroad: bool, success: bool,
                    route_dist: np.ndarray, goal_reached: bool, latency_s: np.ndarray,
                    reference_xy: np.ndarray | None, dt: float = DT, smooth: int = 0) -> dict[str, Any]:
    """All per-episode metrics of one closed-loop episode (rates as 0/1, shares and progress in [0, 1])."""
    passed, maxima = comfort_check(comfort_signals(xy, heading, dt, smooth))
    lat_mean, lat_p95 = latency_stats(latency_s)
    return {
        "collision": float(collision),
        "offroad": float(offroad),
        "discomfort": discomfort_share(xy, dt),
        "comfort_pass": float(passed),
        **{f"comfort_max_{k}": v for k, v in maxima.items()},
        "l2": l2_to_reference(xy, reference_xy) if reference_xy is not None else float("nan"),
        "success": float(success),
        "progress": route_progress(route_dist, goal_reached),
        "latency_ms": lat_mean,
        "latency_p95_ms": lat_p95,
        "steps": int(len(latency_s)),
    }


# ---- aggregation ------------------------------------------------------------------------------------
def t_quantile_975(df: int) -> float:
    """Student's t 97.5 % quantile: table for df <= 30, else the Cornish-Fisher expansion around z."""
    if df < 1:
        return float("nan")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_ci(values: list[float] | np.ndarray) -> tuple[float, float]:
    """(mean, half-width of the 95 % Student-t interval) over the finite values; the half-width is nan for a
    single value and 0 for constant values."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), float("nan")
    if len(v) == 1:
        return float(v[0]), float("nan")
    if np.all(v == v[0]):  # exactly zero width (np.std can leave rounding noise)
        return float(v[0]), 0.0
    sd = float(np.std(v, ddof=1))
    return float(np.mean(v)), t_quantile_975(len(v) - 1) * sd / math.sqrt(len(v))


AGGREGATED = ("collision", "offroad", "discomfort", "comfort_pass", "l2", "success", "progress", "latency_ms",
              "latency_p95_ms", *(f"comfort_max_{k}" for k in NUPLAN_COMFORT))


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % CI over episodes of every per-episode metric."""
    out = {}
    for key in AGGREGATED:
        mean, ci = mean_ci([e[key] for e in episodes])
        out[key] = {"mean": mean, "ci95": ci, "n": len(episodes)}
    return out


def aggregate_runs(runs: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Mean and 95 % CI over training runs (checkpoints) of their per-run episode means."""
    out = {}
    for key in AGGREGATED:
        mean, ci = mean_ci([r[key]["mean"] for r in runs])
        out[key] = {"mean": mean, "ci95": ci, "n": len(runs)}
    return out
