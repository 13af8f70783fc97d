"""World-frame context features of an episode, built frame by frame from scene records.

A *scene record* is what a frame reads from the live simulator: `observation.state`, the ego's float64
position (`scene.position`) and every other vehicle's identity key and state (`scene.keys`,
`scene.vehicles`; see `context.scene_vehicles`). The rest (agents with history, lanes, route, risk labels)
follows from the records and the episode's static `MapCache`. So collection builds it in the writer
process, off the simulating core, with the same code that `DrivingEnv` runs in the loop for evaluation.
"""

from __future__ import annotations

from typing import Any

from ilkit.collectors.highway import context as ctx
from ilkit.collectors.highway.risk import risk_labels

SCENE_KEYS = ("scene.position", "scene.keys", "scene.vehicles")


class SceneFeatures:
    """Completes the scene records of one episode, which must be given in order (agents keep history)."""

    def __init__(self, map_cache: ctx.MapCache) -> None:
        self.map = map_cache
        self.tracker = ctx.AgentTracker()

    def complete(self, record: dict[str, Any]) -> tuple[dict[str, Any], dict[str, float]]:
        """The frame with its scene record replaced by the context features, and the frame's risk labels."""
        frame = {k: v for k, v in record.items() if k not in SCENE_KEYS}
        position = record["scene.position"]
        self.tracker.update(record["scene.keys"], record["scene.vehicles"])
        agents = self.tracker.nearest(position)
        lanes = self.map.polylines_near(position)
        route, route_mask = self.map.route_ahead(position)
        frame.update({
            "observation.agents": agents["agents"],
            "observation.agents_mask": agents["mask"],
            "observation.agents_id": agents["id"],
            "observation.lanes": lanes["points"],
            "observation.lanes_width": lanes["width"],
            "observation.lanes_goal_dist": lanes["goal_dist"],
            "observation.lanes_mask": lanes["mask"],
            "observation.lanes_meta": lanes["meta"],
            "observation.route": route,
            "observation.route_mask": route_mask,
        })
        risk = risk_labels(frame["observation.state"], agents["agents"][:, 0], agents["mask"][:, 0])
        return frame, risk
