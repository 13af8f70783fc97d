"""MCAP import throughput against plain iteration of the same file with the mcap reader, in one run.

    .venv/bin/python benchmarks/mcap_import.py [--seconds 60]

Writes one synthetic ROS 2 CDR log (tests/mcap_logs.py: /odom 20 Hz; /cmd_vel, /imu, /scan, /camera/image
and four unmapped sensor topics at 10 Hz) and one Foxglove protobuf log (/ego, /scene with 3 agents,
/camera PNG, 10 Hz), then measures on each:
1. `iter_messages` over the mapped topics (no decoding): the floor of any importer;
2. `iter_decoded_messages` over the mapped topics (the decoder libraries);
3. ilkit's read + resample + frame assembly (`process_file`, nothing written);
4. the full `import_mcap` into a new LeRobot dataset (as `ilkit import mcap`).
A 1 s log is imported first (discarded) so that one-off imports of LeRobot and the decoders do not count.
Prints a markdown table; ratios are over row 1 of the same log, in the same run.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import mcap_logs  # noqa: E402

ROS2 = {"fps": 10, "features": [
    {"key": "ego", "topic": "/odom", "extractor": "odometry", "feeds": "ego"},
    {"key": "cmd", "topic": "/cmd_vel", "extractor": "twist", "feeds": "action", "convert": "bicycle"},
    {"key": "observation.imu", "topic": "/imu", "extractor": "imu"},
    {"key": "scan", "topic": "/scan", "extractor": "laser_scan", "beams": 8, "feeds": "risk"},
    {"key": "cam", "topic": "/camera/image", "extractor": "image", "feeds": "image"},
]}
FOXGLOVE = {"fps": 10, "features": [
    {"key": "ego", "topic": "/ego", "extractor": "pose_in_frame", "feeds": "ego"},
    {"key": "agents", "topic": "/scene", "extractor": "scene_update", "feeds": "agents"},
    {"key": "cam", "topic": "/camera", "extractor": "compressed_image", "feeds": "image"},
]}


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _iterate(path: Path, topics: list[str], decode: bool) -> int:
    from mcap.reader import make_reader

    from ilkit.datasets.mcap.reader import decoder_factories

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=decoder_factories())
        it = reader.iter_decoded_messages(topics=topics) if decode else reader.iter_messages(topics=topics)
        return sum(1 for _ in it)


def bench(name: str, path: Path, data: dict, work: Path) -> list[str]:
    from ilkit.datasets.mcap.config import parse_config
    from ilkit.datasets.mcap.importer import import_mcap, process_file

    cfg = parse_config(data, name)
    n_msgs, t_iter = _timed(lambda: _iterate(path, cfg.topics, decode=False))
    _, t_dec = _timed(lambda: _iterate(path, cfg.topics, decode=True))
    result, t_proc = _timed(lambda: process_file(path, cfg))
    frames = sum(len(f) for f, _ in result.episodes)
    report, t_imp = _timed(lambda: import_mcap(path, cfg, work / name, f"local/{name}", progress=False))
    assert report.frames == frames and report.messages == n_msgs
    rows = []
    for label, secs in (("`iter_messages` (mcap reader, no decoding)", t_iter),
                        ("`iter_decoded_messages` (mcap + decoders)", t_dec),
                        ("ilkit read + resample + frames (`process_file`)", t_proc),
                        ("`ilkit import mcap` (full, LeRobot dataset written)", t_imp)):
        rows.append(f"| {name} | {label} | {n_msgs} | {frames} | {secs:.2f} | {n_msgs / secs:,.0f} | "
                    f"{frames / secs:,.0f} | {t_iter / secs:.3f} |")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="length of each synthetic log (default 60 s)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="ilkit-mcap-bench-") as tmp:
        work = Path(tmp)
        warm = work / "warm"  # first calls import LeRobot, cv2, highway-env: keep that out of the rates
        warm.mkdir()
        bench("warm-ros2", mcap_logs.write_ros2(warm / "w.mcap", seconds=1.0), ROS2, warm)
        bench("warm-fox", mcap_logs.write_foxglove_protobuf(warm / "f.mcap", seconds=1.0), FOXGLOVE, warm)
        ros2 = mcap_logs.write_ros2(work / "ros2.mcap", seconds=args.seconds)
        fox = mcap_logs.write_foxglove_protobuf(work / "fox.mcap", seconds=args.seconds)
        rows = bench("ros2-cdr", ros2, ROS2, work) + bench("foxglove-protobuf", fox, FOXGLOVE, work)
    print(f"{args.seconds:.0f} s logs\n")
    print("| log | stage | messages | frames | seconds | messages/s | frames/s | × iter |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
