"""`ilkit push`: upload an ilkit dataset with LeRobot's `push_to_hub`, with a dataset card describing it.

LeRobot pushes to the repo id a dataset was loaded with, so the local folder is loaded under the target repo
id. The card is LeRobot's own (`create_lerobot_dataset_card`, which `push_to_hub` calls) with ilkit's schema,
scenario, expert and collection text as its description. Nothing is written to the local folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ilkit.datasets.info import feature_detail, load_metadata, outcome_table

TAGS = ["ilkit", "imitation-learning"]
_KIND_TAGS = {"highway-env": ["autonomous-driving", "highway-env"], "pybullet": ["drone", "pybullet"],
              "mcap": ["mcap"]}


def _source(collection: dict[str, Any]) -> str:
    """highway-env, pybullet (the drone collector) or mcap (an import), from meta/ilkit_collection.json."""
    if collection.get("source") == "mcap":
        return "mcap"
    return "pybullet" if collection.get("simulator") == "pybullet" else "highway-env"


def _intro(source: str, collection: dict[str, Any]) -> list[str]:
    expert = collection.get("expert", {})
    by = f"`{expert.get('name', '?')}` v{expert.get('version', '?')}"
    if source == "mcap":
        return [f"Robot logs imported from MCAP with **ilkit** (`ilkit import mcap`, config `{collection.get('config', '?')}`)",
                "World frame: the logs' pose frame, metres, radians (docs/MCAP.md)."]
    if source == "pybullet":
        return [f"Drone flights collected with **ilkit** by a CHOMP-style privileged teacher ({by}) in a procedural "
                "PyBullet construction site",
                "World frame: the site's (x east, y north, z up), metres, m/s (docs/DRONE.md)."]
    return [f"Driving demonstrations collected with **ilkit** by a privileged rule-based expert ({by}) in highway-env",
            "World frame: highway-env's (x right, y down on screen), metres, radians."]


class PushError(Exception):
    """The upload failed (offline, no connection, not logged in, refused by the Hub)."""


def card_description(root: Path, repo_id: str) -> str:
    """Markdown for the card: feature table, scenarios, expert outcomes and collection settings."""
    from ilkit.datasets.writer import read_collection_meta, read_episode_log

    meta = load_metadata(root, repo_id)
    collection = read_collection_meta(root)
    what, frame = _intro(_source(collection), collection)
    lines = [f"{what}, stored as a LeRobot v3 dataset: {meta.total_episodes} episodes, {meta.total_frames} frames "
             f"at {meta.fps} fps, robot type `{meta.robot_type}`, ilkit schema version "
             f"{collection.get('schema_version', '?')}.",
             "", f"{frame} Flat features keep a logical layout, restored with "
             "`ilkit.datasets.schema.unflatten(key, array)`.",
             "", "### Features", "", "| key | dtype | stored shape | layout / names |", "|---|---|---|---|"]
    for key, ft in meta.features.items():
        lines.append(f"| `{key}` | {ft['dtype']} | {tuple(ft['shape'])} | {feature_detail(key, ft)} |")
    log = read_episode_log(root)
    lines += ["", "### Scenarios and expert outcomes", "",
              "| scenario | episodes | success | collision | offroad | timeout | mean length (s) | mean return |",
              "|---|---|---|---|---|---|---|---|"]
    for scenario, counts in sorted(outcome_table(log).items()):
        eps = [e for e in log if e.get("scenario", "?") == scenario]
        n = len(eps)
        rates = " | ".join(f"{counts[k] / n:.0%}" for k in ("success", "collision", "offroad", "timeout"))
        length = sum(e.get("length", 0) for e in eps) / n / meta.fps
        ret = sum(e.get("return", 0.0) for e in eps) / n
        lines.append(f"| {scenario} | {n} | {rates} | {length:.1f} | {ret:.2f} |")
    lines += ["", "Per-episode scenario, seed, environment config, expert and outcome are in "
              "`meta/ilkit_episodes.jsonl`; collection settings in `meta/ilkit_collection.json`."]
    return "\n".join(lines)


def card_kwargs(root: Path, repo_id: str) -> dict[str, Any]:
    """Keyword arguments of `push_to_hub` / `create_lerobot_dataset_card` for the ilkit card."""
    from ilkit.datasets.writer import read_collection_meta

    tags = TAGS + _KIND_TAGS[_source(read_collection_meta(root))]
    return {"tags": tags, "license": "apache-2.0", "dataset_description": card_description(root, repo_id)}


def dataset_card(root: Path, repo_id: str):
    """The card `push` uploads as README.md (a huggingface_hub `DatasetCard`), for preview."""
    from lerobot.datasets.utils import create_lerobot_dataset_card

    meta = load_metadata(root, repo_id)
    return create_lerobot_dataset_card(dataset_info=meta.info, repo_id=repo_id, **card_kwargs(root, repo_id))


def push(root: Path, repo_id: str, private: bool = False) -> str:
    """Upload the dataset at `root` to the Hub dataset repo `repo_id`; returns its URL. Raises PushError."""
    import httpx
    from huggingface_hub import constants
    from huggingface_hub.errors import HfHubHTTPError, LocalTokenNotFoundError, OfflineModeIsEnabled

    kwargs = card_kwargs(root, repo_id)  # validates the dataset before any network access
    if constants.HF_HUB_OFFLINE:
        raise PushError("cannot push: offline mode is on (HF_HUB_OFFLINE=1); unset it to upload")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        ds = LeRobotDataset(repo_id, root=root)
        ds.push_to_hub(private=private or None, **kwargs)  # None: the Hub default for the namespace
    except OfflineModeIsEnabled as e:
        raise PushError(f"cannot push: offline mode is on ({e})") from None
    except (httpx.TransportError, ConnectionError) as e:
        raise PushError(f"cannot push: no connection to {constants.ENDPOINT} ({type(e).__name__}: {e})") from None
    except LocalTokenNotFoundError:
        raise PushError("cannot push: not logged in to the Hugging Face Hub (run `hf auth login`)") from None
    except HfHubHTTPError as e:
        raise PushError(f"cannot push: the Hub refused ({str(e).splitlines()[0]})") from None
    return f"{constants.ENDPOINT}/datasets/{repo_id}"
