"""Model-level paths no other test reaches: the MMD caps, the biased estimator and bandwidth lists, one-hot
Discrete actions, the cost GAE, ``sub_sampling_factor`` with costs, gSDE and the learning-rate schedule of the
cost critic.

Each expected value is computed here independently (numpy pairwise distances, explicit loops over the buffer,
torch autograd on the surrogate written out), never by calling the function under test.
"""

import numpy as np
import pytest
import torch as th
from helpers import TINY, actor_vector, collect_one_batch
from scipy.spatial.distance import cdist
from stable_baselines3.common.env_util import make_vec_env

from sb3_softconstraint import MMDImitation, SoftConstraintTRPO
from sb3_softconstraint.common import guided


def kernel_matrix(a: np.ndarray, b: np.ndarray, bandwidths) -> np.ndarray:
    """Sum over the bandwidths of exp(-|a_i - b_j|^2 / (2 sigma^2)), in float64."""
    sq = cdist(a, b, "sqeuclidean")
    return sum(np.exp(-sq / (2.0 * sigma**2)) for sigma in np.atleast_1d(bandwidths))


def numpy_mmd2(x: np.ndarray, y: np.ndarray, bandwidths, unbiased: bool) -> float:
    k_xx, k_yy, k_xy = kernel_matrix(x, x, bandwidths), kernel_matrix(y, y, bandwidths), kernel_matrix(x, y, bandwidths)
    n, m = len(x), len(y)
    if unbiased:
        return (k_xx.sum() - np.trace(k_xx)) / (n * (n - 1)) + (k_yy.sum() - np.trace(k_yy)) / (m * (m - 1)) - 2 * k_xy.mean()
    return k_xx.mean() + k_yy.mean() - 2 * k_xy.mean()


def numpy_witness(points: np.ndarray, x: np.ndarray, y: np.ndarray, bandwidths) -> np.ndarray:
    return kernel_matrix(points, x, bandwidths).mean(axis=1) - kernel_matrix(points, y, bandwidths).mean(axis=1)


def standardised(model) -> tuple[np.ndarray, np.ndarray]:
    return tuple(x.cpu().numpy().astype(np.float64) for x in model._standardised_features())


class Spy:
    """Wraps a function of :mod:`sb3_softconstraint.common.guided` and keeps the arguments of every call."""

    def __init__(self, function):
        self.function, self.calls = function, []

    def __call__(self, *args, **kwargs):
        self.calls.append(([a.detach().cpu().numpy().astype(np.float64) if th.is_tensor(a) else a for a in args], kwargs))
        return self.function(*args, **kwargs)


def rows_of(sub: np.ndarray, full: np.ndarray) -> np.ndarray:
    """The index in ``full`` of each row of ``sub`` (every row must be there)."""
    distances = cdist(sub, full)
    index = distances.argmin(axis=1)
    assert np.allclose(distances[np.arange(len(sub)), index], 0.0, atol=1e-5)
    return index


# ---------------------------------------------------------------- MMD caps
@pytest.mark.parametrize("demo_cap, batch_cap", [(50, 40), (None, None), (10_000, 10_000)])
def test_mmd_caps_limit_the_samples_that_enter_mmd2(pendulum_demos, monkeypatch, demo_cap, batch_cap):
    mmd2_spy, witness_spy = Spy(guided.mmd2), Spy(guided.witness)
    monkeypatch.setattr(guided, "mmd2", mmd2_spy)
    monkeypatch.setattr(guided, "witness", witness_spy)
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=1.0, mmd_max_demo_samples=demo_cap,
        mmd_max_batch_samples=batch_cap, center_cost=False, seed=0, **TINY,
    )  # fmt: skip
    collect_one_batch(model)
    model._compute_guidance()
    agent_x, demo_x = standardised(model)
    assert (len(agent_x), len(demo_x)) == (128, 400)
    ((x, y, *_), _), ((points, wx, wy, *_), _) = mmd2_spy.calls[0], witness_spy.calls[0]
    expected_n, expected_m = min(128, batch_cap or 128), min(400, demo_cap or 400)
    assert (len(x), len(y)) == (expected_n, expected_m)
    # Distinct rows of the batch and of the demos, the same subsamples in MMD^2 and in the witness ...
    assert len(set(rows_of(x, agent_x))) == expected_n and len(set(rows_of(y, demo_x))) == expected_m
    np.testing.assert_array_equal(wx, x)
    np.testing.assert_array_equal(wy, y)
    # ... the witness evaluated at every step of the batch, and the logged MMD^2 that of the subsamples.
    np.testing.assert_allclose(points, agent_x)
    expected = numpy_mmd2(x, y, 1.0, unbiased=True)
    assert model.logger.name_to_value["train/mmd2"] == pytest.approx(expected, rel=1e-4, abs=1e-6)
    np.testing.assert_allclose(
        model.rollout_buffer.flat_view("costs"), 2 * numpy_witness(agent_x, x, y, 1.0), rtol=1e-4, atol=1e-5
    )


