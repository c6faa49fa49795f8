"""The lean rollout and the fused critic fit (issue 26, items 2 and 4) against the code they replace.

The rollout: on the same seed, the buffer and every callback hook equal those of SB3's own
``OnPolicyAlgorithm.collect_rollouts`` run on a twin model. The critic fit: one whole update equals, to 1e-4
relative, the one with the critic loop as it was (kept below as the reference), for every algorithm.
"""

import numpy as np
import pytest
import torch as th
from helpers import GUIDED_CLASSES, TINY, collect_one_batch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.preprocessing import preprocess_obs
from torch.nn import functional as F

from sb3_softconstraint import (
    SoftConstraintTRPO,
)
from sb3_softconstraint.common.rollouts import has_lean_forward

BUFFER_ARRAYS = ("observations", "actions", "rewards", "episode_starts", "values", "log_probs", "returns", "advantages")


class HookRecorder(BaseCallback):
    """Every hook call with what a callback reads at it (n_steps, rewards, dones, actions, values)."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple] = []

    def _on_rollout_start(self) -> None:
        self.calls.append(("on_rollout_start",))

    def update_locals(self, locals_) -> None:
        super().update_locals(locals_)
        values = locals_["values"]
        self.calls.append(
            (
                "update_locals",
                locals_["n_steps"],
                np.array(locals_["rewards"], copy=True),
                np.array(locals_["dones"], copy=True),
                np.array(locals_["actions"], copy=True),
                values.cpu().numpy().copy(),
            )
        )

    def _on_step(self) -> bool:
        self.calls.append(("on_step", self.n_calls, self.num_timesteps))
        return True

    def _on_rollout_end(self) -> None:
        self.calls.append(("on_rollout_end",))


def rollouts(model, collect, n_rollouts: int = 2) -> tuple[HookRecorder, list[dict[str, np.ndarray]]]:
    """The hooks and the buffer of ``n_rollouts`` rollouts, each followed by the costs of its batch."""
    recorder = HookRecorder()
    _, callback = model._setup_learn(model.n_steps * model.n_envs * n_rollouts, callback=recorder)
    callback.on_training_start(locals(), globals())
    buffers = []
    for _ in range(n_rollouts):
        assert collect(model, model.env, callback, model.rollout_buffer, model.n_steps)
        model._compute_guidance()
        buffers.append({name: getattr(model.rollout_buffer, name).copy() for name in (*BUFFER_ARRAYS, "costs")})
    return recorder, buffers


def assert_same_calls(ours: list[tuple], theirs: list[tuple]) -> None:
    assert [call[0] for call in ours] == [call[0] for call in theirs]
    for mine, reference in zip(ours, theirs, strict=True):
        for a, b in zip(mine[1:], reference[1:], strict=True):
            np.testing.assert_array_equal(a, b)


ROLLOUT_CASES = {
    # the lean Gaussian forward, truncated episodes (Pendulum's time limit at 200 steps), the cost bootstrap on
    "gaussian": dict(env_id="Pendulum-v1", n_envs=2, kwargs=dict(cost_truncation_bootstrap=True)),
    # the fallback to policy(obs): discrete actions, terminations
    "discrete": dict(env_id="CartPole-v1", n_envs=2, kwargs={}),
    # the fallback with gSDE, a new noise matrix every 4 steps
    "sde": dict(env_id="Pendulum-v1", n_envs=1, kwargs=dict(use_sde=True, sde_sample_freq=4)),
}


@pytest.mark.parametrize("case", sorted(ROLLOUT_CASES))
def test_rollout_equals_sb3s(case, pendulum_demos, cartpole_demos):
    spec = ROLLOUT_CASES[case]
    demos = cartpole_demos if spec["env_id"] == "CartPole-v1" else pendulum_demos
    results = []
    for collect in (SoftConstraintTRPO.collect_rollouts, OnPolicyAlgorithm.collect_rollouts):
        env = make_vec_env(spec["env_id"], n_envs=spec["n_envs"], seed=7)
        model = SoftConstraintTRPO("MlpPolicy", env, demos=demos, seed=3, **{**TINY, "n_steps": 160}, **spec["kwargs"])
        results.append((model, *rollouts(model, collect)))
    (ours, our_hooks, our_buffers), (theirs, their_hooks, their_buffers) = results
    assert has_lean_forward(ours.policy) == (case == "gaussian")
    for mine, reference in zip(our_buffers, their_buffers, strict=True):
        for name, array in reference.items():
            np.testing.assert_array_equal(mine[name], array, err_msg=name)
    assert_same_calls(our_hooks.calls, their_hooks.calls)
    assert ours.num_timesteps == theirs.num_timesteps
    np.testing.assert_array_equal(ours._last_obs, theirs._last_obs)
    np.testing.assert_array_equal(ours._last_episode_starts, theirs._last_episode_starts)
    episodes = [[(info["r"], info["l"]) for info in model.ep_info_buffer] for model in (ours, theirs)]
    assert episodes[0] == episodes[1]  # returns and lengths (not wall times)
    if case == "gaussian":
        # the last rollout crosses a time limit in both envs, and the cost bootstrap keeps it
        assert sorted(ours.rollout_buffer.truncated_steps) == [(199 - 160, 0), (199 - 160, 1)]


def test_rollout_stops_when_a_callback_says_so(pendulum_demos):
    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.n_calls < 5

    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    _, callback = model._setup_learn(TINY["n_steps"], callback=StopAt())
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps) is False
    assert model.num_timesteps == 5 and model.rollout_buffer.pos == 4


class BackpropagatesThroughLocals(BaseCallback):
    """Uses the rollout's tensors in autograd (a small layer on the observations, a weight on the values and
    log-probabilities, backward at every step and at the rollout's end) and notes what kind of tensors they were."""

    TENSORS = ("obs_tensor", "values", "log_probs", "terminal_value")

    def __init__(self, n_values: int):
        super().__init__()
        self.layer = th.nn.Linear(n_values, 1)
        self.weight = th.ones(1, requires_grad=True)
        self.kinds: list[tuple] = []
        self.backwards = 0

    def backpropagate(self) -> None:
        used = {name: self.locals[name] for name in self.TENSORS if isinstance(self.locals.get(name), th.Tensor)}
        self.kinds.append(tuple((name, t.is_inference(), t.requires_grad, t.dtype, t.shape) for name, t in used.items()))
        loss = self.weight * used["values"].float().sum()
        if "obs_tensor" in used:
            loss = loss + self.layer(used["obs_tensor"].float().reshape(len(used["obs_tensor"]), -1)).sum()
            loss = loss + self.weight * used["log_probs"].sum()
        if "terminal_value" in used:
            loss = loss + self.weight * used["terminal_value"].sum()
        loss.sum().backward()
        self.backwards += 1

    def _on_step(self) -> bool:
        self.backpropagate()
        return True

    def _on_rollout_end(self) -> None:
        self.backpropagate()


