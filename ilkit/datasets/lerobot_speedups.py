"""Two exact speed-ups of LeRobot 0.6's `save_episode`, which ilkit's writer applies (docs/PERFORMANCE.md).

A driving frame holds ~4,800 floats, and LeRobot's per-episode work loops over them in Python:
- `RunningQuantileStats` builds one 5,000-bin histogram per dimension (`np.histogram`, one call each) and
  then one cumulative sum per dimension *and* quantile: ~1.1 s of a 200-frame episode's 1.8 s commit.
  `exact_histograms` and `exact_quantiles` do the same arithmetic on whole arrays;
- `embed_images` runs a row-by-row `datasets.map` on every episode, even when no column holds images.

Both give LeRobot's own results (`tests/test_writer.py` compares them with LeRobot's code on a real
episode): statistics bit for bit, and the same parquet table. The one difference: the table's schema
metadata lacks the cache fingerprint that `datasets.map` adds.
"""

from __future__ import annotations

import numpy as np


def exact_histograms(self, batch: np.ndarray) -> None:
    """`RunningQuantileStats._update_histograms`: `np.histogram(batch[:, i], bins=self._bin_edges[i])` per
    dimension, i.e. bins [e_j, e_j+1), the last one closed, values outside the edges dropped."""
    n_bins = self._num_quantile_bins
    for i, edges in enumerate(self._bin_edges):
        col = batch[:, i]
        idx = np.searchsorted(edges, col, side="right") - 1
        idx[col == edges[-1]] = n_bins - 1
        keep = (idx >= 0) & (idx < n_bins)
        self._histograms[i] += np.bincount(idx[keep], minlength=n_bins)


def exact_quantiles(self) -> list[np.ndarray]:
    """`RunningQuantileStats._compute_quantiles`, with one cumulative sum per dimension instead of one per
    dimension and quantile."""
    hist = np.stack(self._histograms)
    edges = np.stack(self._bin_edges)
    cumsum = np.cumsum(hist, axis=1)
    rows = np.arange(len(hist))
    results = []
    for q in self._quantile_list:
        target = q * self._count
        idx = (cumsum < target).sum(axis=1)  # np.searchsorted(cumsum[i], target) for every row
        inside = np.clip(idx, 1, hist.shape[1] - 1)
        before = cumsum[rows, inside - 1]
        in_bin = cumsum[rows, inside] - before
        lo, hi = edges[rows, inside], edges[rows, inside + 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            value = np.where(in_bin == 0, lo, lo + ((target - before) / in_bin) * (hi - lo))
        value = np.where(idx == 0, edges[:, 0], value)
        results.append(np.where(idx >= hist.shape[1], edges[:, -1], value))
    return results


def skip_identity_embedding(embed):
    """`embed_images` that returns a dataset unchanged when none of its columns needs embedding, which is
    what `embed_table_storage` would return it as (video frames live in the mp4 files, not the table)."""
    from datasets.features.features import require_storage_embed

    def embed_images(dataset):
        if any(require_storage_embed(f) for f in dataset.features.values()):
            return embed(dataset)
        return dataset

    return embed_images


ORIGINALS: dict[str, object] = {}  # LeRobot's own functions, kept for the equivalence tests


def apply() -> None:
    """Install the speed-ups into LeRobot (idempotent)."""
    from lerobot.datasets import dataset_writer
    from lerobot.datasets.compute_stats import RunningQuantileStats

    if ORIGINALS:
        return
    ORIGINALS.update(update_histograms=RunningQuantileStats._update_histograms,
                     compute_quantiles=RunningQuantileStats._compute_quantiles,
                     embed_images=dataset_writer.embed_images)
    RunningQuantileStats._update_histograms = exact_histograms
    RunningQuantileStats._compute_quantiles = exact_quantiles
    dataset_writer.embed_images = skip_identity_embedding(dataset_writer.embed_images)
