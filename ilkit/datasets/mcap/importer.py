"""`ilkit import mcap`: MCAP files -> one LeRobot dataset, written all-or-nothing through `EpisodeWriter`."""

from __future__ import annotations

import shutil
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ilkit.datasets.mcap.config import ImportConfig, McapInputError


@dataclass
class FileResult:
    path: str
    episodes: list[tuple[list[dict], dict[str, Any]]]  # (frames, episode metadata)
    messages: int
    counts: dict[str, Any]


@dataclass
class ImportReport:
    root: Path
    files: int = 0
    episodes: int = 0
    frames: int = 0
    messages: int = 0
    skipped_files: list[str] = field(default_factory=list)
    counts: Counter = field(default_factory=Counter)

    def summary(self) -> str:
        lines = [f"imported {self.episodes} episodes, {self.frames} frames from {self.files} file(s) "
                 f"({self.messages} messages) into {self.root}"]
        if self.counts:
            lines.append("counts: " + ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())))
        lines += [f"skipped: {s}" for s in self.skipped_files]
        return "\n".join(lines)


def list_inputs(path: Path) -> list[Path]:
    """One file, or every *.mcap file in a folder (sorted)."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise McapInputError(f"{path}: folder holds no .mcap files")
        return files
    if not path.exists():
        raise McapInputError(f"{path}: no such file or folder")
    return [path]


def process_file(path: Path, cfg: ImportConfig) -> FileResult:
    """Read, resample and assemble the episodes of one file (runs in a worker process)."""
    from ilkit.datasets.mcap.frames import build_frames
    from ilkit.datasets.mcap.reader import read_file
    from ilkit.datasets.mcap.resample import sample

    streams, markers, rc = read_file(path, cfg)
    episodes, sc = sample(streams, markers, cfg)
    counts: Counter = Counter()
    for name, per_key in (("stamp fallbacks to log time", rc.stamp_fallbacks), ("out-of-order stamps", rc.reordered),
                          ("duplicate stamps dropped", rc.duplicates), ("stale or missing", sc.stale)):
        for key, n in per_key.items():
            if n:
                counts[f"{name} [{key}]"] += n
    for name in ("dropped_frames", "ended_episodes", "gaps", "markers", "short_episodes", "reference_missing"):
        if getattr(sc, name):
            counts[name.replace("_", " ")] += getattr(sc, name)
    out = []
    for ep in episodes:
        frames = build_frames(ep, cfg, str(path))
        out.append((frames, {"scenario": "mcap", "source": str(path), "segment": ep.segment,
                             "start_time_ns": int(ep.times[0]), "outcome": "imported", "length": len(frames)}))
    return FileResult(str(path), out, rc.messages, dict(counts))


def _results(files: list[Path], cfg: ImportConfig, workers: int):
    """(path, FileResult or McapInputError) in file order; several files run on `workers` processes."""
    if workers <= 1 or len(files) == 1:
        for p in files:
            try:
                yield p, process_file(p, cfg)
            except McapInputError as e:
                yield p, e
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(files)), mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(process_file, p, cfg) for p in files]
        try:
            for p, fut in zip(files, futures):
                try:
                    yield p, fut.result()
                except McapInputError as e:
                    yield p, e
        finally:
            for fut in futures:
                fut.cancel()


def import_mcap(source: Path, cfg: ImportConfig, root: Path, repo_id: str, workers: int = 1,
                skip_bad: bool = False, progress: bool = True) -> ImportReport:
    """Import a file or folder into a new dataset at `root`. Nothing appears at `root` unless the whole import
    succeeds (bad input raises McapInputError; with `skip_bad`, bad files are skipped and listed instead)."""
    from tqdm import tqdm

    from ilkit.datasets.mcap.frames import features_of
    from ilkit.datasets.schema import SCHEMA_VERSION
    from ilkit.datasets.writer import EpisodeWriter

    root = Path(root)
    if root.exists():
        raise McapInputError(f"{root}: already exists; import into a new folder")
    files = list_inputs(source)
    stage = root.parent / f".{root.name}.ilkit-import"
    shutil.rmtree(stage, ignore_errors=True)
    root.parent.mkdir(parents=True, exist_ok=True)
    report, writer, features = ImportReport(root), None, None
    try:
        bar = tqdm(_results(files, cfg, workers), total=len(files), unit="file", disable=not progress,
                   file=sys.stderr)
        for path, result in bar:
            if isinstance(result, McapInputError):
                if not skip_bad:
                    raise result
                report.skipped_files.append(str(result))
                continue
            report.files += 1
            report.messages += result.messages
            report.counts.update(result.counts)
            for frames, meta in result.episodes:
                if writer is None:
                    features = features_of(frames, cfg)
                    writer = EpisodeWriter(stage, repo_id, features, cfg.fps, cfg.robot_type, cfg.video,
                                           {"schema_version": SCHEMA_VERSION, "fps": cfg.fps, "source": "mcap",
                                            "robot_type": cfg.robot_type, "config": cfg.source,
                                            "images": any(f["dtype"] in ("image", "video") for f in features.values())})
                elif features_of(frames, cfg) != features:
                    raise McapInputError(f"{path}: its features differ from the first file's (shapes or keys)")
                writer.add_episode(frames, cfg.task, meta)
                report.episodes += 1
                report.frames += len(frames)
        if writer is None:
            raise McapInputError(f"{source}: no episode to import: every frame was stale or missing "
                                 f"({', '.join(f'{k} {v}' for k, v in report.counts.items()) or 'no data'})")
        writer.close(compact_files=report.episodes > 1)  # one episode is already one file per kind
        stage.rename(root)
    except BaseException:
        if writer is not None:
            writer.abort()
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return report