@pytest.mark.parametrize("case", sorted(ROLLOUT_CASES))
def test_callbacks_can_backpropagate_through_the_rollouts_tensors(case, pendulum_demos, cartpole_demos):
    """A callback gets the tensors SB3's loop gives it: made without grad, not inference tensors, so that it can use
    them in autograd; the same kinds as SB3's, step for step."""
    spec = ROLLOUT_CASES[case]
    demos = cartpole_demos if spec["env_id"] == "CartPole-v1" else pendulum_demos
    kinds = []
    for collect in (SoftConstraintTRPO.collect_rollouts, OnPolicyAlgorithm.collect_rollouts):
        env = make_vec_env(spec["env_id"], n_envs=spec["n_envs"], seed=7)
        model = SoftConstraintTRPO("MlpPolicy", env, demos=demos, seed=3, **{**TINY, "n_steps": 210}, **spec["kwargs"])
        recorder = BackpropagatesThroughLocals(int(np.prod(model.observation_space.shape)))
        _, callback = model._setup_learn(model.n_steps * model.n_envs, callback=recorder)
        callback.on_training_start({}, {})  # a dict of its own: update_locals adds to it
        assert collect(model, model.env, callback, model.rollout_buffer, model.n_steps)
        assert recorder.backwards == model.n_steps + 1 and recorder.layer.weight.grad is not None
        kinds.append(recorder.kinds)
    assert kinds[0] == kinds[1]
    if spec["env_id"] == "Pendulum-v1":  # a time limit at step 200: the terminal value is among the locals
        assert any("terminal_value" in [kind[0] for kind in step] for step in kinds[0])


