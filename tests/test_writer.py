"""ilkit's speed-ups of LeRobot's `save_episode` give exactly LeRobot's own results."""

from __future__ import annotations

import json
from contextlib import contextmanager

import numpy as np
import pytest

from conftest import SHORT


@pytest.fixture(scope="module")
def episode_buffer():
    """A real merge episode as LeRobot's writer buffers it: feature -> (frames, dims) array, (frames,) for
    one-element features."""
    from ilkit.collectors.highway import collector

    env = collector.make_env("merge", images=False, config=SHORT)
    frames = list(collector.storage(collector.run_episode(env, collector.make_expert(), seed=3)))
    features = collector.features(images=False)
    buffer = {k: np.stack([f[k] for f in frames]) for k in features}
    return {k: v.reshape(len(v)) if features[k]["shape"] == (1,) else v for k, v in buffer.items()}, features


@contextmanager
def lerobots_own_stats():
    """LeRobot's own histogram and quantile code, for the duration of the block."""
    from lerobot.datasets.compute_stats import RunningQuantileStats

    from ilkit.datasets import lerobot_speedups

    lerobot_speedups.apply()
    names = ("update_histograms", "compute_quantiles", "adjust_histograms")
    ours = {name: getattr(RunningQuantileStats, f"_{name}") for name in names}
    for name in names:
        setattr(RunningQuantileStats, f"_{name}", lerobot_speedups.ORIGINALS[name])
    try:
        yield
    finally:
        for name in names:
            setattr(RunningQuantileStats, f"_{name}", ours[name])


def _assert_same(ours: dict, theirs: dict, what: str) -> None:
    assert set(ours) == set(theirs) and "q99" in theirs
    for stat in theirs:
        np.testing.assert_array_equal(ours[stat], theirs[stat], err_msg=f"{what} {stat}")


def test_vectorised_stats_equal_lerobots_bit_for_bit(episode_buffer):
    from lerobot.datasets.compute_stats import compute_episode_stats

    from ilkit.datasets import lerobot_speedups

    buffer, features = episode_buffer
    lerobot_speedups.apply()
    ours = compute_episode_stats(buffer, features)
    with lerobots_own_stats():
        theirs = compute_episode_stats(buffer, features)
    assert set(ours) == set(theirs) and "observation.lanes" in ours
    for key in theirs:
        _assert_same(ours[key], theirs[key], key)


def test_vectorised_stats_on_ties_edges_and_constant_columns():
    from lerobot.datasets.compute_stats import get_feature_stats

    from ilkit.datasets import lerobot_speedups

    rng = np.random.default_rng(0)
    batch = np.stack([rng.normal(size=300), np.full(300, 7.0), rng.integers(0, 3, 300).astype(float),
                      np.r_[np.zeros(299), 1e7], rng.uniform(-1, 1, 300)], -1).astype(np.float32)
    lerobot_speedups.apply()
    ours = get_feature_stats(batch, axis=0, keepdims=False)
    with lerobots_own_stats():
        theirs = get_feature_stats(batch, axis=0, keepdims=False)
    _assert_same(ours, theirs, "synthetic")


@pytest.mark.parametrize("scales", [(1.0, 3.0, 0.5), (3.0, 0.5, 0.2)], ids=["widening", "within-range"])
def test_vectorised_stats_over_several_updates(scales):
    """LeRobot's streaming video stats update one tracker batch by batch, re-binning as the range widens;
    ilkit keeps the first batch as bin indices until a second one comes."""
    from lerobot.datasets.compute_stats import RunningQuantileStats

    from ilkit.datasets import lerobot_speedups

    rng = np.random.default_rng(1)
    batches = [rng.normal(scale=s, size=(64, 3)).astype(np.float32) for s in scales]

    def run() -> dict:
        stats = RunningQuantileStats()
        for b in batches:
            stats.update(b)
        return stats.get_statistics()

    lerobot_speedups.apply()
    ours = run()
    with lerobots_own_stats():
        theirs = run()
    _assert_same(ours, theirs, "three updates")


def test_skipped_embedding_returns_what_lerobots_would(episode_buffer):
    import datasets
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    from ilkit.datasets import lerobot_speedups

    buffer, features = episode_buffer
    lerobot_speedups.apply()
    embed = lerobot_speedups.ORIGINALS["embed_images"]
    hf_features = get_hf_features_from_features(features)
    ds = datasets.Dataset.from_dict({k: buffer[k] for k in hf_features}, features=hf_features, split="train")
    skipped = lerobot_speedups.skip_identity_embedding(embed)(ds)
    assert skipped is ds
    theirs, ours = embed(ds).with_format("arrow")[:], ds.with_format("arrow")[:]
    assert theirs.equals(ours)
    meta = {t: json.loads(table.schema.metadata[b"huggingface"]) for t, table in (("theirs", theirs), ("ours", ours))}
    meta["theirs"].pop("fingerprint")  # the id of datasets' map cache, which LeRobot copies into the parquet schema
    assert meta["theirs"] == meta["ours"]


