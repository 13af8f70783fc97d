"""Collection: exact replay, stock LeRobot loading, interrupt safety, resume, parallel merge, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SHORT
from ilkit.collectors.collect import CollectRequest, collect
from ilkit.datasets.writer import read_episode_log


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "ilkit.cli", *args]


def _load(root: Path, repo_id: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def _columns(ds, keys: list[str]) -> dict[str, np.ndarray]:
    table = ds.hf_dataset.with_format("numpy")
    return {k: np.asarray(table[k]) for k in keys}


@pytest.mark.parametrize("scenario", ["highway", "intersection", "roundabout"])
def test_replaying_recorded_actions_reproduces_the_episode(tmp_path, scenario):
    """Replaying the stored actions from the seed in an eager `DrivingEnv` (features built in the loop, as in
    evaluation) reproduces every stored observation feature and risk label, which collection built later
    from scene records in its writer process."""
    from ilkit.collectors.highway.env import DrivingEnv
    from ilkit.datasets.schema import flatten

    root = tmp_path / scenario
    collect(CollectRequest([scenario], 1, root, f"local/{scenario}", images=False, config={"duration": 6}))
    ds = _load(root, f"local/{scenario}")
    keys = [k for k in ds.features if k.startswith("observation.")]
    cols = _columns(ds, keys + ["action", "risk.min_dist", "risk.ttc", "next.done"])
    meta = read_episode_log(root)[0]
    env = DrivingEnv(meta["scenario"], images=False, config=meta["env_config"])
    obs, info = env.reset(seed=meta["seed"])
    replayed = {k: [] for k in keys + ["risk.min_dist", "risk.ttc"]}
    for t, action in enumerate(cols["action"]):
        obs = flatten(obs)
        for k in keys:
            # the stored command comes from the expert's planned lane, which the env alone cannot know
            replayed[k].append(cols[k][t] if k == "observation.command" else obs[k])
        replayed["risk.min_dist"].append([info["risk"]["min_dist"]])
        replayed["risk.ttc"].append([info["risk"]["ttc"]])
        if t < len(cols["action"]) - 1:
            obs, _, _, _, info = env.step(action)
    assert len(cols["action"]) == meta["length"] > 10
    for k, values in replayed.items():
        np.testing.assert_array_equal(np.asarray(values, cols[k].dtype).reshape(cols[k].shape), cols[k], err_msg=k)
    *_, terminated, truncated, info = env.step(cols["action"][-1])
    assert terminated or truncated
    assert cols["next.done"][-1] and not cols["next.done"][:-1].any()


def test_stock_lerobot_reads_the_dataset(merge_dataset):
    root, repo_id = merge_dataset
    ds = _load(root, repo_id)
    log = read_episode_log(root)
    assert ds.num_episodes == len(log) == 2
    assert ds.num_frames == sum(e["length"] for e in log)
    assert ds.meta.video_keys == ["observation.images.topdown"]
    item = ds[3]
    image = item["observation.images.topdown"]
    assert tuple(image.shape) == (3, 96, 96)
    assert float(image.std()) > 0.01, "top-down image is constant (black-frame pitfall)"
    assert item["observation.state"].shape == (11,)
    assert item["action"].shape == (2,)
    for e in log:
        assert {"scenario", "seed", "env_config", "expert", "expert_version", "outcome"} <= set(e)


def test_risk_labels_and_flags_are_consistent(merge_dataset):
    root, repo_id = merge_dataset
    cols = _columns(_load(root, repo_id), ["risk.score", "risk.ttc", "risk.min_dist", "next.collision",
                                           "next.offroad", "next.success", "next.done"])
    assert ((cols["risk.score"] >= 0) & (cols["risk.score"] <= 1)).all()
    assert (cols["risk.ttc"] >= 0).all() and (cols["risk.min_dist"] >= 0).all()
    bad = cols["next.collision"] | cols["next.offroad"]
    assert (cols["risk.score"][bad] == 1).all()
    assert not (cols["next.success"] & ~cols["next.done"]).any()


def _wait_for_episodes(root: Path, n: int, proc: subprocess.Popen, timeout: float = 240) -> None:
    t0 = time.time()
    while len(read_episode_log(root)) < n:
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
        assert time.time() - t0 < timeout, "collection too slow"
        time.sleep(0.2)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_collection_keeps_every_completed_episode_and_resumes(tmp_path, sig):
    root = tmp_path / "killed"
    args = ["collect", "--env", "merge", "--episodes", "30", "--no-images", "--root", str(root), "--set", "duration=3"]
    proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_episodes(root, 2, proc)
    time.sleep(0.7)  # land somewhere inside a later episode or its commit
    proc.send_signal(sig)
    proc.wait(timeout=60)
    log = read_episode_log(root)
    ds = _load(root, f"local/{root.name}")
    assert ds.num_episodes == len(log) >= 2
    assert ds.num_frames == sum(e["length"] for e in log)
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert b"continue with --resume" in proc.stderr.read()

    target = len(log) + 1
    done = subprocess.run(_cli(*args[:4], str(target), *args[5:], "--resume"), capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    log = read_episode_log(root)
    ds = _load(root, f"local/{root.name}")
    assert ds.num_episodes == len(log) == target
    assert [e["attempt"] for e in log] == list(range(target))
    assert [e["seed"] for e in log] == list(range(target))
    assert not list(tmp_path.glob(".killed.ilkit-*")), "stale work folders left behind"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_killed_parallel_collection_keeps_every_completed_episode_and_resumes(tmp_path, sig):
    from ilkit.collectors.collect import shards_dir

    root = tmp_path / "pkilled"
    args = ["collect", "--env", "merge", "--episodes", "30", "--workers", "2", "--no-images", "--root", str(root),
            "--set", "duration=3"]
    shards = [shards_dir(root) / f"shard-{k}" for k in range(2)]
    proc = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while sum(len(read_episode_log(s)) for s in shards) < 3:
        assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
        assert time.time() - t0 < 300, "collection too slow"
        time.sleep(0.2)
    proc.send_signal(sig)
    proc.wait(timeout=120)
    if sig == signal.SIGINT:  # the collector merges what its workers completed
        assert proc.returncode == 130 and b"continue with --resume" in proc.stderr.read()
        assert not shards_dir(root).exists()
        kept = read_episode_log(root)
        assert _load(root, f"local/{root.name}").num_episodes == len(kept) >= 3
    else:  # every completed episode loads from its worker's shard until --resume merges them
        assert not root.exists()
        kept = []
        for s in shards:
            log = read_episode_log(s)
            assert _load(s, f"local/{root.name}").num_episodes == len(log)
            kept += log
        assert len(kept) >= 3
        err = _cli_fails("info", str(root))
        assert "--resume" in err and "shards" in err

    target = len(kept) + 2
    done = subprocess.run(_cli(*args[:4], str(target), *args[5:], "--resume"), capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    log = read_episode_log(root)
    assert _load(root, f"local/{root.name}").num_episodes == len(log) == target
    attempts = [e["attempt"] for e in log]
    assert len(set(attempts)) == target and {e["attempt"] for e in kept} <= set(attempts)
    assert all(e["seed"] == e["attempt"] for e in log)
    assert not shards_dir(root).exists()


def _cli_fails(*args: str) -> str:
    res = subprocess.run(_cli(*args), capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    return res.stderr


def test_parallel_workers_merge_into_one_consistent_dataset(tmp_path):
    root = tmp_path / "par"
    report = collect(CollectRequest(["merge", "highway"], 4, root, "local/par", workers=2, images=False, config=SHORT))
    assert report.episodes == 4
    ds = _load(root, "local/par")
    log = read_episode_log(root)
    assert ds.num_episodes == len(log) == 4
    assert sorted(e["attempt"] for e in log) == [0, 1, 2, 3]
    assert {e["scenario"] for e in log} == {"merge", "highway"}
    cols = _columns(ds, ["index", "episode_index", "frame_index", "action"])
    assert (cols["index"] == np.arange(ds.num_frames)).all()
    lengths = np.bincount(cols["episode_index"])
    assert lengths.tolist() == [e["length"] for e in log]
    for ep in range(4):
        assert (cols["frame_index"][cols["episode_index"] == ep] == np.arange(lengths[ep])).all()
    np.testing.assert_allclose(ds.meta.stats["action"]["mean"], cols["action"].mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ds.meta.stats["action"]["max"], cols["action"].max(0), rtol=1e-6)
    assert not (tmp_path / ".par.ilkit-shards").exists()


def test_unknown_scenario_lists_the_choices(tmp_path):
    r = subprocess.run(_cli("collect", "--env", "moon", "--episodes", "1", "--root", str(tmp_path / "x")),
                       capture_output=True, text=True)
    assert r.returncode != 0
    assert "moon" in r.stderr and "roundabout" in r.stderr and "intersection" in r.stderr
    assert "Traceback" not in r.stderr


def test_existing_output_needs_resume(merge_dataset):
    root, _ = merge_dataset
    r = subprocess.run(_cli("collect", "--env", "merge", "--episodes", "1", "--root", str(root)),
                       capture_output=True, text=True)
    assert r.returncode != 0 and "--resume" in r.stderr and "Traceback" not in r.stderr
    assert len(read_episode_log(root)) == 2


def test_non_finite_episode_is_dropped_and_replaced(tmp_path, monkeypatch):
    from ilkit.collectors.highway import collector as episode_mod

    real = episode_mod.run_episode
    calls = []

    def poisoned(env, expert, seed, student=None):
        ep = real(env, expert, seed, student=student)
        calls.append(seed)
        if len(calls) == 1:
            ep.frames[2]["observation.state"][0] = np.nan
        return ep

    monkeypatch.setattr(episode_mod, "run_episode", poisoned)
    root = tmp_path / "nan"
    with pytest.warns(UserWarning, match="non-finite"):
        report = collect(CollectRequest(["merge"], 1, root, "local/nan", images=False, config=SHORT))
    assert report.dropped == 1 and report.episodes == 1
    log = read_episode_log(root)
    assert [e["seed"] for e in log] == [1]
    cols = _columns(_load(root, "local/nan"), ["observation.state"])
    assert np.isfinite(cols["observation.state"]).all()


def test_help_does_not_import_torch_or_lerobot():
    code = ("import sys; from ilkit.cli import build_parser; build_parser(); "
            "print(json.dumps([m for m in ('torch', 'lerobot', 'highway_env') if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", "import json; " + code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []
    r = subprocess.run(_cli("collect", "--help"), capture_output=True, text=True, env={**os.environ})
    assert r.returncode == 0 and "--resume" in r.stdout


def test_repeated_kills_at_random_moments_never_corrupt_the_dataset(tmp_path):
    root = tmp_path / "stress"
    args = ["collect", "--env", "merge", "--episodes", "40", "--no-images", "--root", str(root),
            "--set", "duration=2", "--resume"]
    rng = np.random.default_rng(0)
    for round_ in range(6):
        before = len(read_episode_log(root))
        proc = subprocess.Popen(_cli(*args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _wait_for_episodes(root, before + 1, proc)
        time.sleep(float(rng.uniform(0.0, 1.5)))
        proc.kill()
        proc.wait(timeout=60)
        log = read_episode_log(root)
        ds = _load(root, f"local/{root.name}")
        assert ds.num_episodes == len(log) > before, f"round {round_}"
        assert [e["attempt"] for e in log] == list(range(len(log)))


def test_repo_id_alone_writes_under_lerobot_home():
    home = Path(os.environ["HF_LEROBOT_HOME"])
    r = subprocess.run(_cli("collect", "--env", "merge", "--episodes", "1", "--no-images",
                            "--repo-id", "local/at-home", "--set", "duration=2"), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "frames/s" in r.stdout and "expert success" in r.stdout
    assert _load(home / "local" / "at-home", "local/at-home").num_episodes == 1


def _failing_writer():
    raise OSError("no space left on device (simulated)")


def test_a_failing_writer_process_is_a_clear_error():
    from ilkit.datasets.writer import ProcessWriter

    committed = []
    writer = ProcessWriter(_failing_writer, on_commit=committed.append)
    with pytest.raises(RuntimeError, match="no space left on device"):
        for _ in range(writer.in_flight + 1):  # episodes queue while the writer starts; the error stops that
            writer.add_episode([], "task", {}, msg="episode")
    writer.abort()  # after a failure it only reaps the process
    assert committed == [] and not writer._proc.is_alive()


class _RecordingWriter:
    def __init__(self, path: str) -> None:
        time.sleep(1.0)  # a slow start, like the import of LeRobot and torch
        self.path = path

    def add_episode(self, frames, task, episode_meta) -> None:
        with open(self.path, "a") as f:
            f.write(f"{episode_meta['attempt']}\n")

    def close(self, compact_files: bool = True) -> None:
        with open(self.path, "a") as f:
            f.write("closed\n")


def test_episodes_queue_while_the_writer_process_starts_and_commit_in_order(tmp_path):
    from functools import partial

    from ilkit.datasets.writer import ProcessWriter

    path = tmp_path / "commits.txt"
    committed = []
    writer = ProcessWriter(partial(_RecordingWriter, str(path)), on_commit=committed.append)
    for k in range(writer.in_flight):
        writer.add_episode([], "task", {"attempt": k}, msg=k)
    assert not writer._ready and committed == []  # nothing waited for the start-up
    writer.add_episode([], "task", {"attempt": writer.in_flight}, msg=writer.in_flight)  # blocks: in flight is full
    assert committed and committed == list(range(len(committed)))
    writer.close()
    assert committed == list(range(writer.in_flight + 1))
    assert path.read_text().split() == [str(k) for k in range(writer.in_flight + 1)] + ["closed"]
