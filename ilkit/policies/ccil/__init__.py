"""CCIL, context-conditioned imitation learning (`--policy.type=ccil`): importing this package registers the config."""

from ilkit.policies.ccil.configuration_ccil import CCILConfig
from ilkit.policies.ccil.lqr import lqr_smooth
from ilkit.policies.ccil.modeling_ccil import CCILPolicy, ccil_loss
from ilkit.policies.ccil.processor_ccil import make_ccil_pre_post_processors

__all__ = ["CCILConfig", "CCILPolicy", "ccil_loss", "lqr_smooth", "make_ccil_pre_post_processors"]
