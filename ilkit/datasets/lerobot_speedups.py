"""Exact speed-ups of LeRobot 0.6's dataset code, which ilkit applies wherever it writes, merges or opens
a dataset (docs/PERFORMANCE.md).

A driving frame holds ~4,800 floats, and LeRobot's per-episode work loops over them in Python:
- `RunningQuantileStats` builds one 5,000-bin histogram per dimension (`np.histogram`, one call each) and
  then one cumulative sum per dimension *and* quantile: ~1.1 s of a 200-frame episode's 1.8 s commit.
  `exact_histograms` and `exact_quantiles` do the same arithmetic with a few array operations per
  dimension. Per-episode statistics update each tracker once, so the first batch stays as bin indices and
  its quantiles come from the sorted indices, with no dense histograms; a second update (LeRobot's
  streaming video statistics) adds it to the dense histograms first;
- `embed_images` runs a row-by-row `datasets.map` on every episode, even when no column holds images;
- Hugging Face `datasets.Features.__init__` re-derives its per-column decoding table after converting each
  column, so building one is quadratic in the column count: ~107 ms for the 279 columns of a driving
  dataset's episode metadata, built dozens of times per commit and per merge. `linear_features_init`
  converts every column, then derives the table once (~2 ms).

All give the libraries' own results (`tests/test_writer.py` compares them with the original code on a real
episode, on edge cases and over several updates): statistics bit for bit, the same parquet table and the
same `Features`. The one difference: the table's schema metadata lacks the cache fingerprint that
`datasets.map` adds.
"""

from __future__ import annotations

import numpy as np


def _bin_indices(edges: list[np.ndarray], batch: np.ndarray, n_bins: int) -> np.ndarray:
    """The `np.histogram` bin of each value, per dimension: bins [e_j, e_j+1), the last one closed; `n_bins`
    for values outside the edges, which `np.histogram` drops."""
    idx = np.empty(batch.shape, np.int64)
    for i, e in enumerate(edges):
        idx[:, i] = np.searchsorted(e, batch[:, i], side="right") - 1
    last = np.array([e[-1] for e in edges])
    idx[batch == last] = n_bins - 1
    idx[(idx < 0) | (idx >= n_bins)] = n_bins
    return idx


def _flush_first_batch(self) -> None:
    """Add the first batch, kept as bin indices, to the dense histograms."""
    first = self.__dict__.pop("_first_bins", None)
    if first is not None:
        n_bins = self._num_quantile_bins
        for i in range(first.shape[1]):
            col = first[:, i]
            self._histograms[i] += np.bincount(col[col < n_bins], minlength=n_bins)


def exact_histograms(self, batch: np.ndarray) -> None:
    """`RunningQuantileStats._update_histograms`: `np.histogram(batch[:, i], bins=self._bin_edges[i])` per
    dimension. The first batch is kept as bin indices: LeRobot's per-episode statistics make one update
    only, and their quantiles follow from the sorted indices (`exact_quantiles`) without dense histograms."""
    idx = _bin_indices(self._bin_edges, batch, self._num_quantile_bins)
    if self._count == len(batch):
        self._first_bins = idx
        return
    _flush_first_batch(self)
    n_bins = self._num_quantile_bins
    for i in range(idx.shape[1]):
        col = idx[:, i]
        self._histograms[i] += np.bincount(col[col < n_bins], minlength=n_bins)


def flushing_adjust(adjust):
    """`RunningQuantileStats._adjust_histograms`, which re-bins the dense histograms: the first batch first."""

    def _adjust_histograms(self) -> None:
        _flush_first_batch(self)
        adjust(self)

    return _adjust_histograms


def _first_batch_quantiles(self, targets: np.ndarray) -> np.ndarray:
    """The quantiles of `_compute_quantiles` when the histograms hold one batch, from its sorted bin indices:
    the cumulative histogram at bin b is the number of indices <= b."""
    n_bins = self._num_quantile_bins
    bins = np.sort(self._first_bins, axis=0)  # out-of-range values hold n_bins and sort last
    kept = (bins < n_bins).sum(axis=0)
    cols = np.arange(bins.shape[1])
    first_edge = np.array([e[0] for e in self._bin_edges])
    last_edge = np.array([e[-1] for e in self._bin_edges])
    out = np.empty((len(targets), bins.shape[1]))
    for j, t in enumerate(targets):
        # np.searchsorted(cumsum, t): the first bin whose cumulative count (an integer) reaches t
        if t <= 0:
            idx = np.zeros(bins.shape[1], np.int64)
        else:
            k = int(np.ceil(t))
            idx = np.where(k <= kept, bins[min(k, len(bins)) - 1, cols], n_bins)
        inside = np.clip(idx, 1, n_bins - 1)
        before = (bins < inside).sum(axis=0).astype(np.float64)
        in_bin = (bins == inside).sum(axis=0).astype(np.float64)
        lo = np.array([e[i] for e, i in zip(self._bin_edges, inside)])
        hi = np.array([e[i + 1] for e, i in zip(self._bin_edges, inside)])
        fraction = np.divide(t - before, in_bin, out=np.zeros_like(before), where=in_bin != 0)
        value = np.where(in_bin == 0, lo, lo + fraction * (hi - lo))
        out[j] = np.where(idx == 0, first_edge, np.where(idx >= n_bins, last_edge, value))
    return out


def exact_quantiles(self) -> list[np.ndarray]:
    """`RunningQuantileStats._compute_quantiles`, with one cumulative sum and one search per dimension for
    all quantiles instead of one of each per dimension and quantile (or none, for a single batch)."""
    targets = np.array([q * self._count for q in self._quantile_list])
    if "_first_bins" in self.__dict__:
        return list(_first_batch_quantiles(self, targets))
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


def linear_features_init(*args, **kwargs) -> None:
    """`datasets.Features.__init__` with the same result (old-style `[feature]` lists become `List`, then
    the decoding table of every column), deriving the table once instead of once per column."""
    from datasets.features.features import List, _visit, require_decoding

    if not args:
        raise TypeError("descriptor '__init__' of 'Features' object needs an argument")
    self, *args = args
    dict.__init__(self, *args, **kwargs)

    def check_old_list(feature):
        return List(_visit(feature[0], check_old_list)) if isinstance(feature, list) else feature

    for column, feature in self.items():
        dict.__setitem__(self, column, _visit(feature, check_old_list))
    self._column_requires_decoding = {column: require_decoding(f) for column, f in self.items()}


ORIGINALS: dict[str, object] = {}  # the libraries' own functions, kept for the equivalence tests


def apply() -> None:
    """Install the speed-ups into LeRobot and `datasets` (idempotent)."""
    from datasets.features.features import Features
    from lerobot.datasets import dataset_writer
    from lerobot.datasets.compute_stats import RunningQuantileStats

    if ORIGINALS:
        return
    ORIGINALS.update(update_histograms=RunningQuantileStats._update_histograms,
                     compute_quantiles=RunningQuantileStats._compute_quantiles,
                     adjust_histograms=RunningQuantileStats._adjust_histograms,
                     embed_images=dataset_writer.embed_images, features_init=Features.__init__)
    RunningQuantileStats._update_histograms = exact_histograms
    RunningQuantileStats._compute_quantiles = exact_quantiles
    RunningQuantileStats._adjust_histograms = flushing_adjust(RunningQuantileStats._adjust_histograms)
    dataset_writer.embed_images = skip_identity_embedding(dataset_writer.embed_images)
    Features.__init__ = linear_features_init
