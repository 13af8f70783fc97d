"""Pre/post-processors of CCIL: LeRobot's default pipelines. With `CCILConfig.normalization_mapping` (IDENTITY)
observations reach the model in the world frame, and the postprocessor passes the waypoints through."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from ilkit.policies.ccil.configuration_ccil import CCILConfig


def make_ccil_pre_post_processors(
    config: CCILConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
