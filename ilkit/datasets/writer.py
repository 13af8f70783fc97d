"""Interrupt-safe episode writer on top of LeRobot's `LeRobotDataset.create/resume/save_episode/finalize`.

LeRobot leaves an unreadable dataset when `finalize()` never runs (shared/notes/lerobot_0.6.md). ilkit keeps
two folders:

- a hidden *work* folder where one LeRobot writer stays open for the whole collection. Its file-size limits
  are set so low that every episode starts new data, video and episode-metadata files, and after each
  `save_episode` the writer's open parquet files are closed. Files of a completed episode are therefore
  never written again;
- the dataset folder itself, which after every episode is replaced by a snapshot of the work folder:
  hard links to the immutable files, copies of the few files LeRobot rewrites in place (`meta/*.json`,
  `meta/tasks.parquet`, ilkit's episode log), swapped in with one atomic `renameat2(RENAME_EXCHANGE)`.

So at any instant, even under SIGKILL, the dataset folder is a finalized LeRobot dataset holding every
completed episode. While it commits, the writer also appends each episode to a compacted copy in LeRobot's
usual large files (`Relayout`); `close()` finalizes the work folder and swaps that copy in. A stale work or
compaction folder left by a kill is discarded on the next open, and the writer resumes from the dataset
folder.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing as mp
import os
import queue
import shutil
import signal
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ilkit.datasets import lerobot_speedups

ILKIT_EPISODES = "meta/ilkit_episodes.jsonl"
ILKIT_COLLECTION = "meta/ilkit_collection.json"
_IMMUTABLE = ("data/", "videos/", "meta/episodes/")
_RENAME_EXCHANGE = 2
_ONE_EPISODE_PER_FILE_MB = 1e-6
# Frames are added far faster than real time; LeRobot's default queue (30) drops frames when the encoder
# lags (a busy CPU), which would misalign video and data. A whole episode fits in this one.
_ENCODER_QUEUE = 8192


def exchange(a: Path, b: Path) -> None:
    """Atomically swap two paths (Linux renameat2)."""
    libc = ctypes.CDLL(None, use_errno=True)
    at_fdcwd = -100
    if libc.renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"renameat2 exchange {a} <-> {b} failed: {os.strerror(err)}")


def publish(src: Path, dst: Path) -> None:
    """Make `dst` an exact snapshot of `src` in one atomic step (immutable files are hard-linked)."""
    stage = dst.parent / f".{dst.name}.ilkit-stage"
    shutil.rmtree(stage, ignore_errors=True)

    def link_or_copy(s: str, d: str) -> None:
        if Path(s).relative_to(src).as_posix().startswith(_IMMUTABLE):
            os.link(s, d)
        else:
            shutil.copy2(s, d)

    shutil.copytree(src, stage, copy_function=link_or_copy, ignore=shutil.ignore_patterns("images"))
    if dst.exists():
        exchange(stage, dst)
        shutil.rmtree(stage)
    else:
        stage.rename(dst)


def shards_dir(root: Path) -> Path:
    """Where `ilkit collect --workers N` keeps its workers' datasets until they are merged into `root`."""
    return root.parent / f".{root.name}.ilkit-shards"


def completed_shards(root: Path) -> list[Path]:
    """The worker shards of `root` that hold at least one committed episode."""
    sdir = shards_dir(root)
    return sorted(p for p in sdir.glob("shard-*") if (p / "meta" / "info.json").exists()) if sdir.exists() else []


def read_episode_log(root: Path) -> list[dict[str, Any]]:
    path = Path(root) / ILKIT_EPISODES
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def read_collection_meta(root: Path) -> dict[str, Any]:
    path = Path(root) / ILKIT_COLLECTION
    return json.loads(path.read_text()) if path.exists() else {}