def _assert_same_dataset(ours_root, theirs_root, repo_id: str, n_episodes: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ours, theirs = (LeRobotDataset(repo_id, root=r) for r in (ours_root, theirs_root))
    assert len(list((ours_root / "data").glob("*/*.parquet"))) == 1
    assert ours.meta.total_episodes == theirs.meta.total_episodes == n_episodes
    assert ours.meta.total_frames == theirs.meta.total_frames == len(ours)
    a, b = ours.hf_dataset.with_format("numpy"), theirs.hf_dataset.with_format("numpy")
    assert a.column_names == b.column_names
    for key in a.column_names:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)
    for key in ("episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks"):
        assert list(ours.meta.episodes[key]) == list(theirs.meta.episodes[key]), key
    for i in (0, len(ours) // 2, len(ours) - 1):
        x, y = ours[i], theirs[i]
        assert set(x) == set(y)
        for key in x:
            if hasattr(x[key], "shape"):
                np.testing.assert_array_equal(np.asarray(x[key]), np.asarray(y[key]), err_msg=f"{key} at {i}")


def _writer(root, images: bool, **kw):
    from ilkit.collectors.highway import collector
    from ilkit.datasets.writer import EpisodeWriter

    return EpisodeWriter(root, "local/src", collector.features(images=images), collector.FPS, "x",
                         use_videos=images, collection_meta={}, **kw)


def _episodes(images: bool, seeds):
    from ilkit.collectors.highway import collector

    env, expert = collector.make_env("merge", images=images, config=SHORT), collector.make_expert()
    return [list(collector.storage(collector.run_episode(env, expert, seed))) for seed in seeds]


@pytest.mark.parametrize("images", [False, True])
def test_relayout_gives_the_dataset_lerobots_aggregation_gives(tmp_path, images):
    from lerobot.datasets.aggregate import aggregate_datasets

    from ilkit.datasets.writer import relayout

    src = tmp_path / "src"
    writer = _writer(src, images, compact_as_written=False)
    for frames in _episodes(images, range(3)):
        writer.add_episode(frames, "t", {})
    writer.close(compact_files=False)
    assert len(list((src / "data").glob("*/*.parquet"))) == 3
    aggregate_datasets(["local/src"], "local/src", roots=[src], aggr_root=tmp_path / "theirs")
    relayout(src, tmp_path / "ours")
    _assert_same_dataset(tmp_path / "ours", tmp_path / "theirs", "local/src", 3)


@pytest.mark.parametrize("images", [False, True])
def test_a_resumed_collection_compacted_as_written_is_lerobots_aggregation(tmp_path, images):
    """The writer's compaction, built while it commits (the resumed dataset's episodes first), gives the
    dataset that LeRobot's `aggregate_datasets` makes of the same per-episode files."""
    import shutil

    from lerobot.datasets.aggregate import aggregate_datasets

    first, more = _episodes(images, range(2)), _episodes(images, [7])
    writer = _writer(tmp_path / "start", images, compact_as_written=False)
    for frames in first:
        writer.add_episode(frames, "t", {})
    writer.close(compact_files=False)
    for name in ("ours", "per-episode"):
        shutil.copytree(tmp_path / "start", tmp_path / name)
        writer = _writer(tmp_path / name, images, compact_as_written=name == "ours")
        writer.add_episode(more[0], "t", {})
        writer.close(compact_files=name == "ours")
    assert len(list((tmp_path / "per-episode" / "data").glob("*/*.parquet"))) == 3
    assert not list(tmp_path.glob(".*ilkit-*")), "work or compaction folders left behind"
    aggregate_datasets(["local/src"], "local/src", roots=[tmp_path / "per-episode"], aggr_root=tmp_path / "theirs")
    _assert_same_dataset(tmp_path / "ours", tmp_path / "theirs", "local/src", 3)


def test_linear_features_init_builds_datasets_own_features(merge_dataset):
    import pyarrow.parquet as pq
    from datasets import Image, List, Value
    from datasets.features.features import Features

    from ilkit.datasets import lerobot_speedups

    lerobot_speedups.apply()
    theirs_init = lerobot_speedups.ORIGINALS["features_init"]
    assert Features.__init__ is lerobot_speedups.linear_features_init
    root, _ = merge_dataset
    episode_meta = pq.read_schema(next((root / "meta" / "episodes").rglob("*.parquet")))
    wide = dict(Features.from_arrow_schema(episode_meta))
    odd = {"old_list": [Value("float32")], "nested": {"img": Image(), "v": [[Value("int64")]]},
           "frames": List(Image()), "plain": Value("string")}
    for columns in (wide, odd, {}):
        ours, theirs = Features.__new__(Features), Features.__new__(Features)
        lerobot_speedups.linear_features_init(ours, columns)
        theirs_init(theirs, columns)
        assert list(ours.items()) == list(theirs.items())
        assert ours._column_requires_decoding == theirs._column_requires_decoding
    assert len(wide) > 200
    converted = Features(odd)
    assert converted["old_list"] == List(Value("float32")) and converted["nested"]["v"] == List(List(Value("int64")))
    assert converted._column_requires_decoding == {"old_list": False, "nested": True, "frames": True, "plain": False}
