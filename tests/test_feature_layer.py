"""The shared driving feature layer: windows equal to LeRobot's, and policy frame transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import SHORT
from ilkit.policies.features.frames import (
    Frame,
    ego_frame,
    from_frame,
    goal_frame,
    perturbed_origin,
    to_frame,
    wrap_angle,
)

REPO = "local/fl"
HISTORY = [-0.4, -0.3, -0.2, -0.1, 0.0]
FUTURE = [round(0.1 * k, 1) for k in range(1, 16)]
WINDOWS = {
    "history": {k: HISTORY for k in ("observation.state", "observation.agents", "observation.agents_mask")},
    "future": {"action": FUTURE, "observation.state": FUTURE},
    "mixed": {
        "observation.state": [-1.0, -0.2, 0.0, 0.5],
        "observation.command": [-0.1, 0.0],
        "observation.lanes_mask": [0.0, -0.3],
        "next.reward": [0.0, 0.1, 0.2],
        "action": [0.0, 0.0, 0.3, 2.5],
    },
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> str:
    from ilkit.collectors.collect import CollectRequest, collect

    root = tmp_path_factory.mktemp("fl") / "ds"
    collect(CollectRequest(["roundabout", "merge"], 3, root, REPO, images=False, config=SHORT))
    return str(root)


def _assert_same_samples(root: str, delta_timestamps, keys=(), episodes=None) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ilkit.policies.features.windows import VectorWindows

    ref = LeRobotDataset(REPO, root=root, delta_timestamps=delta_timestamps, episodes=episodes)
    fast = VectorWindows(REPO, root, delta_timestamps, keys=keys, episodes=episodes)
    assert len(fast) == len(ref)
    batch = fast.get_batch(np.arange(len(fast)))
    for i in range(len(ref)):
        want, got = ref[i], fast[i]
        assert set(got) <= set(want)
        assert {f"{k}_is_pad" for k in delta_timestamps} <= set(got)
        for key, value in got.items():
            assert value.dtype == want[key].dtype and value.shape == want[key].shape, (i, key)
            assert torch.equal(value, want[key]), (i, key)
            np.testing.assert_array_equal(batch[key][i], want[key].numpy())


@pytest.mark.parametrize("name", sorted(WINDOWS))
def test_windows_equal_lerobot(dataset, name):
    _assert_same_samples(dataset, WINDOWS[name], keys=["risk.ttc", "observation.goal"])


def test_windows_equal_lerobot_on_an_episode_subset(dataset):
    _assert_same_samples(dataset, WINDOWS["mixed"], episodes=[2, 0])


def test_windows_pad_at_episode_edges(dataset):
    from ilkit.policies.features.windows import VectorWindows

    fast = VectorWindows(REPO, dataset, {"action": [-0.2, 0.0, 0.1]})
    first = fast[0]
    assert first["action_is_pad"].tolist() == [True, False, False]
    assert torch.equal(first["action"][0], first["action"][1])  # clamped to the episode's first frame
    last = fast.get_batch([int(np.argmax(fast.columns["episode_index"] == 1)) - 1])
    assert last["action_is_pad"].tolist() == [[False, False, True]]


def test_windows_reject_video_missing_and_off_grid_keys(merge_dataset, dataset):
    from ilkit.policies.features.windows import VectorWindows

    root, repo = merge_dataset
    with pytest.raises(ValueError, match="observation.images.topdown"):
        VectorWindows(repo, root, {"observation.images.topdown": [0.0], "action": [0.0]})
    with pytest.raises(KeyError, match="observation.nope"):
        VectorWindows(REPO, dataset, {"observation.nope": [0.0]})
    with pytest.raises(ValueError, match="tolerance"):
        VectorWindows(REPO, dataset, {"action": [0.05]})
    with pytest.raises(IndexError):
        VectorWindows(REPO, dataset, {"action": [0.0]}).get_batch([10_000])


def test_point_ahead_of_ego_maps_to_x_axis():
    frame = ego_frame(np.array([3.0, -4.0]), np.array(math.pi / 2))
    ahead = np.array([3.0, 6.0])  # y grows downwards, so heading +pi/2 drives towards +y
    right = np.array([-2.0, -4.0])  # the driver's right, seen from above with y down
    pts, hd, vel = to_frame(np.stack([ahead, right]), np.array([math.pi / 2, 0.0]), frame,
                            velocities=np.array([[0.0, 5.0], [1.0, 0.0]]))
    np.testing.assert_allclose(pts, [[10.0, 0.0], [0.0, 5.0]], atol=1e-12)
    np.testing.assert_allclose(hd, [0.0, -math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(vel, [[5.0, 0.0], [0.0, -1.0]], atol=1e-12)


@pytest.mark.parametrize("lib", ["numpy", "torch"])
def test_round_trip_is_exact_batched_and_masked(lib):
    rng = np.random.default_rng(0)
    b, n, t = 6, 32, 5
    origin = rng.uniform(-600, 600, (b, 2)).astype(np.float32)
    heading = rng.uniform(-math.pi, math.pi, b).astype(np.float32)
    pts = (origin[:, None, None] + rng.normal(0, 50, (b, n, t, 2))).astype(np.float32)
    hd = rng.uniform(-math.pi, math.pi, (b, n, t)).astype(np.float32)
    vel = rng.normal(0, 15, (b, n, t, 2)).astype(np.float32)
    mask = (rng.uniform(size=(b, n, t)) > 0.3).astype(np.float32)
    arrays = [origin, heading, pts, hd, vel, mask]
    if lib == "torch":
        arrays = [torch.from_numpy(a) for a in arrays]
    origin, heading, pts, hd, vel, mask = arrays
    frame = Frame(origin, heading)

    local = to_frame(pts, hd, frame, velocities=vel, mask=mask)
    back = from_frame(*local[:2], frame, velocities=local[2], mask=mask)
    keep = np.asarray(mask) != 0
    for x, y, z in zip((pts, hd, vel), local, back, strict=True):
        assert y.dtype == x.dtype and z.dtype == x.dtype and y.shape == x.shape
        x, y, z = (np.asarray(a, np.float64) for a in (x, y, z))
        assert not y[~keep].any() and not z[~keep].any()
        diff = z[keep] - x[keep]
        if diff.ndim == 1:  # headings: compare on the circle
            diff = np.asarray(wrap_angle(diff))
        assert np.abs(diff).max() < 1e-5
    assert np.abs(np.asarray(local[0])[keep]).max() < 400  # local coordinates stay near the origin


def test_frame_broadcasts_over_time_axis():
    origin = np.array([[0.0, 0.0], [10.0, 0.0]])  # (T=2, 2)
    frame = Frame(origin, np.array([0.0, math.pi]))
    pts = np.broadcast_to(np.array([20.0, 1.0]), (2, 3, 2))  # (T, 3 points, 2)
    local, _, _ = to_frame(pts, None, frame)
    np.testing.assert_allclose(local[0], [[20.0, 1.0]] * 3)
    np.testing.assert_allclose(local[1], [[-10.0, -1.0]] * 3, atol=1e-12)


def test_goal_frame_x_axis_points_at_goal():
    rng = np.random.default_rng(1)
    origin = rng.uniform(-100, 100, (50, 2))
    goal = rng.uniform(-100, 100, (50, 2))
    frame = goal_frame(origin, goal)
    local, _, _ = to_frame(goal[:, None], None, frame)
    np.testing.assert_allclose(local[:, 0, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(local[:, 0, 0], np.linalg.norm(goal - origin, axis=-1), rtol=1e-12)
    tframe = goal_frame(torch.from_numpy(origin), torch.from_numpy(goal))
    np.testing.assert_allclose(tframe.heading.numpy(), frame.heading, atol=1e-12)


def test_perturbed_origin_statistics():
    ego = np.tile(np.array([[120.0, -40.0]]), (20_000, 1))
    noisy = perturbed_origin(ego, 2.0, np.random.default_rng(7))
    eps = noisy - ego
    np.testing.assert_allclose(eps.mean(0), 0.0, atol=0.05)
    np.testing.assert_allclose(eps.std(0), 2.0, rtol=0.03)
    assert abs(np.corrcoef(eps.T)[0, 1]) < 0.03
    np.testing.assert_array_equal(noisy, perturbed_origin(ego, 2.0, np.random.default_rng(7)))
    t = perturbed_origin(torch.from_numpy(ego), 2.0, torch.Generator().manual_seed(7))
    assert t.dtype == torch.float64
    np.testing.assert_allclose((t - torch.from_numpy(ego)).std(0).numpy(), 2.0, rtol=0.03)
    np.testing.assert_array_equal(perturbed_origin(ego, 0.0, np.random.default_rng(0)), ego)
