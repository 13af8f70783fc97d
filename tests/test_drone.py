"""The drone construction site (PyBullet): `ilkit viz` of a drone dataset, the stock LeRobot env, the
site, sensors and env rules against hand-placed geometry, and the CLI's scenario errors (offline)."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from ilkit.cli import main

BIN = Path(sys.executable).parent
SHORT = {"time_limit_s": 2}  # s: 120 frames at 60 Hz


@pytest.fixture(scope="module")
def drone_dataset(tmp_path_factory) -> tuple[Path, str]:
    """2 short drone episodes without images, collected once for this module."""
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("drone-ds") / "drone"
    collect(CollectRequest(["drone-construction"], 2, root, "local/drone", images=False, config=SHORT, seed=3))
    return root, "local/drone"


# ---- ilkit viz ----------------------------------------------------------------------------------------
def _chunks(rrd: Path) -> dict[str, dict]:
    """Per entity path: rows, whether all its chunks are static, its timelines, and its chunks."""
    from rerun.experimental import RrdReader

    out: dict[str, dict] = defaultdict(lambda: {"rows": 0, "static": True, "timelines": set(), "chunks": []})
    for c in RrdReader(rrd).store().stream().to_chunks():
        e = out[c.entity_path]
        e["rows"] += c.num_rows
        e["static"] &= c.is_static
        e["timelines"].update(c.timeline_names)
        e["chunks"].append(c)
    return dict(out)


def test_viz_save_of_a_drone_episode(drone_dataset, tmp_path, capsys):
    from ilkit.collectors.pybullet.drone import DIRECTIONS, LIDAR_RANGE
    from ilkit.collectors.pybullet.site import generate_site
    from ilkit.datasets.writer import read_episode_log
    from ilkit.eval.drone_viz import is_drone_dataset

    root, _ = drone_dataset
    assert is_drone_dataset(root)
    rrd = tmp_path / "drone1.rrd"
    assert main(["viz", str(root), "--episode", "1", "--save", str(rrd)]) == 0
    assert f"wrote {rrd}" in capsys.readouterr().out
    verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            timeout=60)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    entry = read_episode_log(root)[1]
    frames = entry["length"]
    chunks = _chunks(rrd)

    # the site: one static mesh, exactly the episode's generate_site(seed) vertices and triangles
    site = chunks["/world/site"]
    assert site["static"] and site["rows"] == 1 and not site["timelines"]
    batch = site["chunks"][0].to_record_batch()
    layout = generate_site(entry["seed"])
    positions = np.asarray(batch.column("Mesh3D:vertex_positions").to_pylist()[0])
    triangles = np.asarray(batch.column("Mesh3D:triangle_indices").to_pylist()[0])
    assert positions.shape == layout.vertices.shape and np.allclose(positions, layout.vertices, atol=1e-5)
    assert np.array_equal(triangles.ravel(), layout.indices)
    for static in ("/world/ground", "/world/goal", "/world/start"):
        assert chunks[static]["static"], static

    # per-frame entities, one row per frame on the frame and time timelines
    for path in ("/world/drone", "/world/lidar", "/world/patch", "/plots/risk/score", "/plots/risk/d_min",
                 "/plots/speed", "/plots/command/vx", "/plots/command/vy", "/plots/command/vz",
                 "/plots/goal_distance"):
        assert path in chunks, path
        assert not chunks[path]["static"] and chunks[path]["rows"] == frames, path
        assert {"frame", "time"} <= chunks[path]["timelines"], path
    path_rows = sum(v["rows"] for k, v in chunks.items() if k.startswith("/world/path/"))
    assert path_rows == frames and "/world/path/1" in chunks  # 120 frames: two growing strips

    # the first frame's LiDAR points are the dataset's returns, starting at the drone position
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/drone", root=root, episodes=[1])
    state, lidar = (ds.hf_dataset.with_format("numpy")[0][k] for k in ("observation.state", "observation.lidar"))
    first = min(chunks["/world/lidar"]["chunks"], key=lambda c: c.to_record_batch().column("frame")[0].as_py())
    points = np.asarray(first.to_record_batch().column("Points3D:positions").to_pylist()[0])
    hit = lidar < LIDAR_RANGE
    assert np.allclose(points, state[:3] + DIRECTIONS[hit] * lidar[hit, None], atol=1e-4)


def test_viz_drone_episode_out_of_range(drone_dataset, capsys):
    with pytest.raises(SystemExit) as e:
        main(["viz", str(drone_dataset[0]), "--episode", "7", "--save", "unused.rrd"])
    assert e.value.code == 2 and "out of range" in capsys.readouterr().err
