"""Check the sparse-reward thresholds: a random policy should almost never earn sparse reward, and PPO trained on
the sparse reward with a small budget should mostly fail (paper Table 1, PPO row).

One task per call; each call merges its entry into the output JSON, so the tasks can be run one after the other::

    sb3-softcon calibrate --env Hopper-v5 --ppo-timesteps 50000 --out demos/calibration.json

PPO uses the same rl-zoo3 hyperparameters as the experts (:data:`sb3_softconstraint.tools.experts.EXPERT_HYPERPARAMS`),
trained on ``make_sparse_vec_env`` with VecNormalize; its final policy is evaluated deterministically.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint.envs.sparse import (
    FORWARD_DISTANCE,
    SPARSE_SETTINGS,
    TIP_HEIGHT_THRESHOLD,
    make_sparse_env,
    make_sparse_vec_env,
)
from sb3_softconstraint.tools.experts import EXPERT_HYPERPARAMS, _ppo_kwargs, _to_json, package_versions

__all__ = ["episode_returns", "main"]


def episode_returns(env: gym.Env, policy: Any, seeds: Sequence[int]) -> dict[str, Any]:
    """Dense and sparse returns of one episode per seed of ``policy(obs) -> action`` in a ``SparseReward`` env.

    :param env: an env made with :func:`~sb3_softconstraint.envs.make_sparse_env`
    :param policy: maps an observation to an action
    :param seeds: reset seeds (also seed the action space, for random policies)
    :return: per-episode lists ``dense``, ``sparse``, ``length`` and their summary
    """
    dense, sparse, lengths = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            if terminated or truncated:
                dense.append(float(info["episode"]["r"]))
                sparse.append(float(info["episode"]["sparse_r"]))
                lengths.append(int(info["episode"]["l"]))
                break
    return dict(
        n_episodes=len(dense),
        dense_mean=float(np.mean(dense)),
        dense_std=float(np.std(dense)),
        sparse_mean=float(np.mean(sparse)),
        sparse_max=float(np.max(sparse)),
        fraction_with_sparse_reward=float(np.mean(np.array(sparse) > 0)),
        mean_length=float(np.mean(lengths)),
        dense=dense,
        sparse=sparse,
    )


def _threshold(env_id: str) -> dict[str, Any]:
    if env_id in FORWARD_DISTANCE:
        return dict(setting="S2", forward_distance=FORWARD_DISTANCE[env_id])
    if env_id == "InvertedDoublePendulum-v5":
        return dict(setting="S3", tip_height_threshold=TIP_HEIGHT_THRESHOLD)
    return dict(setting="S1", goal="the task's own goal termination")


def calibrate(env_id: str, n_random: int, ppo_timesteps: int, n_eval: int, seed: int) -> dict[str, Any]:
    """Random-policy and sparse-PPO returns of ``env_id`` (see the module docstring)."""
    torch.set_num_threads(1)
    env = make_sparse_env(env_id)
    entry: dict[str, Any] = dict(threshold=_threshold(env_id))
    entry["random_policy"] = episode_returns(env, lambda _: env.action_space.sample(), range(n_random))
    if ppo_timesteps > 0:
        params = EXPERT_HYPERPARAMS[env_id]
        venv = VecNormalize(make_sparse_vec_env(env_id, n_envs=params["n_envs"], seed=seed), gamma=params.get("gamma", 0.99))
        model = PPO("MlpPolicy", venv, seed=seed, device="cpu", **_ppo_kwargs(params))
        start = time.time()
        model.learn(ppo_timesteps)
        venv.training = False
        train_sparse = [info["sparse_r"] for info in model.ep_info_buffer]
        train_dense = [info["r"] for info in model.ep_info_buffer]
        entry["ppo_sparse"] = dict(
            timesteps=ppo_timesteps,
            seed=seed,
            hyperparams=params,
            train_s=round(time.time() - start, 1),
            last_train_episodes=dict(dense_mean=float(np.mean(train_dense)), sparse_mean=float(np.mean(train_sparse))),
            final_policy_deterministic=episode_returns(
                env, lambda obs: model.predict(venv.normalize_obs(obs), deterministic=True)[0], range(1000, 1000 + n_eval)
            ),
        )
    return entry


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="sb3-softcon calibrate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", required=True, choices=sorted(SPARSE_SETTINGS))
    parser.add_argument("--n-random", type=int, default=50, help="random-policy episodes")
    parser.add_argument("--ppo-timesteps", type=int, default=50_000, help="0: skip PPO")
    parser.add_argument("--n-eval", type=int, default=10, help="evaluation episodes of the PPO policy")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="demos/calibration.json")
    args = parser.parse_args(argv)
    entry = calibrate(args.env, args.n_random, args.ppo_timesteps, args.n_eval, args.seed)
    entry["command"] = " ".join(["sb3-softcon calibrate", *sys.argv[1:]])
    entry["versions"] = package_versions()
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.exists() else {}
    results[args.env] = entry
    out.write_text(_to_json(results) + "\n")
    summary = {k: v for k, v in entry["random_policy"].items() if k not in ("dense", "sparse")}
    print(f"{args.env}: random {summary}", flush=True)
    if "ppo_sparse" in entry:
        final = {k: v for k, v in entry["ppo_sparse"]["final_policy_deterministic"].items() if k not in ("dense", "sparse")}
        print(f"{args.env}: PPO on sparse reward {final}", flush=True)


if __name__ == "__main__":
    main()
