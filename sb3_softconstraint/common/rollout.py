"""Deterministic episodes of a trained policy on raw observations: what demonstrations are recorded from and what
the shipped demos are replayed with."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint.envs.sparse import SPARSE_SETTINGS, make_sparse_env

__all__ = ["Rollout", "evaluate", "make_eval_env", "rollout"]


@dataclasses.dataclass
class Rollout:
    """One episode of a deterministic policy: raw observations, executed actions, dense (and sparse) rewards."""

    obs: np.ndarray
    acts: np.ndarray
    rews: np.ndarray
    seed: int
    sparse_rews: np.ndarray | None = None

    @property
    def sparse_return(self) -> float | None:
        return None if self.sparse_rews is None else float(self.sparse_rews.sum())

    @property
    def episode_return(self) -> float:
        return float(self.rews.sum(dtype=np.float64))

    def __len__(self) -> int:
        return len(self.rews)


def rollout(model: BaseAlgorithm, obs_normalizer: VecNormalize | None, env: gym.Env, seed: int) -> Rollout:
    """Run one episode of ``model``'s deterministic policy in ``env`` reset with ``seed``.

    :param model: the policy
    :param obs_normalizer: VecNormalize whose (frozen) statistics normalise observations for the policy, or None
    :param env: a Gymnasium env (not vectorised, not normalised), so that recorded observations are raw; a
        :class:`~sb3_softconstraint.envs.SparseReward` env gives the same episode, with its sparse rewards recorded too
    :param seed: seed of ``env.reset``; the same seed reproduces the episode
    :return: the recorded episode
    """
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards, sparse_rewards = [], [], [], []
    done = False
    while not done:
        policy_obs = obs_normalizer.normalize_obs(obs) if obs_normalizer is not None else obs
        action, _ = model.predict(policy_obs, deterministic=True)  # predict() clips Box actions to the bounds
        observations.append(np.array(obs))
        actions.append(np.array(action))
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(info.get("dense_reward", reward)))
        sparse_rewards.append(info.get("sparse_reward"))
        done = terminated or truncated
    sparse = None if sparse_rewards[0] is None else np.asarray(sparse_rewards, dtype=np.float64)
    return Rollout(np.stack(observations), np.stack(actions), np.asarray(rewards, dtype=np.float64), seed, sparse)


def make_eval_env(env_id: str) -> gym.Env:
    """The task with its sparse reward recorded beside the dense one when it has a sparse setting."""
    return make_sparse_env(env_id) if env_id in SPARSE_SETTINGS else gym.make(env_id)


def evaluate(model: BaseAlgorithm, obs_normalizer: VecNormalize | None, env: gym.Env, seeds: Sequence[int]) -> list[Rollout]:
    """Roll out one deterministic episode per seed (see :func:`rollout`)."""
    return [rollout(model, obs_normalizer, env, seed) for seed in seeds]
