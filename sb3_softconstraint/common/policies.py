"""Policies beside the algorithms: loading a trained demonstrator, and a features extractor that reads part of the
observation."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["ObservationPrefix", "load_policy", "with_observation_prefix"]


class ObservationPrefix(BaseFeaturesExtractor):
    """Features = the first ``size`` entries of a flat observation (``sb3-softcon experts train --policy-obs-dims``).

    Ant-v5's observation is its 27 positions and velocities followed by 78 clipped contact forces; with
    ``size=27`` the policy and value function see what Ant-v4's default observation holds, while the recorded
    demos keep the task's full observation.

    :param observation_space: the flat (1-D) observation space
    :param size: how many leading entries the features keep (between 1 and the observation's length)
    """

    def __init__(self, observation_space: gym.spaces.Box, size: int):
        if len(observation_space.shape) != 1 or not 0 < size <= observation_space.shape[0]:
            raise ValueError(f"ObservationPrefix size {size}: needs a flat observation of at least that many entries, "
                             f"got shape {observation_space.shape}")  # fmt: skip
        super().__init__(observation_space, features_dim=size)
        self.size = size

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations[:, : self.size]


def with_observation_prefix(params: dict[str, Any], size: int) -> dict[str, Any]:
    """``params`` with a policy that reads only the first ``size`` observation entries (:class:`ObservationPrefix`)."""
    policy_kwargs = {**params.get("policy_kwargs", {}), "features_extractor_class": ObservationPrefix,
                     "features_extractor_kwargs": {"size": size}}  # fmt: skip
    return {**params, "policy_kwargs": policy_kwargs}


def load_policy(model_path: str | Path, vecnormalize_path: str | Path | None, env_id: str) -> tuple[PPO, VecNormalize | None]:
    """Load a checkpoint for evaluation: the PPO model and its frozen observation normaliser.

    :param model_path: the model ``.zip``
    :param vecnormalize_path: the VecNormalize ``.pkl`` saved with it (None if the model was trained without)
    :param env_id: Gymnasium id of the task
    :return: the model (on CPU) and the normaliser (``training=False``, ``norm_reward=False``) or None
    """
    model = PPO.load(model_path, device="cpu")
    if vecnormalize_path is None:
        return model, None
    normalizer = VecNormalize.load(str(vecnormalize_path), make_vec_env(env_id, n_envs=1))
    normalizer.training = False
    normalizer.norm_reward = False
    return model, normalizer
