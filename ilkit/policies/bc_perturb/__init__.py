"""BC with ego-pose perturbation (`--policy.type=bc_perturb`): importing this package registers the config."""

from ilkit.policies.bc_perturb.configuration_bc_perturb import BCPerturbConfig
from ilkit.policies.bc_perturb.modeling_bc_perturb import BCPerturbPolicy, perturb_batch
from ilkit.policies.bc_perturb.processor_bc_perturb import make_bc_perturb_pre_post_processors

__all__ = ["BCPerturbConfig", "BCPerturbPolicy", "make_bc_perturb_pre_post_processors", "perturb_batch"]
