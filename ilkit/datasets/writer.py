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
completed episode. `close()` finalizes the work folder and compacts the per-episode files into LeRobot's
usual large files with `aggregate_datasets`. A stale work folder left by a kill is discarded on the next
open, and the writer resumes from the dataset folder.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing as mp
import os
import queue
import shutil
import signal
import traceback
from collections import Counter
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


def _place(sizes: list[float], max_mb: float, chunks_size: int) -> list[tuple[int, int]]:
    """(chunk, file) of each item packed in order into files of up to `max_mb`, by LeRobot's rotation rule."""
    from lerobot.datasets.utils import update_chunk_file_indices

    where, chunk, file, used = [], 0, 0, 0.0
    for mb in sizes:
        if where and used + mb >= max_mb:
            (chunk, file), used = update_chunk_file_indices(chunk, file, chunks_size), 0.0
        where.append((chunk, file))
        used += mb
    return where


def relayout(src: Path, out: Path) -> None:
    """Copy the dataset at `src` to `out` with LeRobot's default data and episode-metadata file sizes.

    The same result as LeRobot's `aggregate_datasets` of one source (`tests/test_writer.py`), in one linear
    pass: `aggregate_datasets` re-reads and re-converts the growing output file for every input file, so its
    time grows with the square of the episodes (docs/PERFORMANCE.md). Videos are hard-linked unchanged."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    from lerobot.datasets.utils import (DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_DATA_PATH, DEFAULT_EPISODES_PATH,
                                        DEFAULT_VIDEO_FILE_SIZE_IN_MB)

    info = json.loads((src / "meta" / "info.json").read_text())
    meta_files = sorted((src / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    episodes = pa.concat_tables([pq.read_table(p) for p in meta_files], promote_options="permissive")
    episodes = episodes.take(pc.sort_indices(episodes, [("episode_index", "ascending")]))
    n = episodes.num_rows
    src_files = list(zip(episodes["data/chunk_index"].to_pylist(), episodes["data/file_index"].to_pylist()))
    lengths = episodes["length"].to_pylist()

    def data_path(root: Path, where: tuple[int, int]) -> Path:
        return root / DEFAULT_DATA_PATH.format(chunk_index=where[0], file_index=where[1])

    rows_in = Counter()
    for f, length in zip(src_files, lengths):
        rows_in[f] += length
    sizes = [data_path(src, f).stat().st_size / 1e6 * length / rows_in[f] for f, length in zip(src_files, lengths)]
    data_where = _place(sizes, DEFAULT_DATA_FILE_SIZE_IN_MB, info["chunks_size"])
    writer = writer_of = table = table_of = None
    for ep, f, dst in zip(episodes["episode_index"].to_pylist(), src_files, data_where):
        if table_of != f:
            table, table_of = pq.read_table(data_path(src, f)), f
        part = table.filter(pc.equal(table["episode_index"], ep))
        if writer_of != dst:
            if writer is not None:
                writer.close()
            data_path(out, dst).parent.mkdir(parents=True, exist_ok=True)
            writer = pq.ParquetWriter(data_path(out, dst), schema=part.schema, compression="snappy", use_dictionary=True)
            writer_of = dst
        writer.write_table(part)  # one row group per episode, as LeRobot writes them
    if writer is not None:
        writer.close()

    meta_mb = sum(p.stat().st_size for p in meta_files) / 1e6 / max(n, 1)
    meta_where = _place([meta_mb] * n, DEFAULT_DATA_FILE_SIZE_IN_MB, info["chunks_size"])
    for name, values in (("data/chunk_index", [c for c, _ in data_where]), ("data/file_index", [f for _, f in data_where]),
                         ("meta/episodes/chunk_index", [c for c, _ in meta_where]),
                         ("meta/episodes/file_index", [f for _, f in meta_where])):
        i = episodes.schema.get_field_index(name)
        episodes = episodes.set_column(i, episodes.schema.field(i), pa.array(values, episodes.schema.field(i).type))
    for dst in dict.fromkeys(meta_where):
        rows = pc.and_(pc.equal(episodes["meta/episodes/chunk_index"], dst[0]),
                       pc.equal(episodes["meta/episodes/file_index"], dst[1]))
        path = out / DEFAULT_EPISODES_PATH.format(chunk_index=dst[0], file_index=dst[1])
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(episodes.filter(rows), path)

    info.update(data_files_size_in_mb=DEFAULT_DATA_FILE_SIZE_IN_MB, video_files_size_in_mb=DEFAULT_VIDEO_FILE_SIZE_IN_MB)
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    for name in ("stats.json", "tasks.parquet"):
        shutil.copy2(src / "meta" / name, out / "meta" / name)
    if (src / "videos").exists():
        shutil.copytree(src / "videos", out / "videos", copy_function=os.link)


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

        aggregate_datasets([repo_id] * len(sources), repo_id, roots=sources, aggr_root=out)
        _fix_episode_meta_locations(out)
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


class EpisodeWriter:
    """Appends whole episodes to the LeRobot dataset at `root`; each `add_episode` is one atomic commit."""

    def __init__(self, root: Path, repo_id: str, features: dict, fps: int, robot_type: str,
                 use_videos: bool, collection_meta: dict[str, Any]) -> None:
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

    def abort(self) -> None:
        """Drop the unfinished episode; the dataset folder keeps every completed one."""
        shutil.rmtree(self.work, ignore_errors=True)

    def close(self, compact_files: bool = True) -> None:
        """Finalize; with `compact_files`, merge the per-episode files into LeRobot's usual large files."""
        self.ds.finalize()
        if self.added and compact_files:
            compact(self.root, self.repo_id)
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
            return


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
