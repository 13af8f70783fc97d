"""`BCPerturbConfig` (`--policy.type=bc_perturb`): BC trained with ego-pose perturbation and corrective labels.

The baseline of ../shared/specs/ccil.md section 9 ("BC-perturb: vectorized open-loop planner with ego
history and perturbation") and section 11 ("BC ... with and without perturbation or DART noise"). The
model, features, normalisation and plugin mechanics are BC's (`ilkit.policies.bc.configuration_bc`); only
training differs, by the recipe of `ilkit.policies.bc_perturb.modeling_bc_perturb.perturb_batch`.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from ilkit.policies.bc.configuration_bc import BCConfig


@PreTrainedConfig.register_subclass("bc_perturb")
@dataclass
class BCPerturbConfig(BCConfig):
    """BC's fields, plus the perturbation recipe (training only; inference is exactly BC):

        perturb_prob: share of training samples that are perturbed.
        lateral_sigma: std of the lateral offset of the current ego pose, m (spec 11 sweeps origin noise
            sigma in {0, 1, 2} m for 4 m lanes; 1 m by default).
        lateral_max: the lateral offset is clipped to +-lateral_max, m.
        heading_sigma: std of the heading offset of the current ego pose, rad.
        heading_max: the heading offset is clipped to +-heading_max, rad.
        stanley_gain: gain k of the corrective steering law, 1/s (see `perturb_batch`).
        min_speed: speed floor of the corrective law, m/s (avoids huge corrections when stopped).
        recovery_s: the correction fades linearly to 0 over this horizon along an action chunk, s.
        steering_limit: corrective steering labels are clipped to +-steering_limit, rad (highway-env's
            ContinuousAction range, pi/4).
        fps: dataset rate, Hz (chunk step spacing for `recovery_s`).
    """

    perturb_prob: float = 0.5
    lateral_sigma: float = 1.0
    lateral_max: float = 2.0
    heading_sigma: float = 0.1
    heading_max: float = 0.3
    stanley_gain: float = 1.0
    min_speed: float = 1.0
    recovery_s: float = 1.0
    steering_limit: float = 0.7853981633974483
    fps: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.perturb_prob <= 1.0:
            raise ValueError(f"perturb_prob must be in [0, 1], got {self.perturb_prob}")
