"""CCIL toy bench (`ilkit.bench.ccil_toy`): outputs, determinism, expert data, CCIL frames, metrics, arguments."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from ilkit.bench import ccil_toy as toy
from ilkit.bench.ccil_toy import ToyConfig, run_toy

CFG = ToyConfig()
SMALL = {"inits": 4, "steps": 300, "progress": False}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy") / "a"
    return out, run_toy(out, seed=3, **SMALL)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ---- run_toy outputs ------------------------------------------------------------------------------------
def test_run_toy_writes_files_and_valid_png(small_run):
    import matplotlib.image

    out, _ = small_run
    for name in ("fig6.png", "toy_results.json", "toy_results.md", "toy_trajectories.npz"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    png = out / "fig6.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 3 * img.shape[0] // 2  # 3 panels wide
    assert img[..., :3].std() > 0.05  # not a blank canvas
    md = (out / "toy_results.md").read_text()
    for label in ("| BC |", "| BC-perturb |", "| CCIL |"):
        assert label in md


def test_run_toy_results_fields_in_range(small_run):
    out, res = small_run
    assert json.loads((out / "toy_results.json").read_text()) == json.loads(json.dumps(res))
    c = res["config"]
    assert (c["inits"], c["steps"], c["seed"], c["rollout_steps"]) == (4, 300, 3, 100)
    assert (c["hidden"], c["hidden_layers"], c["lr"], c["batch"]) == (128, 2, 1e-4, 8)
    assert set(res["methods"]) == set(toy.METHODS)
    dims = {"bc": (32, 3), "bc_perturb": (32, 30), "ccil": (20, 3)}
    trajs = np.load(out / "toy_trajectories.npz")
    for m, r in res["methods"].items():
        assert r["n_inits"] == 4
        assert 0.0 <= r["off_road_fraction"] <= 1.0
        assert r["n_off_road"] == round(4 * r["off_road_fraction"])
        assert r["mean_final_radial_error_m"] >= 0 and r["std_final_radial_error_m"] >= 0
        assert r["mean_max_radial_error_m"] >= r["mean_final_radial_error_m"] - 1e-9
        assert math.isfinite(r["final_train_l1"]) and r["final_train_l1"] > 0
        assert (r["input_dim"], r["output_dim"]) == dims[m]
        t = trajs[m]
        assert t.shape == (4, 101, 3)
        # every rollout starts on the R = 50 m circle with the tangent (counter-clockwise) heading
        np.testing.assert_allclose(np.hypot(t[:, 0, 0], t[:, 0, 1]), 50.0, atol=1e-4)
        np.testing.assert_allclose(np.cos(t[:, 0, 2] - np.arctan2(t[:, 0, 1], t[:, 0, 0]) - np.pi / 2), 1.0,
                                   atol=1e-6)
        # the recorded metrics are those of the recorded trajectories
        err = np.abs(np.hypot(t[..., 0], t[..., 1]) - 50.0)
        assert r["mean_final_radial_error_m"] == pytest.approx(err[:, -1].mean(), abs=1e-4)
    # all methods start from the same angles
    np.testing.assert_array_equal(trajs["bc"][:, 0], trajs["ccil"][:, 0])


def test_run_toy_is_deterministic(small_run, tmp_path):
    out_a, res_a = small_run
    res_b = run_toy(tmp_path / "b", seed=3, **SMALL)
    res_c = run_toy(tmp_path / "c", seed=4, **SMALL)

    def strip(r):
        return {m: {k: v for k, v in d.items() if k != "time_s"} for m, d in r["methods"].items()}

    assert strip(res_a) == strip(res_b)
    ta, tb, tc = (np.load(p / "toy_trajectories.npz") for p in (out_a, tmp_path / "b", tmp_path / "c"))
    for m in toy.METHODS:
        np.testing.assert_array_equal(ta[m], tb[m])
        assert not np.allclose(ta[m], tc[m])  # another seed: other nets and start angles


# ---- expert data ----------------------------------------------------------------------------------------
def test_expert_data_lies_on_circle_and_moves_one_metre_per_step():
    g = _gen(1)
    radius = 10 + 90 * torch.rand(500, generator=g, dtype=torch.float64)
    theta0 = (2 * torch.rand(500, generator=g, dtype=torch.float64) - 1) * math.pi
    s = torch.arange(-9, 11, dtype=torch.float64)
    poses = toy.expert_poses(radius, theta0, s)  # (500, 20, 3)
    r = poses[..., :2].norm(dim=-1)
    torch.testing.assert_close(r, radius[:, None].expand_as(r))
    step = (poses[:, 1:, :2] - poses[:, :-1, :2]).norm(dim=-1)  # chord of a 1 m arc: 1 m within 1e-3
    assert ((step - 1.0).abs() < 1e-3).all()
    # heading is the counter-clockwise tangent, and the motion follows the heading
    polar = torch.atan2(poses[..., 1], poses[..., 0])
    assert (toy.wrap_angle(poses[..., 2] - polar - math.pi / 2).abs() < 1e-9).all()
    cross = poses[..., 0] * poses[..., 1].roll(-1, 1) - poses[..., 1] * poses[..., 0].roll(-1, 1)
    assert (cross[:, :-1] > 0).all()  # counter-clockwise


def test_bc_samples_are_expert_ego_frame_data():
    x, y = toy.sample_bc_batch(_gen(2), (1000,), CFG, perturb=False)
    assert x.shape == (1000, 32) and y.shape == (1000, 3)
    hist = x[:, :30].reshape(1000, 10, 3)
    torch.testing.assert_close(hist[:, -1], torch.zeros(1000, 3, dtype=torch.float64))  # current = origin
    assert (((hist[:, 1:, :2] - hist[:, :-1, :2]).norm(dim=-1) - 1).abs() < 1e-3).all()
    assert (x[:, 30:].abs() < 1e-9).all()  # the expert is on the circle: nearest point = ego position
    # next step: 1 m ahead, turning left (counter-clockwise) by 1/R, so dyaw in [1/100, 1/10]
    assert ((y[:, :2].norm(dim=-1) - 1).abs() < 1e-3).all()
    assert ((y[:, 0] > 0.99) & (y[:, 1] > 0) & (y[:, 2] >= 0.01 - 1e-9) & (y[:, 2] <= 0.1 + 1e-9)).all()


def test_perturbed_recovery_starts_off_the_path_and_rejoins_it():
    radius = torch.tensor([30.0, 80.0], dtype=torch.float64)
    theta0 = torch.tensor([0.3, -2.0], dtype=torch.float64)
    d0 = torch.tensor([1.5, -2.0], dtype=torch.float64)
    m0 = torch.tensor([0.05, -0.1], dtype=torch.float64)
    hist, fut = toy.perturbed_recovery(radius, theta0, d0, m0, CFG, horizon=10)
    assert hist.shape == (2, 10, 3) and fut.shape == (2, 10, 3)
    r_now = hist[:, -1, :2].norm(dim=-1)
    torch.testing.assert_close(r_now, radius + d0)  # current pose displaced outwards by d0
    torch.testing.assert_close(fut[:, -1, :2].norm(dim=-1), radius)  # back on the path after 10 m
    polar = torch.atan2(fut[:, -1, 1], fut[:, -1, 0])
    assert (toy.wrap_angle(fut[:, -1, 2] - polar - math.pi / 2).abs() < 1e-9).all()  # and tangent again
    # the lateral offset shrinks monotonically along the recovery
    off = (fut[..., :2].norm(dim=-1) - radius[:, None]).abs()
    assert (off[:, 1:] <= off[:, :-1] + 1e-9).all()
    # no perturbation = the expert
    e_hist, e_fut = toy.perturbed_recovery(radius, theta0, torch.zeros(2, dtype=torch.float64),
                                           torch.zeros(2, dtype=torch.float64), CFG, horizon=10)
    torch.testing.assert_close(e_fut, toy.expert_poses(radius, theta0, toy.future_arc(CFG, 10)))
    torch.testing.assert_close(e_hist, toy.expert_poses(radius, theta0, toy.history_arc(CFG)))
    # BC-perturb's training data: about perturb_prob of the samples are perturbed, with 10-step labels
    x, y = toy.sample_bc_batch(_gen(3), (4000,), CFG, perturb=True)
    assert y.shape == (4000, 30)
    perturbed = x[:, 30:].norm(dim=-1) > 1e-6
    assert abs(perturbed.double().mean().item() - CFG.perturb_prob) < 0.03


# ---- CCIL frames ----------------------------------------------------------------------------------------
def test_ccil_frame_x_axis_points_at_centre_and_input_is_radial_offset():
    g = _gen(4)
    pos = (torch.rand(300, 10, 2, generator=g, dtype=torch.float64) - 0.5) * 200
    origins, angles = toy.ccil_frames(pos, 1.0, g)
    centre = toy.to_frame(torch.zeros_like(origins), origins, angles)
    torch.testing.assert_close(centre[..., 0], origins.norm(dim=-1))  # centre straight ahead on +x
    assert (centre[..., 1].abs() < 1e-9).all()
    inp = toy.ccil_inputs(origins, angles, 50.0).reshape(300, 10, 2)
    torch.testing.assert_close(inp[..., 0], origins.norm(dim=-1) - 50.0)
    assert (inp[..., 1].abs() < 1e-9).all()
    # test time: no noise, the origin is the true position
    o0, _ = toy.ccil_frames(pos, 0.0)
    torch.testing.assert_close(o0, pos)


def test_ccil_origin_noise_has_stated_std_independent_per_frame():
    n = 20000
    pos = torch.zeros(n, 10, 2, dtype=torch.float64) + torch.tensor([50.0, 0.0], dtype=torch.float64)
    origins, _ = toy.ccil_frames(pos, CFG.ccil_noise_std, _gen(5))
    eps = (origins - pos).reshape(-1, 2)
    assert CFG.ccil_noise_std == 1.0
    assert (eps.mean(0).abs() < 0.02).all()  # standard error 1/sqrt(2e5) ~ 0.002
    assert ((eps.std(0) - 1.0).abs() < 0.02).all()
    per_frame = (origins - pos)[..., 0]  # (n, 10): frames' noises are uncorrelated
    corr = torch.corrcoef(per_frame.T)
    assert (corr - torch.eye(10, dtype=torch.float64)).abs().max() < 0.05
    # and the training inputs carry it: radial offsets of an on-circle expert have std ~ 1 m
    x, y = toy.sample_ccil_batch(_gen(6), (n,), CFG)
    assert x.shape == (n, 20) and y.shape == (n, 3)
    assert abs(x[:, 0::2].std().item() - 1.0) < 0.03
    assert (x[:, 1::2].abs() < 1e-9).all()
    # target: about 1 m per step clockwise in the frame (y < 0: the frame's y-axis is the clockwise tangent)
    assert abs(y[:, 1].median().item() + 1.0) < 0.05


# ---- closed loop and the off-road metric -----------------------------------------------------------------
def _const(v):
    v = torch.tensor(v, dtype=torch.float32)
    return lambda x: v.expand(len(x), len(v))


def _thetas(n=16, seed=7):
    return (2 * torch.rand(n, generator=_gen(seed), dtype=torch.float64) - 1) * math.pi


def test_exact_expert_policies_stay_on_the_road():
    r = CFG.test_radius
    bc_step = [r * math.sin(1 / r), r * (1 - math.cos(1 / r)), 1 / r]  # ego frame
    ccil_step = [r - r * math.cos(1 / r), -r * math.sin(1 / r), 1 / r - math.pi / 2]  # centre-pointing frame
    for method, step in (("bc", bc_step), ("bc_perturb", bc_step * 10), ("ccil", ccil_step)):
        traj = toy.unroll(method, _const(step), _thetas(), CFG, 100)
        res = toy.road_metrics(traj, CFG)
        assert res["off_road_fraction"] == 0.0, method
        assert res["mean_final_radial_error_m"] < 1e-3, method
        # one metre of arc per step, counter-clockwise: 100 steps = 100 / 50 rad
        dtheta = np.unwrap(np.arctan2(traj[..., 1], traj[..., 0]), axis=1)[:, -1] - np.arctan2(
            traj[:, 0, 1], traj[:, 0, 0])
        np.testing.assert_allclose(dtheta, 100 / r, rtol=1e-3)


def test_bad_policies_leave_the_road():
    # straight ahead (BC's ego frame) leaves the 4 m road within ~15 steps; after 100 it is sqrt(50^2+100^2)
    res = toy.road_metrics(toy.unroll("bc", _const([1.0, 0.0, 0.0]), _thetas(), CFG, 100), CFG)
    assert res["off_road_fraction"] == 1.0 and res["n_off_road"] == 16
    assert res["mean_final_radial_error_m"] == pytest.approx(math.hypot(50, 100) - 50, abs=1e-3)
    assert 13 <= res["median_first_off_road_step"] <= 16
    # CCIL stepping away from the goal (frame -x) leaves after 3 steps
    res = toy.road_metrics(toy.unroll("ccil", _const([-1.0, 0.0, 0.0]), _thetas(), CFG, 100), CFG)
    assert res["off_road_fraction"] == 1.0 and res["mean_final_radial_error_m"] == pytest.approx(100, abs=1e-3)
    # untrained networks mostly wander off too
    for method in toy.METHODS:
        i, o = toy.io_dims(method, CFG)
        net = toy.EnsembleMLP(64, [i, 128, 128, o], _gen(8))
        res = toy.road_metrics(toy.unroll(method, net.policy(), _thetas(64), CFG, 100), CFG)
        assert res["off_road_fraction"] > 0.3, method


def test_road_metrics_counts_band_exits_and_divergence():
    t = np.zeros((3, 5, 3))
    t[:, :, 0] = 50.0
    t[1, 2, 0] = 52.5  # leaves the band once, comes back
    t[2, 3:, 0] = np.nan  # diverged
    res = toy.road_metrics(t, CFG)
    assert res["n_off_road"] == 2 and res["off_road_fraction"] == pytest.approx(2 / 3)
    assert res["n_diverged"] == 1 and res["mean_final_radial_error_m"] == 0.0


def test_ensemble_members_are_independent():
    net = toy.EnsembleMLP(3, [20, 128, 128, 3], _gen(9))
    assert [tuple(w.shape) for w in net.weights] == [(3, 20, 128), (3, 128, 128), (3, 128, 3)]
    x = torch.randn(3, 8, 20, generator=_gen(10))
    y0 = net(x)
    x2 = x.clone()
    x2[1] += 5.0
    y1 = net(x2)
    torch.testing.assert_close(y0[[0, 2]], y1[[0, 2]])
    assert not torch.allclose(y0[1], y1[1])
    # a member's gradient comes from its own loss only
    (net(x)[0].abs().mean()).backward()
    assert all(w.grad[1:].abs().max() == 0 for w in net.weights)
    assert all(w.grad[0].abs().max() > 0 for w in net.weights)
    # members are different initialisations
    assert not torch.allclose(net.weights[0][0], net.weights[0][1])


# ---- arguments ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"inits": 0}, "inits must be >= 1"),
    ({"inits": -3}, "inits must be >= 1"),
    ({"inits": 2.5}, "inits must be an integer"),
    ({"inits": True}, "inits must be an integer"),
    ({"steps": 0}, "steps must be >= 1"),
    ({"steps": "100"}, "steps must be an integer"),
    ({"rollout_steps": 0}, "rollout_steps must be >= 1"),
    ({"seed": -1}, "seed must be an integer >= 0"),
])
def test_bad_arguments_raise(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_toy(tmp_path / "x", progress=False, **kwargs)
    assert not (tmp_path / "x").exists()  # rejected before anything is written


def test_output_that_is_a_file_is_rejected(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        run_toy(f, inits=1, steps=1, progress=False)
