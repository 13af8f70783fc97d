"""Pre/post-processors of BC-perturb: BC's (LeRobot's default pipelines; action MEAN_STD, observations as is)."""

from __future__ import annotations

from ilkit.policies.bc.processor_bc import make_bc_pre_post_processors
from ilkit.policies.bc_perturb.configuration_bc_perturb import BCPerturbConfig


def make_bc_perturb_pre_post_processors(config: BCPerturbConfig, dataset_stats=None):
    return make_bc_pre_post_processors(config, dataset_stats)
