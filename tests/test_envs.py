"""Sparse-reward tasks: the reward definitions, and that every path logs the DENSE return with the sparse one beside it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_softconstraint.envs import (
    DENSE_REWARD_ENV_VAR,
    FORWARD_DISTANCE,
    SPARSE_SETTINGS,
    TIP_HEIGHT_THRESHOLD,
    SparseReturnLogger,
    SparseReward,
    make_sparse_env,
    make_sparse_vec_env,
)

TINY_PPO = dict(n_steps=64, batch_size=32, n_epochs=1, device="cpu", seed=0)


def _count_monitors(env: gym.Env) -> int:
    count = 0
    while isinstance(env, gym.Wrapper):
        count += isinstance(env, Monitor)
        env = env.env
    return count


def _random_episode(env: gym.Env, seed: int) -> tuple[list[float], list[float], dict]:
    """Sparse rewards, dense rewards (from info) and the final info of one random episode."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    sparse, dense = [], []
    while True:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        sparse.append(float(reward))
        dense.append(info["dense_reward"])
        if terminated or truncated:
            return sparse, dense, info


@pytest.mark.parametrize("env_id", sorted(SPARSE_SETTINGS))
def test_episode_info_is_dense_with_sparse_beside(env_id: str) -> None:
    env = make_sparse_env(env_id)
    assert _count_monitors(env) == 1
    sparse, dense, info = _random_episode(env, seed=0)
    assert info["episode"]["r"] == pytest.approx(sum(dense), abs=1e-4)
    assert info["episode"]["sparse_r"] == sum(sparse)
    assert set(sparse) <= {0.0, 1.0}
    assert sum(dense) != sum(sparse)


def test_mountain_car_goal() -> None:
    env = make_sparse_env("MountainCarContinuous-v0")
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.44, 0.06])
    _, reward, terminated, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert terminated and reward == 1.0
    assert info["dense_reward"] > 90  # the task's own +100 goal bonus minus the action cost
    env.reset(seed=0)
    _, reward, terminated, _, _ = env.step(np.array([1.0], dtype=np.float32))
    assert not terminated and reward == 0.0


@pytest.mark.parametrize("env_id", sorted(FORWARD_DISTANCE))
def test_forward_milestones(env_id: str) -> None:
    env = make_sparse_env(env_id)
    env.reset(seed=0)
    data = env.unwrapped.data
    start = float(data.qpos[0])
    distance = FORWARD_DISTANCE[env_id]
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    rewards = []
    # teleport the torso: 0.5 d (nothing), 2.2 d (two milestones at once), back to 0 and 2.5 d again (nothing new)
    for advance in (0.5, 2.2, 0.0, 2.5, 3.1):
        data.qpos[0] = start + advance * distance
        rewards.append(env.step(zero)[1])
    assert rewards == [0.0, 2.0, 0.0, 0.0, 1.0]


def test_tip_height() -> None:
    env = make_sparse_env("InvertedDoublePendulum-v5")
    env.reset(seed=0)
    unwrapped = env.unwrapped
    unwrapped.set_state(np.zeros(3), np.zeros(3))  # upright, at rest: the tip is at 1.2
    _, reward, _, _, _ = env.step(np.zeros(1, dtype=np.float32))
    assert unwrapped.data.site("tip").xpos[2] > TIP_HEIGHT_THRESHOLD and reward == 1.0
    unwrapped.set_state(np.array([0.0, 0.3, 0.0]), np.zeros(3))  # tilted by 0.3 rad: the tip is near 1.15
    _, reward, _, _, _ = env.step(np.zeros(1, dtype=np.float32))
    assert reward == 0.0


def test_explicit_monitor_is_reused() -> None:
    env = SparseReward(Monitor(gym.make("Hopper-v5")))
    assert _count_monitors(env) == 1