def to_jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def _fix_episode_meta_locations(root: Path) -> None:
    """Point each episode's `meta/episodes/{chunk,file}_index` at the metadata file that holds it.

    LeRobot 0.6's `aggregate_datasets` copies these columns from the sources unchanged, so after merging
    one-episode files they name files that no longer exist; `LeRobotDataset.resume` then continues the
    numbering from them and the next aggregation fails on the missing file."""
    import pandas as pd

    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        df = pd.read_parquet(path)
        chunk, file = int(path.parent.name.split("-")[1]), int(path.stem.split("-")[1])
        if (df["meta/episodes/chunk_index"] != chunk).any() or (df["meta/episodes/file_index"] != file).any():
            df["meta/episodes/chunk_index"] = chunk
            df["meta/episodes/file_index"] = file
            df.to_parquet(path, index=False)


class _Rotation:
    """(chunk, file) of items packed in order into files of up to `max_mb`, by LeRobot's rotation rule."""

    def __init__(self, max_mb: float, chunks_size: int) -> None:
        self.max_mb, self.chunks_size = max_mb, chunks_size
        self.where: tuple[int, int] | None = None
        self.used = 0.0

    def place(self, mb: float) -> tuple[int, int]:
        from lerobot.datasets.utils import update_chunk_file_indices

        if self.where is None:
            self.where = (0, 0)
        elif self.used + mb >= self.max_mb:
            self.where, self.used = update_chunk_file_indices(*self.where, self.chunks_size), 0.0
        self.used += mb
        return self.where


def _data_path(root: Path, where: tuple[int, int]) -> Path:
    from lerobot.datasets.utils import DEFAULT_DATA_PATH

    return root / DEFAULT_DATA_PATH.format(chunk_index=where[0], file_index=where[1])


