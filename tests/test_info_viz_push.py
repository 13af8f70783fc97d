"""`ilkit info`, `ilkit viz` and `ilkit push` on a small collected dataset (offline)."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ilkit.cli import main

BIN = Path(sys.executable).parent


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(p.relative_to(root).as_posix().encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


def run_cli(*args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ilkit"), *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **env})


def test_help_does_not_import_heavy_modules():
    code = ("import sys\nfrom ilkit.cli import build_parser, main\nbuild_parser()\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('torch', 'lerobot', 'rerun', 'datasets', 'highway_env') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "info" in out.stdout and "viz" in out.stdout and "push" in out.stdout


def test_info_reports_counts_features_and_outcomes(merge_dataset, capsys):
    root, _ = merge_dataset
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    from ilkit.datasets.writer import read_episode_log

    log = read_episode_log(root)
    assert f"episodes {len(log)}, frames {sum(e['length'] for e in log)}, fps 10" in out
    assert "observation.agents" in out and "layout agent=32 x history=5 x feature=7" in out
    assert "observation.images.topdown   video" in out
    assert "action" in out and "names acceleration,steering" in out
    outcome = log[0]["outcome"]
    assert f"scenario merge: {len(log)} episodes (100% of the mix)" in out and f"{outcome} " in out


def test_info_points_at_unmerged_worker_shards(merge_dataset, tmp_path, capsys):
    from ilkit.datasets.writer import shards_dir

    root = tmp_path / "ds"
    shutil.copytree(merge_dataset[0], root)
    shutil.copytree(merge_dataset[0], shards_dir(root) / "shard-1")  # as a killed `--workers 2` run leaves it
    assert main(["info", str(root)]) == 0
    assert f"not merged yet; 2 completed episodes wait in the worker shards {shards_dir(root)}" in capsys.readouterr().out
    shutil.rmtree(root)
    with pytest.raises(SystemExit):
        main(["info", str(root)])
    err = capsys.readouterr().err
    assert err.startswith(f"error: no dataset folder at {root}; 2 completed episodes wait") and "--resume" in err


def _corrupt_missing_info(root: Path) -> None:
    (root / "meta/info.json").unlink()


def _corrupt_bad_json(root: Path) -> None:
    (root / "meta/info.json").write_text("{not json")


def _corrupt_truncated_episodes(root: Path) -> None:
    p = next((root / "meta/episodes").rglob("*.parquet"))
    p.write_bytes(p.read_bytes()[:100])


@pytest.mark.parametrize("corrupt", [_corrupt_missing_info, _corrupt_bad_json, _corrupt_truncated_episodes])
def test_info_on_corrupt_dataset_is_a_clear_error(merge_dataset, tmp_path, capsys, corrupt):
    root = tmp_path / "bad"
    shutil.copytree(merge_dataset[0], root)
    corrupt(root)
    with pytest.raises(SystemExit) as e:
        main(["info", str(root)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(root) in err and "Traceback" not in err, err


def test_info_cli_exit_code_and_no_traceback(tmp_path):
    out = run_cli("info", str(tmp_path / "missing"))
    assert out.returncode == 2
    assert out.stderr.startswith("error: no dataset at") and "Traceback" not in out.stderr


def test_viz_save_writes_a_valid_recording(merge_dataset, tmp_path, capsys):
    from rerun.experimental import RrdReader

    root, _ = merge_dataset
    rrd = tmp_path / "ep1.rrd"
    assert main(["viz", str(root), "--episode", "1", "--save", str(rrd)]) == 0
    verify = subprocess.run([str(BIN / "rerun"), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            timeout=60)
    assert verify.returncode == 0, verify.stderr
    schema = RrdReader(rrd).store().schema()
    paths = set(schema.entity_paths())
    expected = {"/world/lanes", "/world/agents", "/world/ego/box", "/world/ego/trail", "/world/goal",
                "/world/route", "/camera/topdown", "/plots/action/acceleration", "/plots/action/steering",
                "/plots/speed", "/plots/command", "/plots/risk/min_dist", "/plots/risk/ttc", "/plots/risk/score"}
    assert expected <= paths, expected - paths
    assert {"frame", "time"} <= {c.name for c in schema.index_columns()}


def test_viz_episode_out_of_range(merge_dataset, capsys):
    with pytest.raises(SystemExit) as e:
        main(["viz", str(merge_dataset[0]), "--episode", "99", "--save", "unused.rrd"])
    assert e.value.code == 2 and "out of range" in capsys.readouterr().err


def test_viz_without_display_asks_for_save(merge_dataset, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(SystemExit) as e:
        main(["viz", str(merge_dataset[0]), "--episode", "0"])
    assert e.value.code == 1 and "--save" in capsys.readouterr().err


def test_box_outline_follows_heading():
    import numpy as np

    from ilkit.eval.rerun_viz import box_outline

    box = box_outline(np.array([10.0]), np.array([5.0]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))[0]
    assert box.shape == (5, 2) and np.allclose(box[0], box[-1])
    assert np.allclose(box[:4].mean(0), [10.0, 5.0])
    assert np.allclose(np.ptp(box[:, 0]), 2.0) and np.allclose(np.ptp(box[:, 1]), 4.0)  # length along +y


def test_dataset_card_describes_schema_and_outcomes(merge_dataset):
    from ilkit.datasets.hub import dataset_card

    text = str(dataset_card(merge_dataset[0], "someone/ilkit-merge"))
    assert "| `observation.agents` | float32 | (1120,) | layout agent=32 x history=5 x feature=7 |" in text
    assert "| merge | 2 |" in text and "ilkit" in text and "LeRobot" in text
    assert "in highway-env" in text and "- highway-env" in text and "- drone" not in text


@pytest.mark.parametrize("env", [{"HF_HUB_OFFLINE": "1"},
                                 {"HF_HUB_OFFLINE": "0", "HF_ENDPOINT": "http://127.0.0.1:9", "HF_TOKEN": "hf_x"}],
                         ids=["offline", "no-connection"])
def test_push_without_network_fails_cleanly_and_leaves_dataset_untouched(merge_dataset, env):
    root, _ = merge_dataset
    before = tree_hash(root)
    out = run_cli("push", str(root), "--repo-id", "someone/ilkit-test", **env)
    assert out.returncode == 1
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot push:"), out.stderr
    assert tree_hash(root) == before