def test_model_given_sparse_env_logs_dense() -> None:
    env = make_sparse_env("Hopper-v5")
    model = PPO("MlpPolicy", env, **TINY_PPO)
    assert _count_monitors(model.get_env().envs[0]) == 1  # _wrap_env found our inner Monitor
    logger = SparseReturnLogger()
    model.learn(128, callback=logger)
    infos = list(model.ep_info_buffer)
    assert infos and all("sparse_r" in info for info in infos)
    assert any(info["r"] != info["sparse_r"] for info in infos)
    assert logger.logger.name_to_value["rollout/sparse_ep_rew_mean"] == pytest.approx(np.mean([i["sparse_r"] for i in infos]))


def test_make_vec_env_and_evaluate_policy_are_dense() -> None:
    for venv in (
        make_vec_env("Hopper-v5", n_envs=2, seed=0, wrapper_class=SparseReward),
        make_sparse_vec_env("Hopper-v5", n_envs=2, seed=0),
    ):
        assert all(_count_monitors(e) == 1 for e in venv.envs)
        model = PPO("MlpPolicy", venv, **TINY_PPO)
        returns, _ = evaluate_policy(model, venv, n_eval_episodes=4, return_episode_rewards=True)
        # evaluate_policy uses the Monitor's episode return when the env is Monitor-wrapped: dense, not integer
        assert not np.allclose(returns, np.round(returns))


def test_dense_passthrough_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(DENSE_REWARD_ENV_VAR, "1")
    with pytest.warns(UserWarning, match="DENSE"):
        env = make_sparse_env("Hopper-v5")
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert reward == info["dense_reward"]


ZOO_YML = """\
Hopper-v5:
  env_wrapper: sb3_softconstraint.envs.SparseReward
  callback: sb3_softconstraint.envs.SparseReturnLogger
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: 256
  n_steps: 128
  batch_size: 64
  n_epochs: 1
"""


@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp("zoo")
    (root / "sparse.yml").write_text(ZOO_YML)
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "Hopper-v5", "-conf", str(root / "sparse.yml")]
    cmd += ["-f", str(root / "logs"), "--seed", "0", "--eval-freq", "128", "--eval-episodes", "3", "--device", "cpu"]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=root)
    assert result.returncode == 0, result.stderr[-3000:]
    return root, result.stdout


@pytest.mark.slow
def test_zoo_train_monitor_and_eval_are_dense(zoo_run: tuple[Path, str]) -> None:
    root, stdout = zoo_run
    run_dir = root / "logs" / "ppo" / "Hopper-v5_1"
    monitor = pd.read_csv(next(run_dir.glob("*.monitor.csv")), skiprows=1)
    assert len(monitor) > 0 and not np.allclose(monitor["r"], np.round(monitor["r"]))
    evaluations = np.load(run_dir / "evaluations.npz")["results"]
    assert not np.allclose(evaluations, np.round(evaluations))
    assert "sparse_ep_rew_mean" in stdout


@pytest.mark.slow
def test_zoo_enjoy_prints_dense_with_switch(zoo_run: tuple[Path, str]) -> None:
    root, _ = zoo_run
    cmd = [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", "Hopper-v5", "-f", str(root / "logs")]
    cmd += ["--no-render", "-n", "300", "--deterministic", "--reward-log", str(root / "enjoy"), "--device", "cpu"]
    printed = {}
    for dense in (False, True):
        env = dict(os.environ, **{DENSE_REWARD_ENV_VAR: "1" if dense else "0"})
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=root, env=env)
        assert result.returncode == 0, result.stderr[-3000:]
        lines = result.stdout.splitlines()
        printed[dense] = [float(line.split(":")[1]) for line in lines if line.startswith("Episode Reward")]
        monitor = pd.read_csv(next((root / "enjoy").glob("*monitor.csv")), skiprows=1)["r"].to_numpy()
        # the reward log (Monitor inside the wrapper) is dense either way
        assert len(monitor) > 0 and not np.allclose(monitor, np.round(monitor))
        if dense:
            np.testing.assert_allclose(printed[True], monitor[: len(printed[True])], atol=0.01)
    assert printed[True] and printed[False]
    assert np.allclose(printed[False], np.round(printed[False]))  # without the switch enjoy sums the sparse reward
    assert not np.allclose(printed[True], np.round(printed[True]))
