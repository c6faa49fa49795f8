"""Shared pieces of the algorithm tests: tiny settings, scripted demonstrators, log readers."""

import csv
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

from sb3_softconstraint import Demonstrations

TINY = dict(n_steps=128, batch_size=64, n_critic_updates=2, cg_max_steps=5, policy_kwargs=dict(net_arch=[16, 16]))


def controller_demos(env_id: str, n_steps: int, controller, seed: int = 0) -> Demonstrations:
    """Demos of a fixed controller (not random: the agent's initial policy must be clearly different)."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    records: dict[str, list] = {"obs": [], "acts": [], "episode_starts": [], "rews": []}
    start = True
    for _ in range(n_steps):
        action = controller(obs)
        records["obs"].append(obs)
        records["acts"].append(action)
        records["episode_starts"].append(start)
        obs, reward, terminated, truncated, _ = env.step(action)
        records["rews"].append(reward)
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return Demonstrations(**{key: np.array(value) for key, value in records.items()})


def read_progress(folder: Path) -> list[dict[str, str]]:
    """Rows of progress.csv that carry an update (SB3 dumps the logs before train(), so the first has none)."""
    with open(folder / "progress.csv") as file:
        return [row for row in csv.DictReader(file) if row.get("train/mmd2")]


def csv_logged(model, folder: Path) -> None:
    model.set_logger(configure(str(folder), ["csv"]))


def actor_vector(model) -> th.Tensor:
    return th.cat([p.detach().flatten() for name, p in model.policy.named_parameters() if "value" not in name])


def collect_one_batch(model) -> None:
    """Fill the model's rollout buffer once, as learn() does before train()."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs)
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
