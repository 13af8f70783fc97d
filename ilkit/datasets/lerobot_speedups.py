"""Two exact speed-ups of LeRobot 0.6's `save_episode`, which ilkit's writer applies (docs/PERFORMANCE.md).

A driving frame holds ~4,800 floats, and LeRobot's per-episode work loops over them in Python:
- `RunningQuantileStats` builds one 5,000-bin histogram per dimension (`np.histogram`, one call each) and
  then one cumulative sum per dimension *and* quantile: ~1.1 s of a 200-frame episode's 1.8 s commit.
  `exact_histograms` and `exact_quantiles` do the same arithmetic with a few array operations per dimension;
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
    """`RunningQuantileStats._compute_quantiles`, with one cumulative sum and one search per dimension for
    all quantiles instead of one of each per dimension and quantile."""
    targets = np.array([q * self._count for q in self._quantile_list])
    n_bins = self._num_quantile_bins
    out = np.empty((len(targets), len(self._histograms)))
    for i, (hist, edges) in enumerate(zip(self._histograms, self._bin_edges, strict=True)):
        cumsum = np.cumsum(hist)
        idx = np.searchsorted(cumsum, targets)
        inside = np.clip(idx, 1, n_bins - 1)
        before = cumsum[inside - 1]
        in_bin = cumsum[inside] - before
        lo, hi = edges[inside], edges[inside + 1]
        fraction = np.divide(targets - before, in_bin, out=np.zeros_like(targets), where=in_bin != 0)
        value = np.where(in_bin == 0, lo, lo + fraction * (hi - lo))
        out[:, i] = np.where(idx == 0, edges[0], np.where(idx >= n_bins, edges[-1], value))
    return list(out)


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
