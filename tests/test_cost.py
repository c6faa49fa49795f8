"""The per-step cost of the demo-guided methods: twice the MMD witness, centred on the batch mean.

Why centred: MMD^2 compares the *normalised* distribution of the batch's state-action pairs with the
demos'. For a terminating chain that distribution is d(x) = n(x) / N (n: expected visits, N: expected
episode length), so grad E_d[f] = grad sum_x n(x) (f(x) - E_d[f]) / N: the return gradient of the centred
cost. The raw cost adds a term in grad N, i.e. it rewards or punishes episode length by the sign of the
mean witness. The exact tabular computation below checks that identity by finite differences, and sampled
episodes of the same chain through the package's CostRolloutBuffer check that its cost advantages of the
batch-centred cost estimate that gradient (and those of the raw cost do not).
"""

import numpy as np
import pytest
from gymnasium import spaces
from helpers import TINY, collect_one_batch
from test_mmd import brute_witness

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.common.buffers import CostRolloutBuffer


@pytest.mark.parametrize("center", [True, False])
def test_per_step_cost_is_twice_the_witness_centred_on_the_batch(pendulum_demos, center):
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=1.0, center_cost=center, seed=0, **TINY
    )
    collect_one_batch(model)
    model._compute_guidance()
    agent_x, demo_x = (x.numpy().astype(np.float64) for x in model._standardised_features())
    expected = 2.0 * brute_witness(agent_x, agent_x, demo_x, 1.0)
    assert abs(expected.mean()) > 1e-3  # the raw witness is not already centred on this batch
    if center:
        expected = expected - expected.mean()
    np.testing.assert_allclose(model.rollout_buffer.flat_view("costs"), expected, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- exact tabular chain
def _visits(logits: np.ndarray, transitions: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Expected visits n(s, a) of an episode; ``transitions[s, a]`` sums to less than one (the rest ends it)."""
    policy = np.exp(logits - logits.max(axis=1, keepdims=True))
    policy /= policy.sum(axis=1, keepdims=True)
    state_to_state = np.einsum("sa,sat->st", policy, transitions)
    state_visits = np.linalg.solve((np.eye(len(start)) - state_to_state).T, start)
    return state_visits[:, None] * policy


def _finite_difference(function, logits: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    grad = np.zeros_like(logits)
    for index in np.ndindex(logits.shape):
        step = np.zeros_like(logits)
        step[index] = eps
        grad[index] = (function(logits + step) - function(logits - step)) / (2 * eps)
    return grad


def _gradients(logits, transitions, start, cost):
    visits = _visits(logits, transitions, start)
    length, mean_cost = visits.sum(), (visits * cost).sum() / visits.sum()

    def normalised_mean(theta):  # E_d[f], what MMD^2's first variation sees
        n = _visits(theta, transitions, start)
        return (n * cost).sum() / n.sum()

    def centred_return(theta):  # expected episode return of f - E_d[f], E_d[f] held at theta_k
        return (_visits(theta, transitions, start) * (cost - mean_cost)).sum()

    def raw_return(theta):
        return (_visits(theta, transitions, start) * cost).sum()

    return (
        _finite_difference(normalised_mean, logits),
        _finite_difference(centred_return, logits) / length,
        _finite_difference(raw_return, logits) / length,
    )


def _random_chain(rng: np.random.Generator, n_states: int = 4, n_actions: int = 3):
    transitions = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    transitions *= rng.uniform(0.5, 0.95, size=(n_states, n_actions, 1))  # leave mass for termination
    start = rng.dirichlet(np.ones(n_states))
    cost = rng.uniform(0.0, 1.0, size=(n_states, n_actions))  # a positive mean cost, as on Hopper
    return transitions, start, cost, rng.normal(size=(n_states, n_actions))


def test_centred_cost_return_gradient_is_the_normalised_occupancy_gradient():
    """The identity itself, exactly (finite differences of the tabular chain's expected visits)."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        transitions, start, cost, logits = _random_chain(rng)
        true, centred, raw = _gradients(logits, transitions, start, cost)
        np.testing.assert_allclose(centred, true, rtol=1e-5, atol=1e-8)
        assert np.linalg.norm(raw - true) > 0.1 * np.linalg.norm(true)


def _rollout(rng, logits, transitions, start, n_steps: int, n_envs: int):
    """Sampled steps of the chain, (n_steps, n_envs), with SB3's episode_starts and the final states and dones."""
    policy = np.exp(logits - logits.max(axis=1, keepdims=True))
    policy /= policy.sum(axis=1, keepdims=True)
    n_states, n_actions = logits.shape
    states = np.zeros((n_steps, n_envs), dtype=int)
    actions = np.zeros((n_steps, n_envs), dtype=int)
    starts = np.zeros((n_steps, n_envs), dtype=np.float32)
    state, new_episode = rng.choice(n_states, size=n_envs, p=start), np.ones(n_envs, dtype=bool)
    for t in range(n_steps):
        states[t], starts[t] = state, new_episode
        action = (rng.random((n_envs, 1)) > policy[state].cumsum(axis=1)).sum(axis=1)
        actions[t] = action
        # next state t' with probability transitions[s, a, t'], termination with the rest (index n_states)
        probabilities = np.concatenate([transitions[state, action], 1 - transitions[state, action].sum(1, keepdims=True)], 1)
        following = (rng.random((n_envs, 1)) > probabilities.cumsum(axis=1)).sum(axis=1)
        new_episode = following == n_states
        state = np.where(new_episode, rng.choice(n_states, size=n_envs, p=start), np.minimum(following, n_states - 1))
    return states, actions, starts, state, new_episode, policy


@pytest.mark.parametrize("center", [True, False])
def test_package_cost_advantages_give_the_normalised_occupancy_gradient(center):
    """Sampled episodes of the chain through the package's CostRolloutBuffer (cost centred on the batch mean as
    ``center_cost`` does, GAE(0.95) cost advantages with the exact value function as the critic): the per-step mean
    of A_c grad log pi, which b is at theta_k, estimates grad E_d[f] (computed exactly) only for the centred cost."""
    transitions, start, cost, logits = _random_chain(np.random.default_rng(4))
    true, _, raw = _gradients(logits, transitions, start, cost)
    n_steps, n_envs = 2000, 64
    states, actions, starts, last_states, last_dones, policy = _rollout(
        np.random.default_rng(4), logits, transitions, start, n_steps, n_envs
    )
    step_costs = cost[states, actions]
    shift = step_costs.mean() if center else 0.0  # the batch mean, as DemoGuidedTRPO._compute_guidance centres
    # exact value of the (shifted) cost: V = (I - P_pi)^-1 r_pi, with the chain's termination
    state_to_state = np.einsum("sa,sat->st", policy, transitions)
    values = np.linalg.solve(np.eye(len(start)) - state_to_state, (policy * (cost - shift)).sum(axis=1))
    buffer = CostRolloutBuffer(
        n_steps, spaces.Discrete(len(start)), spaces.Discrete(cost.shape[1]), device="cpu", n_envs=n_envs,
        cost_gamma=1.0, cost_gae_lambda=0.95,
    )  # fmt: skip
    buffer.episode_starts = starts
    buffer.set_costs((step_costs - shift).reshape(-1))
    buffer.compute_cost_advantages(values[states].reshape(-1), values[last_states], last_dones)
    # grad of log softmax: onehot(a) - pi(. | s) in the row of s
    score = np.zeros((n_steps * n_envs, *logits.shape))
    flat_states, flat_actions = states.reshape(-1), actions.reshape(-1)
    score[np.arange(len(flat_states)), flat_states] -= policy[flat_states]
    score[np.arange(len(flat_states)), flat_states, flat_actions] += 1.0
    estimate = (buffer.cost_advantages.reshape(-1, 1, 1) * score).mean(axis=0)
    error = np.linalg.norm(estimate - true) / np.linalg.norm(true)
    if center:
        assert error < 0.1, error
    else:
        # the raw cost's estimate follows its own (different) gradient, which includes d(episode length)
        assert error > 0.5 and np.linalg.norm(estimate - raw) < 0.1 * np.linalg.norm(raw)


def test_raw_positive_cost_rewards_ending_the_episode():
    """From the start state, action 0 ends the episode and action 1 enters a lower-cost state that lasts ~10
    steps: the normalised distribution improves with action 1, but the raw positive cost prefers to stop."""
    transitions = np.zeros((2, 2, 2))
    transitions[0, 1, 1] = 1.0
    transitions[1, :, 1] = 0.9
    start = np.array([1.0, 0.0])
    cost = np.array([[1.0, 1.0], [0.5, 0.5]])
    true, centred, raw = _gradients(np.zeros((2, 2)), transitions, start, cost)
    # Minimising cost moves the logits against the gradient: d/d(logit of action 1 at the start) decides.
    assert true[0, 1] < 0 and centred[0, 1] < 0
    assert raw[0, 1] > 0
