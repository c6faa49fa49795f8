"""The time-limit bootstrap of the cost returns (``cost_truncation_bootstrap``), against independent computations."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from helpers import TINY
from stable_baselines3.common.env_util import make_vec_env

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.common.buffers import CostRolloutBuffer

N_STEPS, N_ENVS = 7, 2
GAMMA, LAMBDA = 0.9, 0.8


def hand_gae(costs, values, next_values, ends, gamma, lam):
    """A_t = sum_l (gamma lam)^l delta_{t+l} up to the end of t's episode, one env, written forwards.

    ``next_values[t]`` is the value the step t bootstraps with (V(s_{t+1}), V(terminal obs) at a truncation, 0 at a
    termination) and ``ends[t]`` whether t's episode ends at t (or the rollout does).
    """
    deltas = [costs[t] + gamma * next_values[t] - values[t] for t in range(len(costs))]
    advantages = []
    for t in range(len(costs)):
        total, weight, u = 0.0, 1.0, t
        while True:
            total += weight * deltas[u]
            if ends[u]:
                break
            weight *= gamma * lam
            u += 1
        advantages.append(total)
    return np.array(advantages)


@pytest.fixture
def buffer_with_truncation():
    """Env 0: an episode cut by a time limit after step 2 and one terminated after step 4; env 1: no episode end."""
    box = spaces.Box(-1, 1, (1,))
    buffer = CostRolloutBuffer(N_STEPS, box, box, device="cpu", n_envs=N_ENVS, cost_gamma=GAMMA, cost_gae_lambda=LAMBDA)
    buffer.episode_starts = np.zeros((N_STEPS, N_ENVS), dtype=np.float32)
    buffer.episode_starts[0] = 1.0
    buffer.episode_starts[3, 0] = 1.0  # after the truncation
    buffer.episode_starts[5, 0] = 1.0  # after the termination
    buffer.record_truncation(2, 0, np.array([0.5], dtype=np.float32))
    rng = np.random.default_rng(0)
    buffer.set_costs(rng.normal(size=N_STEPS * N_ENVS))
    values = rng.normal(size=(N_STEPS, N_ENVS)).astype(np.float32)
    last_values = rng.normal(size=N_ENVS).astype(np.float32)
    return buffer, values, last_values, np.float32(1.7)


def expected(buffer, values, last_values, terminal_value, lam, bootstrap):
    advantages = np.zeros((N_STEPS, N_ENVS))
    for env in range(N_ENVS):
        costs, v = buffer.costs[:, env], values[:, env]
        next_values = np.append(v[1:], last_values[env])
        ends = np.zeros(N_STEPS, dtype=bool)
        ends[-1] = True  # the rollout's end, bootstrapped with last_values (last dones are False)
        if env == 0:
            next_values[2] = terminal_value if bootstrap else 0.0
            next_values[4] = 0.0
            ends[[2, 4]] = True
        advantages[:, env] = hand_gae(costs, v, next_values, ends, GAMMA, lam)
    return advantages


@pytest.mark.parametrize("bootstrap", [True, False])
def test_cost_gae_bootstraps_the_truncated_step(buffer_with_truncation, bootstrap):
    buffer, values, last_values, terminal_value = buffer_with_truncation
    dones = np.zeros(N_ENVS, dtype=bool)
    truncation_values = np.array([terminal_value]) if bootstrap else None
    buffer.compute_cost_advantages(values.reshape(-1), last_values, dones, truncation_values)
    np.testing.assert_allclose(
        buffer.cost_advantages, expected(buffer, values, last_values, terminal_value, LAMBDA, bootstrap), rtol=1e-5, atol=1e-5
    )
    buffer.compute_cost_returns(values.reshape(-1), last_values, dones, truncation_values)
    np.testing.assert_allclose(
        buffer.cost_returns,
        expected(buffer, values, last_values, terminal_value, 1.0, bootstrap) + values,
        rtol=1e-5,
        atol=1e-5,
    )


def test_the_bootstrap_leaves_the_costs_and_other_steps_alone(buffer_with_truncation):
    buffer, values, last_values, terminal_value = buffer_with_truncation
    costs = buffer.costs.copy()
    dones = np.zeros(N_ENVS, dtype=bool)
    buffer.compute_cost_advantages(values.reshape(-1), last_values, dones, np.array([terminal_value]))
    with_bootstrap = buffer.cost_advantages.copy()
    buffer.compute_cost_advantages(values.reshape(-1), last_values, dones)
    np.testing.assert_array_equal(buffer.costs, costs)
    changed = np.argwhere(~np.isclose(with_bootstrap, buffer.cost_advantages))
    # Only the truncated episode's steps (env 0, steps 0-2) see the terminal value.
    assert {tuple(index) for index in changed} == {(0, 0), (1, 0), (2, 0)}


def short_pendulum(limit: int):
    return make_vec_env(lambda: gym.make("Pendulum-v1", max_episode_steps=limit), n_envs=2, seed=0)


def test_model_records_each_truncation_once_with_its_terminal_observation(pendulum_demos):
    """Time limit 32 in a 128-step rollout: the last step is a truncation too, which SB3's extra ``update_locals``
    after the loop repeats; it is recorded once. The critic's value of the terminal observation enters the cost."""
    model = SoftConstraintTRPO(
        "MlpPolicy", short_pendulum(32), demos=pendulum_demos, cost_truncation_bootstrap=True, seed=0, device="cpu", **TINY
    )
    model.learn(TINY["n_steps"] * 2)
    buffer = model.rollout_buffer
    assert buffer.truncated_steps == [(step, env) for step in (31, 63, 95, 127) for env in (0, 1)]
    terminal = np.stack(buffer.terminal_observations)
    assert terminal.shape == (8, 3)
    # Pendulum's observation is (cos, sin, angular velocity): a real state, not the reset one that follows it.
    np.testing.assert_allclose(terminal[:, 0] ** 2 + terminal[:, 1] ** 2, 1.0, rtol=1e-5)
    assert model._truncation_cost_values().shape == (8,)


def test_without_the_option_nothing_is_recorded(pendulum_demos):
    model = SoftConstraintTRPO("MlpPolicy", short_pendulum(32), demos=pendulum_demos, seed=0, device="cpu", **TINY)
    model.learn(TINY["n_steps"])
    assert model.rollout_buffer.truncated_steps == [] and model._truncation_cost_values() is None
