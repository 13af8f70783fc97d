"""Time: split streams into segments (gaps, markers), lay a frame grid, sample every feature as-of each frame."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ilkit.datasets.mcap.config import ImportConfig
from ilkit.datasets.mcap.reader import Stream


@dataclass
class SampledEpisode:
    """Frames of one episode: per feature key, one value per frame (None: optional feature not yet seen)."""

    times: np.ndarray  # ns, the instant each frame samples
    values: dict[str, list[Any]]
    segment: int


@dataclass
class SampleCounts:
    stale: Counter = field(default_factory=Counter)  # per feature: frames where it was missing or too old
    dropped_frames: int = 0
    ended_episodes: int = 0  # episodes ended early by on_stale: end
    gaps: int = 0
    markers: int = 0
    short_episodes: int = 0  # runs shorter than min_frames, discarded
    reference_missing: int = 0  # reference grid: ticks without a reference message within tolerance


def _segments(streams: dict[str, Stream], markers: np.ndarray, cfg: ImportConfig,
              counts: SampleCounts) -> list[tuple[int, int]]:
    """[start, end] ns intervals covered by every required stream, cut at gaps > max_gap and at markers."""
    required = [f.key for f in cfg.features if f.required and f.key in streams]
    start = max(int(streams[k].stamps[0]) for k in required)
    end = min(int(streams[k].stamps[-1]) for k in required)
    holes = []
    for k in required:
        s = streams[k].stamps
        big = np.nonzero(np.diff(s) > cfg.max_gap * 1e9)[0]
        holes += [(int(s[i]), int(s[i + 1])) for i in big]
    cuts = sorted(int(m) for m in markers if start < m <= end)
    counts.markers = len(cuts)
    pieces = [(start, end)]
    for a, b in sorted(holes):
        pieces = [p for lo, hi in pieces for p in ((lo, min(hi, a)), (max(lo, b), hi)) if p[0] <= p[1]]
    counts.gaps = len(pieces) - 1
    for m in cuts:
        pieces = [p for lo, hi in pieces for p in ((lo, min(hi, m - 1)), (max(lo, m), hi)) if p[0] <= p[1]]
    # a segment's grid starts once every required stream has a message at or before the frame
    out = []
    for lo, hi in pieces:
        firsts = []
        for k in required:
            s = streams[k].stamps
            i = np.searchsorted(s, lo, side="right")
            firsts.append(lo if i > 0 else int(s[0]))
        if max(firsts) <= hi:
            out.append((max(firsts), hi))
    return out


def _grid(lo: int, hi: int, streams: dict[str, Stream], cfg: ImportConfig,
          counts: SampleCounts) -> tuple[np.ndarray, np.ndarray]:
    """Frame instants in [lo, hi] and whether each is valid (reference grid: a reference message near the tick)."""
    period = 1e9 / cfg.fps
    if cfg.grid == "reference":  # anchor the ticks on the segment's first reference message
        ref = streams[cfg.reference].stamps
        first = np.searchsorted(ref, lo)
        if first == len(ref) or ref[first] > hi:
            return np.zeros(0, np.int64), np.zeros(0, bool)
        lo = int(ref[first])
    n = int(np.floor((hi - lo) / period + 1e-9)) + 1
    ticks = lo + np.round(np.arange(n) * period).astype(np.int64)
    if cfg.grid == "uniform":
        return ticks, np.ones(n, bool)
    i = np.clip(np.searchsorted(ref, ticks), 1, len(ref) - 1)
    nearest = np.where(np.abs(ref[i - 1] - ticks) <= np.abs(ref[i] - ticks), ref[i - 1], ref[i])
    ok = np.abs(nearest - ticks) <= cfg.tolerance * 1e9
    counts.reference_missing += int((~ok).sum())
    return np.where(ok, nearest, ticks), ok


def sample(streams: dict[str, Stream], markers: np.ndarray, cfg: ImportConfig) -> tuple[list[SampledEpisode],
                                                                                          SampleCounts]:
    """Episodes of as-of samples: frame t takes each feature's latest message with stamp <= t, if it is at most
    `max_age` old. A frame with a missing or stale required feature is dropped (the episode is cut there) or ends
    the episode (`on_stale`); runs shorter than `min_frames` are discarded."""
    counts = SampleCounts()
    episodes: list[SampledEpisode] = []
    maps = [f for f in cfg.features if f.key in streams]
    for seg, (lo, hi) in enumerate(_segments(streams, markers, cfg, counts)):
        times, valid = _grid(lo, hi, streams, cfg, counts)
        idx, fresh = {}, {}
        for f in maps:
            s = streams[f.key].stamps
            idx[f.key] = np.searchsorted(s, times, side="right") - 1
            fresh[f.key] = (idx[f.key] >= 0) & (times - s[np.maximum(idx[f.key], 0)] <= f.max_age * 1e9)
        good = valid.copy()
        for f in maps:
            if f.required:
                counts.stale[f.key] += int((valid & ~fresh[f.key]).sum())
                good &= fresh[f.key]
        if cfg.on_stale == "end" and not good.all():
            first_bad = int(np.argmin(good))
            counts.ended_episodes += 1
            counts.dropped_frames += len(good) - first_bad
            good[first_bad:] = False
        else:
            counts.dropped_frames += int((~good).sum())
        # contiguous runs of good frames
        edges = np.diff(np.concatenate([[0], good.astype(np.int8), [0]]))
        for a, b in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            if b - a < cfg.min_frames:
                counts.short_episodes += 1
                continue
            values = {}
            for f in maps:
                vals = streams[f.key].values
                values[f.key] = [vals[i] if i >= 0 else None for i in idx[f.key][a:b]]
            episodes.append(SampledEpisode(times[a:b], values, seg))
    return episodes, counts
