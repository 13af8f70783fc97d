"""LeRobot pre/post-processors of the drone policy: LeRobot's default pipelines. With IDENTITY
normalisation everywhere they only batch and move tensors; the model scales its inputs itself."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from ilkit.policies.safe_drone_il.configuration_safe_drone_il import SafeDroneILConfig


def make_safe_drone_il_pre_post_processors(
    config: SafeDroneILConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
