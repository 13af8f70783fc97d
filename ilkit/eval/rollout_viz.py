"""Rerun recording of closed-loop rollouts: per scene the map, and per method the ego, the other vehicles and
the driven path beside the expert's reference path. Written headless with `save` (.rrd)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ilkit.eval.rerun_viz import APP_ID, FRAME_TIMELINE, box_outline
from ilkit.eval.rollout import EpisodeLog

_LANE, _ROUTE, _EXPERT, _AGENT = (150, 150, 150), (80, 160, 255, 120), (240, 240, 240), (255, 170, 0)
_METHOD_COLORS = [(40, 220, 90), (230, 80, 200), (60, 200, 230), (250, 220, 60), (255, 110, 80), (160, 120, 255)]


def entity_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_\-]+", "_", text).strip("_") or "method"


def scene_name(log: EpisodeLog) -> str:
    return entity_name(f"{log.scene.scenario}_seed{log.scene.seed}")


def _blueprint(scenes: list[str]):
    import rerun.blueprint as rrb

    views = [rrb.Spatial2DView(origin=s, name=s) for s in scenes]
    return rrb.Blueprint(rrb.Tabs(*views) if len(views) > 1 else views[0], collapse_panels=True)


def save_rollouts(path: Path, runs: dict[str, list[EpisodeLog]], references: dict[tuple, np.ndarray]) -> None:
    """Write `runs` (method label -> its episodes) and the expert `references` (by scene key) to an .rrd file."""
    import rerun as rr

    scenes: dict[str, EpisodeLog] = {}
    for logs in runs.values():
        for log in logs:
            scenes.setdefault(scene_name(log), log)
    rec = rr.RecordingStream(APP_ID, recording_id="ilkit-eval")
    rec.save(path, default_blueprint=_blueprint(list(scenes)))
    for name, log in scenes.items():
        rec.log(f"{name}/map/lanes", rr.LineStrips2D(log.lanes, radii=0.15, colors=_LANE), static=True)
        rec.log(f"{name}/map/route", rr.LineStrips2D([log.route], radii=0.4, colors=_ROUTE), static=True)
        rec.log(f"{name}/map/goal", rr.Points2D([log.goal], radii=1.5, colors=[(255, 60, 60)], labels=["goal"]),
                static=True)
        ref = references.get(log.scene.key)
        if ref is not None:
            rec.log(f"{name}/expert/path", rr.LineStrips2D([ref], radii=0.25, colors=_EXPERT, labels=["expert"]),
                    static=True)
    for k, (method, logs) in enumerate(runs.items()):
        color = _METHOD_COLORS[k % len(_METHOD_COLORS)]
        for log in logs:
            base = f"{scene_name(log)}/{entity_name(method)}"
            rec.log(f"{base}/path", rr.LineStrips2D([log.xy], radii=0.2, colors=color, labels=[method]), static=True)
            for t, (s, others) in enumerate(zip(log.states, log.agents)):
                rec.set_time(FRAME_TIMELINE, sequence=t)
                rec.log(f"{base}/ego", rr.LineStrips2D(box_outline(*(s[[i]] for i in (0, 1, 2, 9, 10))),
                                                       radii=0.25, colors=color, labels=[method]))
                rec.log(f"{base}/agents", rr.LineStrips2D(
                    box_outline(others[:, 0], others[:, 1], others[:, 2], others[:, 3], others[:, 4]),
                    radii=0.2, colors=_AGENT))
    rec.flush()
    rec.disconnect()
