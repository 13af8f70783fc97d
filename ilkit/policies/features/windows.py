"""In-memory temporal windows of vector features, sample-for-sample equal to LeRobot's `delta_timestamps`.

LeRobot 0.6 answers every windowed key of every sample with its own Arrow table query (milliseconds per
key). `VectorWindows` loads the requested columns once into numpy and gathers windows with array indexing,
following `DatasetReader._get_query_indices`: a window index outside the sample's episode is clamped to
the episode's first or last frame and flagged in `<key>_is_pad`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.feature_utils import check_delta_timestamps, get_delta_indices
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ilkit.datasets import lerobot_speedups

# Per-frame bookkeeping columns LeRobot adds to every sample; always returned.
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_NUMERIC = {"float32", "float64", "int64", "int32", "int16", "int8", "uint8", "bool"}


class VectorWindows(torch.utils.data.Dataset):
    """Windowed vector features of a LeRobot dataset, held in memory.

    `delta_timestamps` is LeRobot's argument (key -> offsets in seconds, multiples of 1/fps); `keys` adds
    features returned at the current frame only. A sample holds, per key, an array of shape
    `(len(offsets), *shape)` for windowed keys and `shape` otherwise (a `(1,)` feature is a scalar, as in
    LeRobot), `<key>_is_pad` (bool, `(len(offsets),)`) per windowed key, and the `BOOKKEEPING` columns.
    Indices are positions in the (optionally episode-filtered) dataset, as in `LeRobotDataset[i]`.
    """

    def __init__(
        self,
        repo_id: str,
        root: str | Path,
        delta_timestamps: Mapping[str, Sequence[float]],
        keys: Sequence[str] = (),
        episodes: list[int] | None = None,
        tolerance_s: float = 1e-4,
    ) -> None:
        lerobot_speedups.apply()
        lerobot = LeRobotDataset(repo_id, root=root, episodes=episodes, tolerance_s=tolerance_s)
        self.meta = meta = lerobot.meta
        delta_timestamps = {k: list(v) for k, v in delta_timestamps.items()}
        check_delta_timestamps(delta_timestamps, meta.fps, tolerance_s)
        self.delta_indices = {
            k: np.asarray(d, np.int64) for k, d in get_delta_indices(delta_timestamps, meta.fps).items()
        }

        wanted = list(dict.fromkeys([*delta_timestamps, *keys]))
        missing = [k for k in wanted if k not in meta.features]
        if missing:
            raise KeyError(f"not features of {repo_id}: {missing}")
        non_vector = [k for k in wanted if meta.features[k]["dtype"] not in _NUMERIC]
        if non_vector:
            raise ValueError(f"VectorWindows loads vector features only; use LeRobotDataset for {non_vector}")

        columns = list(dict.fromkeys([*wanted, *BOOKKEEPING]))
        table = lerobot.hf_dataset.with_format("numpy", columns=columns)[:]
        # LeRobot builds every float tensor with torch.tensor(python float), i.e. in float32.
        self.columns = {k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in table.items()}

        index = self.columns["index"]
        self._row_of = np.full(int(index.max()) + 1, -1, np.int64)
        self._row_of[index] = np.arange(len(index))
        episode = self.columns["episode_index"]
        self._ep_from = np.asarray(meta.episodes["dataset_from_index"], np.int64)[episode]
        self._ep_to = np.asarray(meta.episodes["dataset_to_index"], np.int64)[episode]
        if not ((self._ep_from <= index) & (index < self._ep_to)).all():
            raise ValueError(f"{root}: meta/episodes frame ranges disagree with the data's episode_index")

    def __len__(self) -> int:
        return len(self.columns["index"])

    def get_batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """Samples `indices` stacked on a leading batch axis, as numpy arrays."""
        rows = np.asarray(indices, np.int64)
        if rows.ndim != 1 or (len(rows) and (rows.min() < -len(self) or rows.max() >= len(self))):
            raise IndexError(f"indices must be a 1-D sequence in [-{len(self)}, {len(self)})")
        rows = rows % len(self)
        batch = {k: v[rows] for k, v in self.columns.items() if k not in self.delta_indices}
        absolute = self.columns["index"][rows, None]
        start, end = self._ep_from[rows, None], self._ep_to[rows, None]
        for key, delta in self.delta_indices.items():
            query = absolute + delta
            batch[f"{key}_is_pad"] = (query < start) | (query >= end)
            batch[key] = self.columns[key][self._row_of[np.clip(query, start, end - 1)]]
        return batch

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v[0, ...]) for k, v in self.get_batch([idx]).items()}
