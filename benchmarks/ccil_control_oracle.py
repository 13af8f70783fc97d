"""Diagnostic: CCIL's execution stack (LQR smoothing + ilkit's tracker) driven by *perfect* predictions.

For each scene the privileged expert is rolled out first; then an oracle policy replays, at every step t, the
expert's own next `horizon` poses (world frame) as its prediction, executed (a) tracked directly, (b) smoothed
by `lqr_smooth` from the true ego state and then tracked — exactly what `CCILPolicy` does with its own
prediction. Differences between (a) and (b) are due to the execution stack alone, not to learning.

    python benchmarks/ccil_control_oracle.py --scenes 10 --seed 0 --w-acc 0.1 0.01
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch


class OraclePolicy:
    """Replays the expert's future poses from the current step (the expert rollout of the same scene)."""

    def __init__(self, expert_states: np.ndarray, horizon: int, use_lqr: bool, weights) -> None:
        self.states, self.horizon, self.use_lqr = expert_states, horizon, use_lqr
        self.weights = weights
        self.columns = 3
        self.t, self.history = 0, []

    def reset(self) -> None:
        self.t, self.history = 0, []

    def select_action(self, batch):
        from ilkit.policies.ccil.lqr import lqr_smooth
        from ilkit.policies.ccil.modeling_ccil import lqr_initial_state, unwrap_from
        from ilkit.policies.features.frames import Frame, from_frame, to_frame

        state = batch["observation.state"].reshape(-1).double().numpy()
        idx = np.minimum(np.arange(self.t + 1, self.t + 1 + self.horizon), len(self.states) - 1)
        future = self.states[idx]
        self.t += 1
        if not self.use_lqr:
            return torch.from_numpy(future[:, :3].astype(np.float32))[None]
        frame = Frame(state[:2], np.float64(state[2]))
        xy, yaw, _ = to_frame(future[:, :2], future[:, 2], frame)
        self.history = [*self.history[-2:], state]
        x0 = lqr_initial_state(np.stack(self.history), frame, 0.1)
        targets = np.concatenate([xy, unwrap_from(x0[2], yaw)[:, None]], -1)
        smooth = lqr_smooth(targets, x0, 0.1, self.weights)
        wxy, wyaw, _ = from_frame(smooth[:, :2], smooth[:, 2], frame)
        return torch.from_numpy(np.concatenate([wxy, wyaw[:, None]], -1)[:, :self.columns].astype(np.float32))[None]


def main() -> None:
    from ilkit.eval.metrics import discomfort_share, l2_to_reference
    from ilkit.eval.policies import EvalPolicy, expert_policy
    from ilkit.eval.rollout import run_scenes, seed_scenes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--horizon", type=int, default=15)
    p.add_argument("--w-acc", type=float, nargs="+", default=[0.1], help="LQR acceleration weight(s) to compare")
    p.add_argument("--columns", type=int, default=3, choices=(2, 3),
                   help="3: track the LQR's (x, y, yaw); 2: track its (x, y) with path-derived headings")
    args = p.parse_args()
    from ilkit.policies.ccil.lqr import LQRWeights

    torch.set_num_threads(1)
    out = {}
    for scenario in ("roundabout", "intersection"):
        scenes = seed_scenes(scenario, args.scenes, args.seed)
        experts = run_scenes(expert_policy(), scenes)
        modes = [("tracked", None)] + [(f"lqr(w_acc={w})+tracked", LQRWeights(w_acc=w)) for w in args.w_acc]
        for mode, weights in modes:
            rows = []
            for scene, ref in zip(scenes, experts):
                oracle = EvalPolicy(f"oracle-{mode}", OraclePolicy(ref.states, args.horizon, weights is not None,
                                                                   weights))
                oracle.policy.columns = args.columns
                log = run_scenes(oracle, [scene])[0]
                rows.append({"collision": log.collision, "offroad": log.offroad, "success": log.success,
                             "l2": l2_to_reference(log.xy, ref.xy), "discomfort": discomfort_share(log.xy)})
            out[f"{scenario}/{mode}"] = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            print(scenario, mode, json.dumps(out[f"{scenario}/{mode}"]))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
