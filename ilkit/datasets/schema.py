"""The LeRobot feature schema of ilkit driving datasets (documented in docs/DATASETS.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ilkit.collectors.highway import context as ctx
from ilkit.collectors.highway.env import IMAGE_SIZE

IMAGE_KEY = "observation.images.topdown"
RISK_KEYS = ("risk.min_dist", "risk.ttc", "risk.score")
SCHEMA_VERSION = "1"


def _f32(*shape: int, names: Any = None) -> dict[str, Any]:
    return {"dtype": "float32", "shape": tuple(shape), "names": names}


# Logical shapes of the structured vector features. They are stored flat (1-D), because LeRobot 0.6's
# aggregate_datasets cannot round-trip multi-dimensional float features through pandas.
LAYOUTS: dict[str, tuple[int, ...]] = {
    "observation.agents": (ctx.N_AGENTS, ctx.AGENT_HISTORY, len(ctx.AGENT_FEATURES)),
    "observation.agents_mask": (ctx.N_AGENTS, ctx.AGENT_HISTORY),
    "observation.lanes": (ctx.N_LANES, ctx.LANE_POINTS, 2),
    "observation.lanes_width": (ctx.N_LANES, ctx.LANE_POINTS),
    "observation.lanes_goal_dist": (ctx.N_LANES, ctx.LANE_POINTS),
    "observation.lanes_mask": (ctx.N_LANES, ctx.LANE_POINTS),
    "observation.lanes_meta": (ctx.N_LANES, len(ctx.LANE_META)),
    "observation.route": (ctx.ROUTE_POINTS, 2),
}


def _flat(key: str, dims: list[str]) -> dict[str, Any]:
    return {"dtype": "float32", "shape": (int(np.prod(LAYOUTS[key])),), "names": {"layout": dims}}


def unflatten(key: str, value):
    """View a stored flat feature (..., prod(layout)) with its logical layout (..., *layout)."""
    return value.reshape(*value.shape[:-1], *LAYOUTS[key]) if key in LAYOUTS else value


def flatten(frame: dict[str, Any]) -> dict[str, Any]:
    """Flatten the structured features of one frame for storage."""
    return {k: (v.reshape(-1) if k in LAYOUTS else v) for k, v in frame.items()}


def driving_features(images: bool = True, use_videos: bool = True) -> dict[str, dict[str, Any]]:
    """LeRobot `features` for a driving dataset (world frame; see docs/DATASETS.md)."""
    feats: dict[str, dict[str, Any]] = {
        "observation.state": _f32(len(ctx.STATE_NAMES), names=list(ctx.STATE_NAMES)),
        "observation.agents": _flat("observation.agents", ["agent", "history", "feature"]),
        "observation.agents_mask": _flat("observation.agents_mask", ["agent", "history"]),
        "observation.agents_id": {"dtype": "int64", "shape": (ctx.N_AGENTS,), "names": None},
        "observation.lanes": _flat("observation.lanes", ["polyline", "point", "xy"]),
        "observation.lanes_width": _flat("observation.lanes_width", ["polyline", "point"]),
        "observation.lanes_goal_dist": _flat("observation.lanes_goal_dist", ["polyline", "point"]),
        "observation.lanes_mask": _flat("observation.lanes_mask", ["polyline", "point"]),
        "observation.lanes_meta": _flat("observation.lanes_meta", ["polyline", list(ctx.LANE_META)]),
        "observation.goal": _f32(2, names=["x", "y"]),
        "observation.route": _flat("observation.route", ["point", "xy"]),
        "observation.route_mask": _f32(ctx.ROUTE_POINTS, names=None),
        "observation.command": {"dtype": "int64", "shape": (1,), "names": None},
        "action": _f32(2, names=["acceleration", "steering"]),
        **{k: _f32(1, names=None) for k in RISK_KEYS},
        "next.reward": _f32(1, names=None),
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.collision": {"dtype": "bool", "shape": (1,), "names": None},
        "next.offroad": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if images:
        feats[IMAGE_KEY] = {"dtype": "video" if use_videos else "image",
                            "shape": (IMAGE_SIZE, IMAGE_SIZE, 3), "names": ["height", "width", "channels"]}
    return feats
