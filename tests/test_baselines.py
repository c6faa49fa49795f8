"""Behaviour of the Table 1 baselines on tiny budgets."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    TINY,
    TRPO_COMPARISON,
    actor_vector,
    assert_same_step,
    collect_one_batch,
    controller_demos,
    csv_logged,
    read_progress,
    steps_on_the_same_batch,
)
from sb3_contrib import TRPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_softconstraint import AnnealedMMDPenaltyTRPO, MMDImitation, MMDPenaltyTRPO, POfD, PretrainedTRPO, pretrain_policy


def scaled_reward_env(scale: float):
    return make_vec_env(
        "Pendulum-v1",
        n_envs=1,
        seed=0,
        wrapper_class=gym.wrappers.TransformReward,
        wrapper_kwargs={"func": lambda r: scale * r},
    )


def test_mmd_il_ignores_the_reward(pendulum_demos):
    params = []
    for scale in (0.0, 1.0):
        model = MMDImitation("MlpPolicy", scaled_reward_env(scale), demos=pendulum_demos, seed=5, **TINY)
        model.learn(128 * 3)
        params.append(actor_vector(model))
    assert th.equal(params[0], params[1])
    assert model.logger.name_to_value["train/step_case"] == "recovery"


def test_penalty_without_weight_is_trpo(pendulum_demos):
    ours = MMDPenaltyTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, penalty_coef=0.0, bandwidth=1.0, seed=3, **TRPO_COMPARISON
    )
    assert_same_step(*steps_on_the_same_batch(ours, seed=11))


def test_penalty_moves_towards_the_demos_unlike_trpo(pendulum_demos, tmp_path):
    """A heavy penalty makes the step reduce the predicted MMD^2; with no penalty it need not."""
    model = MMDPenaltyTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, penalty_coef=1e3, seed=0, **TINY)
    csv_logged(model, tmp_path)
    model.learn(128 * 4)
    rows = read_progress(tmp_path)
    changes = [float(row["train/predicted_mmd2_change"]) for row in rows if row.get("train/predicted_mmd2_change")]
    assert changes and all(change < 0 for change in changes)


@pytest.mark.parametrize(
    "schedule, expected",
    [
        ("exponential", lambda k: 2.0 * 0.5**k),
        ("linear", lambda k: 2.0 * max(0.0, 1 - k / 3)),
        ("constant", lambda k: 2.0),
    ],
)
def test_penalty_annealing_schedule(pendulum_demos, tmp_path, schedule, expected):
    model = AnnealedMMDPenaltyTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, penalty_coef=2.0, penalty_schedule=schedule,
        penalty_decay=0.5, penalty_anneal_updates=3, seed=0, **TINY,
    )  # fmt: skip
    csv_logged(model, tmp_path)
    model.learn(128 * 6)
    logged = [float(row["train/penalty_coef"]) for row in read_progress(tmp_path)]
    assert len(logged) == 5
    np.testing.assert_allclose(logged, [expected(k) for k in range(5)])
    assert model.penalty_at(6) == pytest.approx(expected(6))


def test_penalty_schedule_is_validated():
    with pytest.raises(ValueError, match="penalty_schedule"):
        MMDPenaltyTRPO("MlpPolicy", "Pendulum-v1", penalty_schedule="cosine")


class RecordedRewards(gym.Wrapper):
    """Keeps every reward the environment paid, before any algorithm reshapes it."""

    def __init__(self, env: gym.Env, rewards: list):
        super().__init__(env)
        self.rewards = rewards

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.rewards.append(float(reward))
        return obs, reward, terminated, truncated, info


def test_pofd_discriminator_separates_demos_from_a_random_policy(pendulum_demos):
    paid: list[float] = []
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0, wrapper_class=RecordedRewards, wrapper_kwargs={"rewards": paid})
    model = POfD("MlpPolicy", env, demos=pendulum_demos, seed=0, discriminator_steps=200, pofd_coef=0.5, **TINY)
    collect_one_batch(model)  # the initial policy is close to random: N(0, 1) torques
    agent_x, demo_x = model._standardised_features()
    with th.no_grad():
        agent_right = (model.discriminator(agent_x) > 0).float().mean()
        demo_right = (model.discriminator(demo_x) <= 0).float().mean()
    assert 0.5 * float(agent_right + demo_right) > 0.9
    assert model.logger.name_to_value["train/discriminator_accuracy"] > 0.9
    # The reshaped reward is higher near the demos.
    bonus = model.demo_bonus(agent_x).numpy()
    assert model.demo_bonus(demo_x).mean() > 2 * bonus.mean()
    # The buffer holds r + lambda * (-log D(x)) of each step (128 steps: no time-limit bootstrap inside), ...
    buffer = model.rollout_buffer
    assert len(paid) == model.n_steps and np.ptp(bonus) > 0.1
    np.testing.assert_allclose(buffer.flat_view("rewards"), np.array(paid) + 0.5 * bonus, rtol=1e-5, atol=1e-5)
    # ... and the returns and advantages are those of the reshaped reward (recomputed after reshaping).
    returns, advantages = buffer.returns.copy(), buffer.advantages.copy()
    with th.no_grad():
        last_values = model.policy.predict_values(th.as_tensor(model._last_obs))
    buffer.compute_returns_and_advantage(last_values, model._last_episode_starts)
    np.testing.assert_allclose(returns, buffer.returns, rtol=1e-6)
    np.testing.assert_allclose(advantages, buffer.advantages, rtol=1e-6)


def test_bc_lowers_nll_and_clones_a_cartpole_controller():
    def controller(obs):
        return int(obs[2] + 0.5 * obs[3] > 0)

    demos = controller_demos("CartPole-v1", 3000, controller)
    expert_return = demos.episode_returns()[:-1].mean()  # whole episodes only
    env = make_vec_env("CartPole-v1", n_envs=1, seed=1)
    model = TRPO("MlpPolicy", env, seed=0)  # the function works on any SB3 on-policy model

    def demo_nll() -> float:
        with th.no_grad():
            distribution = model.policy.get_distribution(th.tensor(demos.obs))
            return -distribution.log_prob(th.tensor(demos.acts)).mean().item()

    nll_before = demo_nll()
    history = pretrain_policy(model, demos, epochs=10, seed=0)
    assert demo_nll() < 0.5 * nll_before and history[-1] < history[0]
    cloned, _ = evaluate_policy(model, env, n_eval_episodes=5, deterministic=True)
    assert expert_return > 300 and cloned >= 0.8 * expert_return


def test_pretrained_trpo_clones_once_and_save_load_keeps_state(pendulum_demos, tmp_path, monkeypatch):
    from sb3_softconstraint.baselines import pretrain

    calls = []

    def counted_pretrain_policy(*args, **kwargs):
        calls.append(len(calls))
        return pretrain_policy(*args, **kwargs)

    monkeypatch.setattr(pretrain, "pretrain_policy", counted_pretrain_policy)
    model = PretrainedTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, pretrain_epochs=5, seed=0, **TINY)
    model.learn(128)
    model.learn(128, reset_num_timesteps=False)
    assert calls == [0] and model.pretrained_ and len(model.pretrain_history_) == 5
    model.save(tmp_path / "pre")
    loaded = PretrainedTRPO.load(tmp_path / "pre", env=model.env, demos=pendulum_demos, pretrain_epochs=5)
    assert loaded.pretrained_ and loaded.pretrain_history_ == model.pretrain_history_
    loaded.learn(128, reset_num_timesteps=False)
    # No second cloning, neither in a second learn() nor after load(): one call, the first history kept.
    assert calls == [0] and loaded.pretrain_history_ == model.pretrain_history_ and loaded._n_updates == 3


@pytest.mark.parametrize("algo", [MMDImitation, MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO, POfD, PretrainedTRPO])
def test_save_load_keeps_every_piece_of_state(algo, pendulum_demos, tmp_path):
    model = algo("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    model.learn(128 * 3)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=model.env, demos=pendulum_demos)
    modules = ["policy"] + (["cost_critic"] if algo.uses_mmd else []) + (["discriminator"] if algo is POfD else [])
    for name in modules:
        for key, tensor in getattr(model, name).state_dict().items():
            assert th.equal(tensor, getattr(loaded, name).state_dict()[key]), (name, key)
    optimizers = ["cost_critic_optimizer"] * algo.uses_mmd + ["discriminator_optimizer"] * (algo is POfD)
    for name in optimizers:
        state, loaded_state = getattr(model, name).state_dict()["state"], getattr(loaded, name).state_dict()["state"]
        assert state and state.keys() == loaded_state.keys()
        for index in state:
            assert th.equal(state[index]["exp_avg"], loaded_state[index]["exp_avg"])
    assert loaded._n_updates == model._n_updates == 3 and loaded.kernel_bandwidth_ == model.kernel_bandwidth_
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded._n_updates == 4


@pytest.mark.parametrize("algo", [MMDImitation, MMDPenaltyTRPO, POfD, PretrainedTRPO])
def test_discrete_actions(algo, cartpole_demos):
    model = algo("MlpPolicy", "CartPole-v1", demos=cartpole_demos, seed=0, **TINY)
    before = actor_vector(model).clone()
    model.learn(256)
    assert model._n_updates == 2 and not th.equal(before, actor_vector(model))
    if algo.uses_mmd:  # the one-hot features themselves: tests/test_model_paths.py
        assert np.isfinite(model.logger.name_to_value["train/mmd2"]) and model.kernel_bandwidth_[0] > 0
