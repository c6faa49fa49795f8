"""Rollout buffer that carries a per-step cost beside the reward.

The cost of a demo-guided update (twice the MMD witness, :doc:`/modules/softcon`, *An update*, step 3) is only
known once the whole batch is in, so it is written after collection with :meth:`CostRolloutBuffer.set_costs`, and
its returns and GAE advantages are computed the same way SB3 computes them for the reward.
"""

from collections.abc import Generator
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecNormalize


class CostRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor


def discounted_gae(
    signal: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    last_dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> np.ndarray:
    """GAE(lambda) advantages of a per-step ``signal`` laid out (n_steps, n_envs), as SB3 does for rewards."""
    advantages = np.zeros_like(signal, dtype=np.float32)
    last_gae = np.zeros(signal.shape[1], dtype=np.float32)
    for step in reversed(range(signal.shape[0])):
        if step == signal.shape[0] - 1:
            next_non_terminal = 1.0 - last_dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = signal[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae = delta + gamma * gae_lambda * next_non_terminal * last_gae
        advantages[step] = last_gae
    return advantages


class CostRolloutBuffer(RolloutBuffer):
    """
    SB3's rollout buffer plus ``costs``, ``cost_values``, ``cost_returns`` and ``cost_advantages``.

    :param buffer_size: steps per environment (the algorithm's ``n_steps``)
    :param observation_space: observation space
    :param action_space: action space
    :param device: PyTorch device
    :param gae_lambda: GAE lambda of the reward advantages
    :param gamma: discount of the reward returns
    :param n_envs: number of parallel environments
    :param cost_gamma: discount of the cost returns
    :param cost_gae_lambda: GAE lambda of the cost advantages
    """

    costs: np.ndarray
    cost_values: np.ndarray
    cost_returns: np.ndarray
    cost_advantages: np.ndarray
    #: (step, env) of each episode a time limit cut during the rollout, and its terminal observation
    truncated_steps: list[tuple[int, int]]
    terminal_observations: list[np.ndarray]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        gae_lambda: float = 1,
        gamma: float = 0.99,
        n_envs: int = 1,
        cost_gamma: float = 0.99,
        cost_gae_lambda: float = 0.95,
    ):
        self.cost_gamma = cost_gamma
        self.cost_gae_lambda = cost_gae_lambda
        super().__init__(
            buffer_size, observation_space, action_space, device=device, gae_lambda=gae_lambda, gamma=gamma, n_envs=n_envs
        )

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        self.costs = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.truncated_steps = []
        self.terminal_observations = []
        super().reset()

    def flat_view(self, name: str) -> np.ndarray:
        """An array of the full buffer as (n_steps * n_envs, ...), in time-major order, before ``get()`` flattens."""
        assert not self.generator_ready, "flat_view() is for the (n_steps, n_envs) layout, before get()"
        array = getattr(self, name)
        return array.reshape(self.buffer_size * self.n_envs, *array.shape[2:])

    def set_costs(self, costs: np.ndarray) -> None:
        """Write the per-step costs, given in the time-major order of :meth:`flat_view`."""
        self.costs = np.asarray(costs, dtype=np.float32).reshape(self.buffer_size, self.n_envs)

    def record_truncation(self, step: int, env: int, terminal_observation: np.ndarray) -> None:
        """Note that a time limit ended the episode of env ``env`` at rollout step ``step``, in ``terminal_observation``."""
        self.truncated_steps.append((step, env))
        self.terminal_observations.append(np.asarray(terminal_observation))

    def _bootstrapped_costs(self, truncation_values: np.ndarray | None) -> np.ndarray:
        """The costs, plus ``cost_gamma * V_c(terminal observation)`` at each truncated step when values are given
        (SB3's time-limit bootstrap of the reward, applied to the cost)."""
        if truncation_values is None or not self.truncated_steps:
            return self.costs
        steps, envs = np.asarray(self.truncated_steps).T
        costs = self.costs.copy()
        costs[steps, envs] += self.cost_gamma * np.asarray(truncation_values, dtype=np.float32).reshape(-1)
        return costs

    def compute_cost_returns(
        self,
        cost_values: np.ndarray,
        last_cost_values: np.ndarray,
        dones: np.ndarray,
        truncation_values: np.ndarray | None = None,
    ) -> None:
        """Monte-Carlo cost-to-go (GAE with lambda = 1), bootstrapped with ``last_cost_values`` at the rollout end and,
        given ``truncation_values`` (V_c of :attr:`terminal_observations`), at the time-limit truncations."""
        advantages = self._cost_gae(cost_values, last_cost_values, dones, truncation_values, gae_lambda=1.0)
        self.cost_returns = advantages + self.cost_values

    def compute_cost_advantages(
        self,
        cost_values: np.ndarray,
        last_cost_values: np.ndarray,
        dones: np.ndarray,
        truncation_values: np.ndarray | None = None,
    ) -> None:
        """GAE(cost_gae_lambda) cost advantages from (refitted) cost-critic values, bootstrapped as
        :meth:`compute_cost_returns`."""
        self.cost_advantages = self._cost_gae(cost_values, last_cost_values, dones, truncation_values, self.cost_gae_lambda)

    def _cost_gae(
        self,
        cost_values: np.ndarray,
        last_cost_values: np.ndarray,
        dones: np.ndarray,
        truncation_values: np.ndarray | None,
        gae_lambda: float,
    ) -> np.ndarray:
        """GAE(gae_lambda) of the (bootstrapped) costs against ``cost_values``, which it keeps as :attr:`cost_values`."""
        self.cost_values = cost_values.reshape(self.buffer_size, self.n_envs).astype(np.float32)
        costs = self._bootstrapped_costs(truncation_values)
        return discounted_gae(
            costs, self.cost_values, self.episode_starts, last_cost_values, dones, self.cost_gamma, gae_lambda
        )

    #: generator of the sample order of :meth:`get`; the demo-guided models set theirs, seeded from the
    #: model's seed. None: numpy's global generator, as SB3's ``RolloutBuffer``.
    rng: np.random.Generator | None = None

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:  # type: ignore[override]
        """SB3's ``RolloutBuffer.get`` (shuffled samples, in minibatches or all at once) with the cost arrays,
        the order drawn from :attr:`rng`: with ``sub_sampling_factor`` > 1 it decides which samples TRPO keeps."""
        assert self.full, "get() needs a full buffer"
        n_samples = self.buffer_size * self.n_envs
        indices = (self.rng if self.rng is not None else np.random).permutation(n_samples)
        if not self.generator_ready:
            names = ("observations", "actions", "values", "log_probs", "advantages", "returns")
            for name in (*names, "cost_advantages", "cost_returns", "cost_values", "costs"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        batch_size = n_samples if batch_size is None else batch_size
        for start in range(0, n_samples, batch_size):
            yield self._get_samples(indices[start : start + batch_size])

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> CostRolloutBufferSamples:  # type: ignore[override]
        data = (
            self.observations[batch_inds],
            self.actions[batch_inds].astype(np.float32, copy=False),
            self.values[batch_inds].flatten(),
            self.log_probs[batch_inds].flatten(),
            self.advantages[batch_inds].flatten(),
            self.returns[batch_inds].flatten(),
            self.cost_advantages[batch_inds].flatten(),
            self.cost_returns[batch_inds].flatten(),
        )
        return CostRolloutBufferSamples(*tuple(map(self.to_torch, data)))
