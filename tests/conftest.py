"""Shared test set-up: offline hub, private caches and temp folder (removed when the session ends), quiet
encoders, and small collected datasets."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

_CACHE = Path(tempfile.mkdtemp(prefix="ilkit-test-cache-"))
(_CACHE / "tmp").mkdir()
os.environ["TMPDIR"] = tempfile.tempdir = str(_CACHE / "tmp")  # pytest's tmp_path and subprocesses too
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_DATASETS_CACHE"] = str(_CACHE / "datasets")
os.environ["HF_LEROBOT_HOME"] = str(_CACHE / "lerobot")
os.environ.setdefault("SVT_LOG", "1")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pytest  # noqa: E402


def pytest_sessionfinish(session, exitstatus) -> None:
    shutil.rmtree(_CACHE, ignore_errors=True)


SHORT = {"duration": 4}  # s: keeps test episodes at <= 40 frames


@pytest.fixture(scope="session")
def merge_dataset(tmp_path_factory) -> tuple[Path, str]:
    """2 short merge episodes with images, collected once per test session."""
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("ds") / "merge"
    collect(CollectRequest(["merge"], 2, root, "local/merge", images=True, config=SHORT))
    return root, "local/merge"