# ---------------------------------------------------------------- the critic fit
def reference_fit_critics(self) -> None:
    """The critic loop as it was before issue 26: per minibatch, value step then cost step, one at a time."""
    buffer = self.rollout_buffer
    obs_np = buffer.flat_view("observations")
    if self.uses_mmd:
        buffer.compute_cost_returns(
            self._cost_values(obs_np),
            self._cost_values(self._last_obs),
            self._last_episode_starts,
            self._truncation_cost_values(),
        )
    obs = th.as_tensor(obs_np, device=self.device)
    returns = th.as_tensor(buffer.flat_view("returns"), device=self.device)
    cost_returns = th.as_tensor(buffer.flat_view("cost_returns"), device=self.device)
    actor_params = [param for name, param in self.policy.named_parameters() if "value" not in name]
    for _ in range(self.n_critic_updates):
        permutation = th.randperm(len(obs), generator=self._torch_rng, device=self._torch_rng.device).to(self.device)
        for start in range(0, len(obs), self.batch_size):
            idx = permutation[start : start + self.batch_size]
            value_loss = F.mse_loss(self.policy.predict_values(obs[idx]).flatten(), returns[idx])
            self.policy.optimizer.zero_grad()
            value_loss.backward()
            for param in actor_params:
                param.grad = None
            self.policy.optimizer.step()
            if self.uses_mmd:
                obs_batch = preprocess_obs(obs[idx], self.observation_space, normalize_images=False)
                cost_pred = self.cost_critic(obs_batch.reshape(len(idx), -1).float()).flatten()
                cost_loss = F.mse_loss(cost_pred, cost_returns[idx])
                self.cost_critic_optimizer.zero_grad()
                cost_loss.backward()
                self.cost_critic_optimizer.step()
    if self.uses_mmd:
        buffer.compute_cost_advantages(
            self._cost_values(obs_np),
            self._cost_values(self._last_obs),
            self._last_episode_starts,
            self._truncation_cost_values(),
        )


def all_parameters(model) -> dict[str, th.Tensor]:
    modules = {"policy": model.policy, **({"cost_critic": model.cost_critic} if model.uses_mmd else {})}
    return {f"{key}.{name}": p.detach().clone() for key, module in modules.items() for name, p in module.named_parameters()}


@pytest.mark.parametrize("algo", GUIDED_CLASSES, ids=lambda algo: algo.__name__)
def test_update_equals_the_reference_critic_loop(algo, pendulum_demos, monkeypatch):
    settings = {**TINY, "n_steps": 256, "n_critic_updates": 3, "batch_size": 48}  # a last, shorter minibatch
    models = []
    for fit in ("ours", "reference"):
        model = algo("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=2, **settings)
        if fit == "reference":
            monkeypatch.setattr(model, "_fit_critics", reference_fit_critics.__get__(model))
        collect_one_batch(model)
        models.append(model)
    before = all_parameters(models[0])
    for model in models:
        th.manual_seed(9)
        model.train()
    ours, reference = (all_parameters(model) for model in models)
    for name, expected in reference.items():
        scale = float(expected.abs().max())
        assert float((ours[name] - expected).abs().max()) <= 1e-4 * scale, name
    # the update moved the critics (and, where the line search accepts, the actor): the comparison is not vacuous
    assert not th.equal(ours["policy.value_net.weight"], before["policy.value_net.weight"])
    if models[0].uses_mmd:
        assert not th.equal(ours["cost_critic.0.weight"], before["cost_critic.0.weight"])
        np.testing.assert_allclose(
            models[0].rollout_buffer.cost_advantages, models[1].rollout_buffer.cost_advantages, rtol=1e-4, atol=1e-6
        )