# ---------------------------------------------------------------- estimator and bandwidth lists
@pytest.mark.parametrize("estimator", ["biased", "unbiased"])
@pytest.mark.parametrize("bandwidth", [[0.5, 2.0, 6.0], 2.0])
def test_estimator_and_bandwidth_list_reach_the_update(pendulum_demos, estimator, bandwidth):
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=bandwidth, mmd_estimator=estimator,
        mmd_max_demo_samples=None, seed=0, **TINY,
    )  # fmt: skip
    collect_one_batch(model)
    mmd2_now = model._compute_guidance()
    agent_x, demo_x = standardised(model)
    assert model.kernel_bandwidth_ == list(np.atleast_1d(bandwidth).astype(float))
    expected = numpy_mmd2(agent_x, demo_x, bandwidth, unbiased=estimator == "unbiased")
    assert mmd2_now == pytest.approx(expected, rel=1e-4, abs=1e-6)
    assert model.logger.name_to_value["train/mmd2"] == pytest.approx(expected, rel=1e-4, abs=1e-6)
    # The other estimator (or one kernel of the sum) gives a clearly different value.
    other = numpy_mmd2(agent_x, demo_x, bandwidth, unbiased=estimator != "unbiased")
    assert abs(other - expected) > 1e-3 * abs(expected)
    if isinstance(bandwidth, list):
        assert abs(numpy_mmd2(agent_x, demo_x, bandwidth[0], unbiased=estimator == "unbiased") - expected) > 0.1 * abs(
            expected
        )
    costs = 2 * numpy_witness(agent_x, agent_x, demo_x, bandwidth)
    np.testing.assert_allclose(model.rollout_buffer.flat_view("costs"), costs - costs.mean(), rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- Discrete actions
@pytest.mark.parametrize("algo", [SoftConstraintTRPO, MMDImitation])
def test_discrete_actions_enter_the_features_one_hot(algo, cartpole_demos):
    model = algo("MlpPolicy", "CartPole-v1", demos=cartpole_demos, seed=0, **TINY)
    collect_one_batch(model)
    obs = model.rollout_buffer.flat_view("observations")
    actions = model.rollout_buffer.flat_view("actions").astype(int).flatten()
    assert set(actions) == {0, 1}
    agent_x = model._features(th.as_tensor(obs), th.as_tensor(model.rollout_buffer.flat_view("actions"))).numpy()
    np.testing.assert_array_equal(agent_x, np.hstack([obs, np.eye(2)[actions]]))
    demo_x = model._demo_features(model._resolve_demos()).numpy()
    np.testing.assert_array_equal(demo_x, np.hstack([cartpole_demos.obs, np.eye(2)[cartpole_demos.acts.astype(int)]]))
    # Standardised by the demos: MMD^2 of the batch is that of these one-hot features.
    model._compute_guidance()
    mean, std = demo_x.mean(axis=0), demo_x.std(axis=0, ddof=1)
    # floored at 0.1 x the median std (torch's median: the lower middle value of an even count)
    std = np.maximum(std, max(0.1 * np.sort(std)[(len(std) - 1) // 2], 1e-6))
    sigma = model.kernel_bandwidth_
    expected = numpy_mmd2((agent_x - mean) / std, (demo_x - mean) / std, sigma, unbiased=True)
    assert model.logger.name_to_value["train/mmd2"] == pytest.approx(expected, rel=1e-4, abs=1e-6)


# ---------------------------------------------------------------- cost GAE
def brute_force_cost_targets(costs, values, starts, last_values, last_dones, gamma, lam):
    """(cost-to-go, GAE(lambda) advantages) by explicit sums over each step's future, env by env.

    ``starts[t, e]``: step t of env e begins an episode; ``last_dones[e]``: the step after the rollout does.
    The cost-to-go sums the discounted costs up to the episode's end, or bootstraps with ``last_values`` at the
    rollout's end; the advantage sums (gamma lambda)^l delta_{t+l} over the same stretch.
    """
    n_steps, n_envs = costs.shape
    returns, advantages = np.zeros((n_steps, n_envs)), np.zeros((n_steps, n_envs))

    def next_value(t, e):  # V(s_{t+1}) or 0 if the episode ended at t; also whether it did
        ends = bool(last_dones[e]) if t == n_steps - 1 else bool(starts[t + 1, e])
        following = last_values[e] if t == n_steps - 1 else values[t + 1, e]
        return (0.0 if ends else float(following)), ends

    for e in range(n_envs):
        for t in range(n_steps):
            total, discount = 0.0, 1.0
            for k in range(t, n_steps):
                total += discount * float(costs[k, e])
                discount *= gamma
                following, ends = next_value(k, e)
                if ends:
                    break
                if k == n_steps - 1:
                    total += discount * following
            returns[t, e] = total
            advantage, weight = 0.0, 1.0
            for k in range(t, n_steps):
                following, ends = next_value(k, e)
                advantage += weight * (float(costs[k, e]) + gamma * following - float(values[k, e]))
                weight *= gamma * lam
                if ends:
                    break
            advantages[t, e] = advantage
    return returns, advantages


def test_cost_returns_and_gae_match_a_brute_force_computation(cartpole_demos):
    # CartPole: terminations (no time-limit truncation in 96 steps), two envs to check the (n_steps, n_envs) layout.
    env = make_vec_env("CartPole-v1", n_envs=2, seed=3)
    model = SoftConstraintTRPO(
        "MlpPolicy", env, demos=cartpole_demos, seed=0, cost_gamma=0.9, cost_gae_lambda=0.7,
        **{**TINY, "n_steps": 48, "batch_size": 32},
    )  # fmt: skip
    collect_one_batch(model)
    model._compute_guidance()
    buffer = model.rollout_buffer
    assert buffer.episode_starts[1:].sum() >= 4  # several episodes end inside the batch

    def cost_critic(obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return model.cost_critic(th.as_tensor(obs, dtype=th.float32).reshape(len(obs), -1)).numpy().flatten()

    obs = buffer.observations  # (n_steps, n_envs, 4)
    values_before = cost_critic(obs.reshape(-1, 4)).reshape(48, 2)
    last_before = cost_critic(model._last_obs)
    model._fit_critics()
    values_after = cost_critic(obs.reshape(-1, 4)).reshape(48, 2)
    last_after = cost_critic(model._last_obs)
    assert not np.allclose(values_before, values_after)  # the critic was refit in between

    costs, starts, dones = buffer.costs, buffer.episode_starts, model._last_episode_starts
    expected_returns, _ = brute_force_cost_targets(costs, values_before, starts, last_before, dones, 0.9, 0.7)
    _, expected_advantages = brute_force_cost_targets(costs, values_after, starts, last_after, dones, 0.9, 0.7)
    np.testing.assert_allclose(buffer.cost_returns, expected_returns, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(buffer.cost_advantages, expected_advantages, rtol=1e-4, atol=1e-5)
    # What the update reads: each sample's cost advantage is that of its own step.
    data = next(buffer.get(batch_size=None))
    index = rows_of(data.observations.numpy().astype(np.float64), obs.reshape(-1, 4).astype(np.float64))
    np.testing.assert_allclose(data.cost_advantages.numpy(), expected_advantages.reshape(-1)[index], rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- sub_sampling_factor with costs
def test_sub_sampling_factor_takes_the_cost_gradient_on_the_same_subsample(pendulum_demos, monkeypatch):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, sub_sampling_factor=4, seed=0, **TINY)
    collect_one_batch(model)
    model._compute_guidance()
    model._fit_critics()
    batches = []
    get = model.rollout_buffer.get

    def recorded_get(*args, **kwargs):
        for batch in get(*args, **kwargs):
            batches.append(batch)
            yield batch

    monkeypatch.setattr(model.rollout_buffer, "get", recorded_get)
    problem = model._linearise()
    (full,) = batches
    assert len(full.observations) == 128
    # b written out on every 4th sample of the batch the update read: grad of mean((A_c - mean A_c) ratio).
    obs, actions, old_log_prob = full.observations[::4], full.actions[::4], full.old_log_prob[::4]
    cost_advantages = full.cost_advantages[::4] - full.cost_advantages[::4].mean()
    params = problem.actor_params
    log_prob = model.policy.get_distribution(obs).log_prob(actions)
    objective = (cost_advantages * th.exp(log_prob - old_log_prob)).mean()
    expected_b = th.cat([grad.flatten() for grad in th.autograd.grad(objective, params)])
    assert expected_b.norm() > 1e-6
    th.testing.assert_close(problem.b, expected_b, rtol=1e-4, atol=1e-7)
    # On all 128 samples it would differ.
    log_prob_all = model.policy.get_distribution(full.observations).log_prob(full.actions)
    all_adv = full.cost_advantages - full.cost_advantages.mean()
    b_all = th.autograd.grad((all_adv * th.exp(log_prob_all - full.old_log_prob)).mean(), params)
    assert (th.cat([g.flatten() for g in b_all]) - problem.b).norm() > 1e-3 * problem.b.norm()


def test_sub_sampling_factor_trains(pendulum_demos):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, sub_sampling_factor=3, seed=0, **TINY)
    before = actor_vector(model).clone()
    model.learn(128 * 2)
    assert model._n_updates == 2 and not th.equal(before, actor_vector(model))


# ---------------------------------------------------------------- gSDE
def test_gsde_trains(pendulum_demos):
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, use_sde=True, sde_sample_freq=4, seed=0, **TINY
    )
    assert model.policy.use_sde
    before = actor_vector(model).clone()
    log_std_before = model.policy.log_std.detach().clone()
    model.learn(128 * 3)
    assert model._n_updates == 3
    assert np.isfinite(model.logger.name_to_value["train/mmd2"])
    assert not th.equal(before, actor_vector(model))
    assert not th.equal(log_std_before, model.policy.log_std.detach())  # gSDE's exploration matrix is an actor parameter
    assert model.policy.log_std.shape == (16, 1)  # (features of the last layer, action dim): gSDE's, not a diagonal std


# ---------------------------------------------------------------- learning-rate schedule
@pytest.mark.parametrize("cost_learning_rate", [None, 5e-4])
def test_learning_rate_schedule_reaches_the_cost_critic(pendulum_demos, cost_learning_rate):
    def schedule(progress_remaining: float) -> float:
        return 1e-3 * progress_remaining

    seen = []

    class Recorded(SoftConstraintTRPO):
        def train(self) -> None:
            super().train()
            progress = self._current_progress_remaining
            seen.append(
                (progress, self.policy.optimizer.param_groups[0]["lr"], self.cost_critic_optimizer.param_groups[0]["lr"])
            )

    model = Recorded(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, learning_rate=schedule, cost_learning_rate=cost_learning_rate,
        seed=0, **TINY,
    )  # fmt: skip
    model.learn(128 * 3)
    assert len(seen) == 3 and len({progress for progress, _, _ in seen}) == 3
    for progress, policy_lr, cost_lr in seen:
        assert policy_lr == pytest.approx(schedule(progress))
        assert cost_lr == pytest.approx(schedule(progress) if cost_learning_rate is None else cost_learning_rate)
