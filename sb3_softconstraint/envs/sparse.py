"""Sparse-reward versions of Gymnasium control tasks (paper Sec. 5.1, settings S1-S3).

The agent is trained on a sparse reward, but every logged, evaluated and printed return stays the task's original
dense return (Table 1's footnote). :class:`SparseReward` guarantees this by always keeping an SB3
:class:`~stable_baselines3.common.monitor.Monitor` *inside* itself: the Monitor sees the dense reward and writes the
dense episode return (``info["episode"]["r"]``, ``monitor.csv``), SB3's ``_wrap_env`` and ``make_vec_env`` detect it,
and the sparse episode return is added beside it as ``info["episode"]["sparse_r"]``.

Settings (thresholds are the module constants below, chosen with :mod:`sb3_softconstraint.tools.calibrate`):

* **S1** MountainCarContinuous-v0: +1 on the step the car reaches the goal (the task's own termination), else 0.
* **S2** Hopper-v5, Walker2d-v5, HalfCheetah-v5, Ant-v5: +1 each time the torso's x coordinate has advanced a
  further :data:`FORWARD_DISTANCE` beyond the best milestone reached so far (measured from its x at reset), else 0.
* **S3** InvertedDoublePendulum-v5: +1 on each step the tip of the second pole (the ``tip`` site) is higher than
  :data:`TIP_HEIGHT_THRESHOLD`, else 0.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped, make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "DENSE_REWARD_ENV_VAR",
    "FORWARD_DISTANCE",
    "SPARSE_SETTINGS",
    "TIP_HEIGHT_THRESHOLD",
    "ForwardMilestones",
    "GoalReached",
    "SparseReturnLogger",
    "SparseReward",
    "TipAboveHeight",
    "make_sparse_env",
    "make_sparse_vec_env",
]

#: S2: distance (in x, metres) the torso must advance beyond the previous milestone for each +1.
FORWARD_DISTANCE: dict[str, float] = {
    "Hopper-v5": 1.0,
    "Walker2d-v5": 1.0,
    "HalfCheetah-v5": 5.0,
    "Ant-v5": 5.0,
}
#: S3: height of the second pole's tip above which a step earns +1. Fully upright the tip is at 1.2 (the task
#: terminates below 1.0), so this asks for both poles within about 0.03 rad of upright. Initial states are up to
#: 0.1 rad off, so a random policy earns a little in its first steps (see demos/calibration.json).
TIP_HEIGHT_THRESHOLD: float = 1.1995


#: Set this environment variable to ``1`` to make :class:`SparseReward` pass the dense reward through (the sparse one
#: stays in ``info``): rl-zoo3's enjoy prints the sum of the rewards it receives, so run
#: ``SB3_SOFTCONSTRAINT_DENSE_REWARD=1 python -m rl_zoo3.enjoy ...`` to have it print dense returns.
DENSE_REWARD_ENV_VAR = "SB3_SOFTCONSTRAINT_DENSE_REWARD"


class GoalReached:
    """S1: +1 on the step the task terminates by reaching its goal (MountainCar's only termination), else 0."""

    setting = "S1"

    def reset(self, env: gym.Env) -> None:
        pass

    def __call__(self, env: gym.Env, terminated: bool) -> float:
        position = float(env.unwrapped.state[0])  # type: ignore[attr-defined]
        return float(terminated and position >= env.unwrapped.goal_position)  # type: ignore[attr-defined]


class ForwardMilestones:
    """S2: +1 each time the torso's x has advanced ``distance`` beyond the last milestone (first one: x at reset).

    :param distance: milestone spacing in metres
    """

    setting = "S2"

    def __init__(self, distance: float):
        if distance <= 0:
            raise ValueError(f"distance must be positive, got {distance}")
        self.distance = distance
        self.next_milestone = np.inf

    @staticmethod
    def torso_x(env: gym.Env) -> float:
        # the root joint's first coordinate is the torso's x for Hopper, Walker2d, HalfCheetah (slide) and Ant (free)
        return float(env.unwrapped.data.qpos[0])  # type: ignore[attr-defined]

    def reset(self, env: gym.Env) -> None:
        self.next_milestone = self.torso_x(env) + self.distance

    def __call__(self, env: gym.Env, terminated: bool) -> float:
        x = self.torso_x(env)
        reached = 0
        while x >= self.next_milestone:
            reached += 1
            self.next_milestone += self.distance
        return float(reached)


class TipAboveHeight:
    """S3: +1 on each step the ``tip`` site of the second pole is above ``height``, else 0.

    :param height: height threshold (world z of the tip)
    """

    setting = "S3"

    def __init__(self, height: float):
        self.height = height

    def reset(self, env: gym.Env) -> None:
        pass

    @staticmethod
    def tip_height(env: gym.Env) -> float:
        unwrapped = env.unwrapped
        return float(unwrapped.data.site("tip").xpos[2])  # type: ignore[attr-defined]

    def __call__(self, env: gym.Env, terminated: bool) -> float:
        return float(self.tip_height(env) > self.height)


SparseRewardFn = GoalReached | ForwardMilestones | TipAboveHeight

#: Sparse reward of each supported task (the key is the Gymnasium id of the dense task).
SPARSE_SETTINGS: dict[str, Callable[[], SparseRewardFn]] = {
    "MountainCarContinuous-v0": GoalReached,
    "InvertedDoublePendulum-v5": lambda: TipAboveHeight(TIP_HEIGHT_THRESHOLD),
    **{env_id: (lambda d=distance: ForwardMilestones(d)) for env_id, distance in FORWARD_DISTANCE.items()},
}


def _task_id(env: gym.Env) -> str:
    spec = env.spec if env.spec is not None else env.unwrapped.spec
    if spec is None:
        raise ValueError("the env has no spec: pass `sparse_reward=` explicitly or make it with gym.make(<id>)")
    return spec.id


class SparseReward(gym.Wrapper):
    """Replace a task's dense reward by its sparse reward (paper Sec. 5.1), keeping the dense return logged.

    A :class:`~stable_baselines3.common.monitor.Monitor` is inserted below this wrapper unless ``env`` already has
    one, so the episode return that SB3 and rl-zoo3 log, evaluate and write to ``monitor.csv`` is the dense one.
    Each step's ``info`` gets ``"sparse_reward"`` and ``"dense_reward"``; at the end of an episode
    ``info["episode"]`` (written by the inner Monitor) gets ``"sparse_r"``, the sparse episode return.

    Usable as ``wrapper_class`` of ``make_vec_env`` and as rl-zoo3's ``env_wrapper:
    sb3_softconstraint.envs.SparseReward``. Do not put another Monitor *around* it (``make_vec_env`` on an env
    factory that already returns a ``SparseReward`` does): that Monitor would record the sparse return. For the same
    reason no ``Sparse<Task>`` Gymnasium ids are registered: ``make_vec_env`` and rl-zoo3 put an unconditional
    Monitor around whatever ``gym.make`` returns; use the dense id with this wrapper instead.

    :param env: the dense task, made with ``gym.make`` (its id selects the setting in :data:`SPARSE_SETTINGS`)
    :param sparse_reward: the sparse reward function; default: the one of the env's id
    """

    def __init__(self, env: gym.Env, sparse_reward: SparseRewardFn | None = None):
        if sparse_reward is None:
            task_id = _task_id(env)
            if task_id not in SPARSE_SETTINGS:
                raise ValueError(f"no sparse setting for {task_id!r}; supported: {sorted(SPARSE_SETTINGS)}")
            sparse_reward = SPARSE_SETTINGS[task_id]()
        if not is_wrapped(env, Monitor):
            env = Monitor(env)
        super().__init__(env)
        self.sparse_reward = sparse_reward
        self.sparse_return = 0.0
        self.pass_dense = os.environ.get(DENSE_REWARD_ENV_VAR, "0") == "1"
        if self.pass_dense:
            warnings.warn(f"{DENSE_REWARD_ENV_VAR}=1: SparseReward returns the DENSE reward (for evaluation only)")

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.sparse_reward.reset(self.env)
        self.sparse_return = 0.0
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, dense_reward, terminated, truncated, info = self.env.step(action)
        reward = self.sparse_reward(self.env, terminated)
        self.sparse_return += reward
        info["sparse_reward"] = reward
        info["dense_reward"] = float(dense_reward)
        if "episode" in info:
            info["episode"]["sparse_r"] = self.sparse_return
        return obs, float(dense_reward) if self.pass_dense else reward, terminated, truncated, info


def make_sparse_env(env_id: str, **kwargs: Any) -> SparseReward:
    """The sparse version of task ``env_id`` in one line, e.g. ``PPO("MlpPolicy", make_sparse_env("Hopper-v5"))``.

    :param env_id: Gymnasium id of the dense task (a key of :data:`SPARSE_SETTINGS`)
    :param kwargs: passed to ``gym.make``
    :return: ``SparseReward(Monitor(gym.make(env_id, **kwargs)))``
    """
    return SparseReward(gym.make(env_id, **kwargs))


def make_sparse_vec_env(env_id: str, n_envs: int = 1, seed: int | None = None, **kwargs: Any) -> VecEnv:
    """``make_vec_env(env_id, ..., wrapper_class=SparseReward)``: sparse rewards, dense Monitor returns.

    :param env_id: Gymnasium id of the dense task
    :param n_envs: number of envs
    :param seed: seed of the first env (``seed + i`` for env i)
    :param kwargs: further keyword arguments of ``make_vec_env``
    """
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, wrapper_class=SparseReward, **kwargs)


class SparseReturnLogger(BaseCallback):
    """Log the mean sparse episode return beside SB3's dense ``rollout/ep_rew_mean``.

    Reads ``"sparse_r"`` from the episode infos in ``model.ep_info_buffer`` (written by :class:`SparseReward`) and
    records ``rollout/sparse_ep_rew_mean`` at the end of each rollout. rl-zoo3: ``callback:
    sb3_softconstraint.envs.SparseReturnLogger`` in the hyperparameters.

    :param verbose: verbosity level
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        sparse = [info["sparse_r"] for info in self.model.ep_info_buffer or [] if "sparse_r" in info]
        if sparse:
            self.logger.record("rollout/sparse_ep_rew_mean", float(np.mean(sparse)))
