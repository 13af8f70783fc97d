"""`ilkit info`: a summary of an ilkit LeRobot dataset from its metadata alone (no frames are loaded)."""

from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Any

_REQUIRED = ("meta/info.json", "meta/tasks.parquet", "meta/episodes")


class DatasetError(Exception):
    """The folder is missing, or is not a readable LeRobot dataset."""


def load_metadata(root: Path, repo_id: str):
    """LeRobot's `LeRobotDatasetMetadata` of the local dataset at `root`, or DatasetError.

    The required files are checked first: LeRobot would otherwise fall back to a Hub download into `root`.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"no dataset folder at {root}{_unmerged_note(root)}")
    missing = [p for p in _REQUIRED if not (root / p).exists()]
    if missing:
        raise DatasetError(f"{root} is not a complete LeRobot dataset (missing {', '.join(missing)})")
    try:
        json.loads((root / "meta/info.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"corrupt dataset at {root}: meta/info.json is unreadable ({e})") from None
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    from ilkit.datasets import lerobot_speedups

    lerobot_speedups.apply()
    datasets_log = logging.getLogger("datasets")  # its parquet reader logs the failure raised below
    level = datasets_log.level
    datasets_log.setLevel(logging.CRITICAL)
    try:
        return LeRobotDatasetMetadata(repo_id, root=root)
    except Exception as e:  # noqa: BLE001 - any failure here means an unreadable dataset
        raise DatasetError(f"corrupt dataset at {root}: {type(e).__name__}: {e}") from None
    finally:
        datasets_log.setLevel(level)


def _unmerged_note(root: Path) -> str:
    from ilkit.datasets.writer import completed_shards, read_episode_log, shards_dir

    episodes = sum(len(read_episode_log(s)) for s in completed_shards(root))
    if not episodes:
        return ""
    return (f"; {episodes} completed episodes wait in the worker shards {shards_dir(root)} of an interrupted "
            "`ilkit collect --workers N`: rerun it with --resume to merge them")


def feature_detail(key: str, feature: dict[str, Any]) -> str:
    """The logical layout of a flat structured feature, else its element names, else nothing."""
    from ilkit.datasets.schema import LAYOUTS

    names = feature.get("names")
    if key in LAYOUTS and isinstance(names, dict) and "layout" in names:
        dims = [f"{d}={n}" if isinstance(d, str) else f"[{','.join(map(str, d))}]"
                for d, n in zip(names["layout"], LAYOUTS[key], strict=True)]
        return "layout " + " x ".join(dims)
    if feature["dtype"] == "video":
        return f"video {feature.get('info', {}).get('video.codec', '?')}"
    if isinstance(names, list) and feature["dtype"] != "image":
        return "names " + ",".join(map(str, names))
    return ""


def outcome_table(log: list[dict[str, Any]]) -> dict[str, Counter]:
    """Per scenario, the count of each expert outcome (success/collision/offroad/timeout)."""
    table: dict[str, Counter] = {}
    for e in log:
        table.setdefault(e.get("scenario", "?"), Counter())[e.get("outcome", "?")] += 1
    return table


def describe(root: Path, repo_id: str) -> str:
    """The human-readable summary printed by `ilkit info`."""
    from ilkit.datasets.writer import read_collection_meta, read_episode_log

    meta = load_metadata(root, repo_id)
    lines = [f"dataset {repo_id} at {root}",
             f"  codebase {meta.info.codebase_version}, robot type {meta.robot_type}",
             f"  episodes {meta.total_episodes}, frames {meta.total_frames}, fps {meta.fps}, "
             f"tasks {meta.total_tasks}", "features:"]
    width = max(len(k) for k in meta.features)
    for key, ft in meta.features.items():
        shape = str(tuple(ft["shape"]))
        lines.append(f"  {key:<{width}}  {ft['dtype']:<8} {shape:<14} {feature_detail(key, ft)}".rstrip())
    collection = read_collection_meta(root)
    if collection.get("expert"):
        ex = collection["expert"]
        lines.append(f"expert: {ex.get('name')} v{ex.get('version')}, schema {collection.get('schema_version')}")
    table = outcome_table(read_episode_log(root))
    if not table:
        lines.append("no ilkit episode log (meta/ilkit_episodes.jsonl): scenario mix and outcomes unknown")
    total = sum(sum(c.values()) for c in table.values())
    for scenario, counts in sorted(table.items()):
        n = sum(counts.values())
        rates = ", ".join(f"{k} {v / n:.0%}" for k, v in sorted(counts.items()))
        lines.append(f"scenario {scenario}: {n} episodes ({n / total:.0%} of the mix); expert outcomes: {rates}")
    if note := _unmerged_note(Path(root)):
        lines.append(f"not merged yet{note}")
    return "\n".join(lines)