def episode_rows(src: Path, meta_file: Path | None = None) -> list[tuple[Any, float]]:
    """(one-row episode-metadata table, its share of the metadata file in MB) for each episode of `src` in
    order, or only for those in `meta_file`."""
    import pyarrow.parquet as pq

    files = [meta_file] if meta_file else sorted((src / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    tables = [(pq.read_table(p), p.stat().st_size / 1e6) for p in files]
    rows = [(t.slice(i, 1), mb / t.num_rows) for t, mb in tables for i in range(t.num_rows)]
    return sorted(rows, key=lambda r: r[0]["episode_index"][0].as_py())


class Relayout:
    """Writes the episodes of a dataset, in order, into data and episode-metadata files of LeRobot's default
    sizes: what LeRobot's `aggregate_datasets` of one source gives (`tests/test_writer.py`), in one linear
    pass. `aggregate_datasets` re-reads and re-converts the growing output file for every input file, so its
    time grows with the square of the episodes (docs/PERFORMANCE.md).

    The writer adds each episode as it is committed, one row group per episode as LeRobot writes them, so
    closing a collection only writes the episode metadata and links the videos (unchanged)."""

    def __init__(self, out: Path, chunks_size: int) -> None:
        from lerobot.datasets.utils import DEFAULT_DATA_FILE_SIZE_IN_MB

        shutil.rmtree(out, ignore_errors=True)
        self.out, self.chunks_size = out, chunks_size
        self._data = _Rotation(DEFAULT_DATA_FILE_SIZE_IN_MB, chunks_size)
        self._writer = self._writer_of = None
        self._source: tuple[Path | None, Any] = (None, None)
        self._episodes: list[Any] = []
        self._data_where: list[tuple[int, int]] = []
        self._meta_mb = 0.0

    def add(self, src: Path, episode, meta_mb: float) -> None:
        """Append one episode of `src`, given by its one-row episode-metadata table."""
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        path = _data_path(src, (episode["data/chunk_index"][0].as_py(), episode["data/file_index"][0].as_py()))
        if self._source[0] != path:
            self._source = (path, pq.read_table(path))
        table = self._source[1]
        part = table.filter(pc.equal(table["episode_index"], episode["episode_index"][0]))
        dst = self._data.place(path.stat().st_size / 1e6 * part.num_rows / table.num_rows)
        if self._writer_of != dst:
            self._close_data()
            _data_path(self.out, dst).parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(_data_path(self.out, dst), schema=part.schema, compression="snappy",
                                            use_dictionary=True)
            self._writer_of = dst
        self._writer.write_table(part)  # one row group per episode
        self._episodes.append(episode)
        self._data_where.append(dst)
        self._meta_mb += meta_mb

    def _close_data(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer = self._writer_of = None

    def abort(self) -> None:
        self._close_data()
        shutil.rmtree(self.out, ignore_errors=True)

    def finish(self, src: Path) -> None:
        """Write the episode metadata and info, and copy or link the rest of `src`, whose episodes were added."""
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq
        from lerobot.datasets.utils import (DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_EPISODES_PATH,
                                            DEFAULT_VIDEO_FILE_SIZE_IN_MB)

        self._close_data()
        episodes = pa.concat_tables(self._episodes, promote_options="permissive")
        n = episodes.num_rows
        meta = _Rotation(DEFAULT_DATA_FILE_SIZE_IN_MB, self.chunks_size)
        meta_where = [meta.place(self._meta_mb / max(n, 1)) for _ in range(n)]
        for name, values in (("data/chunk_index", [c for c, _ in self._data_where]),
                             ("data/file_index", [f for _, f in self._data_where]),
                             ("meta/episodes/chunk_index", [c for c, _ in meta_where]),
                             ("meta/episodes/file_index", [f for _, f in meta_where])):
            i = episodes.schema.get_field_index(name)
            episodes = episodes.set_column(i, episodes.schema.field(i), pa.array(values, episodes.schema.field(i).type))
        for dst in dict.fromkeys(meta_where):
            rows = pc.and_(pc.equal(episodes["meta/episodes/chunk_index"], dst[0]),
                           pc.equal(episodes["meta/episodes/file_index"], dst[1]))
            path = self.out / DEFAULT_EPISODES_PATH.format(chunk_index=dst[0], file_index=dst[1])
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(episodes.filter(rows), path)

        info = json.loads((src / "meta" / "info.json").read_text())
        info.update(data_files_size_in_mb=DEFAULT_DATA_FILE_SIZE_IN_MB, video_files_size_in_mb=DEFAULT_VIDEO_FILE_SIZE_IN_MB)
        (self.out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        for name in ("stats.json", "tasks.parquet"):
            shutil.copy2(src / "meta" / name, self.out / "meta" / name)
        if (src / "videos").exists():
            shutil.copytree(src / "videos", self.out / "videos", copy_function=os.link)


def relayout(src: Path, out: Path) -> None:
    """Copy the dataset at `src` to `out` with LeRobot's default data and episode-metadata file sizes."""
    layout = Relayout(out, json.loads((src / "meta" / "info.json").read_text())["chunks_size"])
    for episode, meta_mb in episode_rows(src):
        layout.add(src, episode, meta_mb)
    layout.finish(src)


def _install(out: Path, root: Path, sources: list[Path]) -> None:
    """Give the compacted dataset at `out` the sources' episode log and collection record, and swap it in."""
    log = [e for src in sources for e in read_episode_log(src)]
    for i, e in enumerate(log):
        e["episode_index"] = i
    (out / ILKIT_EPISODES).write_text("".join(json.dumps(e) + "\n" for e in log))
    shutil.copy2(sources[0] / ILKIT_COLLECTION, out / ILKIT_COLLECTION)
    if root.exists():
        exchange(out, root)
        shutil.rmtree(out)
    else:
        out.rename(root)


def compact(root: Path, repo_id: str, sources: list[Path] | None = None) -> None:
    """Rewrite `sources` (default: `root` itself) into `root` with LeRobot's default file sizes, atomically.

    One source is rewritten by `relayout`; several (worker shards) are merged by LeRobot's `aggregate_datasets`."""
    sources = sources or [root]
    out = root.parent / f".{root.name}.ilkit-compact"
    shutil.rmtree(out, ignore_errors=True)
    if len(sources) == 1:
        relayout(sources[0], out)
    else:
        from lerobot.datasets.aggregate import aggregate_datasets

        lerobot_speedups.apply()
        aggregate_datasets([repo_id] * len(sources), repo_id, roots=sources, aggr_root=out)
        _fix_episode_meta_locations(out)
    _install(out, root, sources)


class EpisodeWriter:
    """Appends whole episodes to the LeRobot dataset at `root`; each `add_episode` is one atomic commit."""

    def __init__(self, root: Path, repo_id: str, features: dict, fps: int, robot_type: str,
                 use_videos: bool, collection_meta: dict[str, Any], compact_as_written: bool = True) -> None:
        import av.logging
        import datasets
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        datasets.disable_progress_bars()  # one per saved episode otherwise
        av.logging.set_level(av.logging.ERROR)  # libav's per-file "moving the moov atom" notices
        lerobot_speedups.apply()
        self.root = Path(root)
        self.repo_id = repo_id
        self.work = self.root.parent / f".{self.root.name}.ilkit-work"
        shutil.rmtree(self.work, ignore_errors=True)
        if self.root.exists():
            publish(self.root, self.work)
            self.ds = LeRobotDataset.resume(repo_id, root=self.work, streaming_encoding=use_videos,
                                            encoder_queue_maxsize=_ENCODER_QUEUE)
        else:
            self.ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=self.work,
                                            robot_type=robot_type, use_videos=use_videos,
                                            streaming_encoding=use_videos, metadata_buffer_size=1,
                                            encoder_queue_maxsize=_ENCODER_QUEUE)
            (self.work / ILKIT_COLLECTION).write_text(json.dumps(to_jsonable(collection_meta), indent=2))
        self.ds.meta._metadata_buffer_size = 1
        self.ds.meta.update_chunk_settings(data_files_size_in_mb=_ONE_EPISODE_PER_FILE_MB,
                                           video_files_size_in_mb=_ONE_EPISODE_PER_FILE_MB)
        self.added = 0
        self.layout = None  # the compacted dataset, built as episodes are committed (`close` swaps it in)
        if compact_as_written:
            self.layout = Relayout(self.root.parent / f".{self.root.name}.ilkit-compact", self.ds.meta.chunks_size)
            for episode, meta_mb in episode_rows(self.work):
                self.layout.add(self.work, episode, meta_mb)

    def add_episode(self, frames: list[dict[str, Any]], task: str, episode_meta: dict[str, Any]) -> None:
        for frame in frames:
            self.ds.add_frame({**frame, "task": task})
        self.ds.save_episode()
        self.ds.writer.close_writer()
        self.ds.meta._close_writer()
        meta = to_jsonable({"episode_index": self.ds.meta.total_episodes - 1, **episode_meta})
        with open(self.work / ILKIT_EPISODES, "a") as f:
            f.write(json.dumps(meta) + "\n")
        publish(self.work, self.root)
        self.added += 1
        if self.layout is not None:
            from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

            latest = self.ds.meta.latest_episode
            meta_file = self.work / DEFAULT_EPISODES_PATH.format(chunk_index=latest["meta/episodes/chunk_index"][0],
                                                                 file_index=latest["meta/episodes/file_index"][0])
            for episode, meta_mb in episode_rows(self.work, meta_file):
                self.layout.add(self.work, episode, meta_mb)

    def abort(self) -> None:
        """Drop the unfinished episode; the dataset folder keeps every completed one."""
        if self.layout is not None:
            self.layout.abort()
        shutil.rmtree(self.work, ignore_errors=True)

    def close(self, compact_files: bool = True) -> None:
        """Finalize; with `compact_files`, swap in LeRobot's usual large files instead of per-episode ones."""
        self.ds.finalize()
        if self.added and compact_files:
            if self.layout is not None:
                self.layout.finish(self.work)
                _install(self.layout.out, self.root, [self.work])
            else:
                compact(self.root, self.repo_id)
        elif self.layout is not None:
            self.layout.abort()
        shutil.rmtree(self.work, ignore_errors=True)


class InlineWriter:
    """Commits each episode in the caller's process: for parallel workers, which already fill every core."""

    def __init__(self, writer: EpisodeWriter, on_commit: Callable[[Any], None]) -> None:
        self.writer, self.on_commit = writer, on_commit

    def add_episode(self, frames: list[dict[str, Any]], task: str, episode_meta: dict[str, Any], msg: Any) -> None:
        self.writer.add_episode(frames, task, episode_meta)
        self.on_commit(msg)

    def close(self, compact_files: bool = True) -> None:
        self.writer.close(compact_files=compact_files)

    def abort(self) -> None:
        self.writer.abort()


def die_with_parent() -> None:
    """Have the kernel SIGKILL this process when its parent dies, so a killed collection leaves no writer behind."""
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    parent = mp.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before the request took effect
        os._exit(1)


def _serve(factory: Callable[[], EpisodeWriter], inbox, outbox) -> None:
    """The writer process: builds the `EpisodeWriter` and runs the parent's commands in order, one reply each."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which says what to do
    die_with_parent()
    try:
        writer = factory()
    except BaseException:
        outbox.put(("error", traceback.format_exc()))
        return
    outbox.put(("ready", None))
    while True:
        cmd, args = inbox.get()
        try:
            getattr(writer, cmd)(*args)
        except BaseException:
            outbox.put(("error", traceback.format_exc()))
            writer.abort()
            return
        outbox.put((cmd, None))
        if cmd in ("close", "abort"):
            exit_now(outbox)


def exit_now(*queues) -> None:
    """End a finished collection process without the interpreter's teardown, which takes ~1.7 s once torch
    is loaded; its files are all closed by then. The queues' pending messages are sent first."""
    for q in queues:
        q.close()
        q.join_thread()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


class ProcessWriter:
    """Commits episodes in a separate process, so LeRobot's writing runs on another core while the next
    episodes simulate (LeRobot's per-episode work holds the GIL, so a thread would barely overlap).

    `factory` (picklable, called in the writer process) builds the `EpisodeWriter`. Up to `in_flight`
    episodes wait for their commit: the writer process needs a few seconds to start (it imports LeRobot and
    torch), and the simulation goes on meanwhile; once started, the writer commits faster than episodes are
    simulated. `on_commit(msg)` is called in the caller's process once an episode is committed, so progress
    counts committed episodes.
    """

    def __init__(self, factory: Callable[[], EpisodeWriter], on_commit: Callable[[Any], None],
                 in_flight: int = 4) -> None:
        ctx = mp.get_context("spawn")
        self._inbox, self._outbox = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_serve, args=(factory, self._inbox, self._outbox), name="ilkit-writer")
        self._proc.start()
        self.on_commit = on_commit
        self.in_flight = in_flight
        self._ready = False
        self._failed = False
        self._pending: list[Any] = []

    def _reply(self, block: bool = True) -> bool:
        """Handle the writer's next reply (readiness or a commit); False if none came (`block=False`)."""
        while True:
            try:
                kind, detail = self._outbox.get(timeout=1.0) if block else self._outbox.get_nowait()
            except queue.Empty:
                if not self._proc.is_alive():
                    self._failed = True
                    raise RuntimeError(f"the dataset writer process died (exit code {self._proc.exitcode}); "
                                       "completed episodes are kept") from None
                if not block:
                    return False
                continue
            if kind == "error":
                self._failed = True
                raise RuntimeError(f"the dataset writer failed; completed episodes are kept:\n{detail}")
            if not self._ready:
                self._ready = True
            elif self._pending:
                self.on_commit(self._pending.pop(0))
            return True

    def wait(self, in_flight: int = 0) -> None:
        """Handle the replies already there, then block until at most `in_flight` episodes are uncommitted
        (for 0, also until the writer is ready)."""
        while self._reply(block=False):
            pass
        while len(self._pending) > in_flight or not (in_flight or self._ready):
            self._reply()

    def add_episode(self, frames: list[dict[str, Any]], task: str, episode_meta: dict[str, Any], msg: Any) -> None:
        self.wait(self.in_flight - 1)
        self._inbox.put(("add_episode", (frames, task, episode_meta)))
        self._pending.append(msg)

    def close(self, compact_files: bool = True) -> None:
        self.wait()
        self._inbox.put(("close", (compact_files,)))
        self._reply()
        self._proc.join()

    def abort(self) -> None:
        """Finish the commits in flight (fully simulated episodes are kept), then drop the work folder."""
        try:
            if not self._failed:
                self.wait()
        finally:
            if self._proc.is_alive():
                self._inbox.put(("abort", ()))
                self._proc.join(timeout=60)
            if self._proc.is_alive():
                self._proc.kill()
