"""LeRobot pre/post-processors of the BC policy: LeRobot's default pipelines (rename, batch, device,
normalise | unnormalise, to CPU). With `BCConfig.normalization_mapping` the observations pass unchanged
(the model builds the ego frame from world-frame values) and the action is MEAN_STD-normalised with the
dataset stats; the postprocessor returns physical actions (acceleration m/s^2, steering rad)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from ilkit.policies.bc.configuration_bc import BCConfig


def make_bc_pre_post_processors(
    config: BCConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
           PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
