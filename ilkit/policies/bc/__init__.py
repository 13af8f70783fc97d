"""Behaviour cloning (`--policy.type=bc`): importing this package registers the config with LeRobot."""

from ilkit.policies.bc.configuration_bc import BCConfig
from ilkit.policies.bc.modeling_bc import BCPolicy
from ilkit.policies.bc.processor_bc import make_bc_pre_post_processors

__all__ = ["BCConfig", "BCPolicy", "make_bc_pre_post_processors"]
