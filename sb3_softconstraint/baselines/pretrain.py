"""Pre-train: behaviour cloning of the demonstrations, then RL on the sparse reward (paper Sec. 4 and 5.2)."""

from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.guided import DemoGuidedTRPO, DemoSource, LinearisedProblem, StepProposal, actor_parameters
from sb3_softconstraint.common.parameter_docs import document_parameters

SelfPretrainedTRPO = TypeVar("SelfPretrainedTRPO", bound="PretrainedTRPO")


def pretrain_policy(
    model: BaseAlgorithm,
    demos: DemoSource,
    epochs: int = 20,
    batch_size: int = 64,
    learning_rate: float = 1e-3,
    update_normalizer: bool = True,
    seed: int | np.random.Generator | None = None,
) -> list[float]:
    """
    Behaviour cloning into an SB3 policy: minimise the negative log-likelihood of the demo actions.

    Works on any SB3 model whose policy has ``get_distribution`` (PPO, A2C, TRPO, SoftConstraintTRPO, ...).
    Only the actor is trained (Adam on the parameters without "value" in their name); the critic is
    left alone because the demos carry the dense reward, while the agent will learn from the sparse one:
    value targets from the demos would be targets of the wrong reward.

    If the model's env is a VecNormalize, its observation statistics first absorb the demo observations
    (they are then refined by the RL phase), so the cloned policy sees the inputs it was trained on.

    :param model: the SB3 model whose policy is cloned into
    :param demos: the demonstrations (anything :meth:`Demonstrations.load` accepts)
    :param epochs: passes over the demos
    :param batch_size: minibatch size
    :param learning_rate: Adam learning rate
    :param update_normalizer: whether to update the VecNormalize observation statistics with the demos
    :param seed: seed or numpy generator of the minibatch order (None: numpy's global generator;
        :class:`PretrainedTRPO` passes its own generator, seeded from the model's seed)
    :return: the mean NLL of each epoch
    """
    demos = Demonstrations.load(demos, model.observation_space, model.action_space)
    obs = np.asarray(demos.obs)
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is not None and vec_normalize.norm_obs:
        if update_normalizer:
            vec_normalize.obs_rms.update(obs)
        obs = vec_normalize.normalize_obs(obs)
    actions = np.asarray(demos.acts)
    if isinstance(model.action_space, spaces.Box):
        actions = np.clip(actions, model.action_space.low, model.action_space.high)
    obs_t = th.tensor(obs, device=model.device)
    actions_t = th.tensor(actions, device=model.device)
    actor_params = actor_parameters(model.policy)
    optimizer = th.optim.Adam(actor_params, lr=learning_rate)
    rng = np.random.default_rng(seed) if seed is not None else np.random
    model.policy.set_training_mode(True)
    history = []
    for _ in range(epochs):
        losses = []
        for batch in np.array_split(rng.permutation(len(obs_t)), max(1, len(obs_t) // batch_size)):
            index = th.as_tensor(batch, device=model.device)
            distribution = model.policy.get_distribution(obs_t[index])
            loss = -distribution.log_prob(actions_t[index]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        history.append(float(np.mean(losses)))
    model.policy.set_training_mode(False)
    return history


@document_parameters
class PretrainedTRPO(DemoGuidedTRPO):
    """
    TRPO on the sparse reward, started from a policy behaviour-cloned from the demos (Table 1's "Pre-train").

    The first ``learn()`` runs :func:`pretrain_policy` (its NLL per epoch is kept in ``pretrain_history_``);
    later ones, and ``load()`` then ``learn()``, do not. The RL phase is TRPO with
    the same network, critic and line search as the other demo-guided classes; like them it takes no step
    on a batch without any reward.

    It measures no MMD (``uses_mmd`` is False), so it takes none of the MMD and cost-critic settings.

    :param pretrain_epochs: behaviour-cloning epochs
    :param pretrain_batch_size: behaviour-cloning minibatch size
    :param pretrain_learning_rate: behaviour-cloning Adam learning rate
    """

    uses_mmd: ClassVar[bool] = False
    #: behaviour cloning reads the demos through the policy itself: no (s, a) features, so images are fine
    uses_features: ClassVar[bool] = False

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        pretrain_epochs: int = 20,
        pretrain_batch_size: int = 64,
        pretrain_learning_rate: float = 1e-3,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 2048,
        batch_size: int = 128,
        gamma: float = 0.99,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        gae_lambda: float = 0.95,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        normalize_advantage: bool = True,
        target_kl: float = 0.01,
        sub_sampling_factor: int = 1,
        fvp_sub_sampling: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if pretrain_epochs < 0 or pretrain_batch_size < 1 or not pretrain_learning_rate > 0:
            raise ValueError(
                "need pretrain_epochs >= 0, pretrain_batch_size >= 1 and pretrain_learning_rate > 0, got "
                f"{pretrain_epochs}, {pretrain_batch_size} and {pretrain_learning_rate}"
            )
        self.pretrain_epochs = pretrain_epochs
        self.pretrain_batch_size = pretrain_batch_size
        self.pretrain_learning_rate = pretrain_learning_rate
        self.pretrained_ = False
        self.pretrain_history_: list[float] = []
        super().__init__(
            policy,
            env,
            demos=demos,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            gamma=gamma,
            cg_max_steps=cg_max_steps,
            cg_damping=cg_damping,
            line_search_shrinking_factor=line_search_shrinking_factor,
            line_search_max_iter=line_search_max_iter,
            n_critic_updates=n_critic_updates,
            gae_lambda=gae_lambda,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            normalize_advantage=normalize_advantage,
            target_kl=target_kl,
            sub_sampling_factor=sub_sampling_factor,
            fvp_sub_sampling=fvp_sub_sampling,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def learn(
        self: SelfPretrainedTRPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PretrainedTRPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPretrainedTRPO:
        if not self.pretrained_:
            self.pretrain_history_ = pretrain_policy(
                self,
                self._resolve_demos(),
                self.pretrain_epochs,
                self.pretrain_batch_size,
                self.pretrain_learning_rate,
                seed=self._numpy_rng,
            )
            self.pretrained_ = True
            if self.verbose >= 1:
                print(f"behaviour cloning: NLL {self.pretrain_history_[0]:.3f} -> {self.pretrain_history_[-1]:.3f}")
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        return self._trpo_proposal(problem, problem.g, lambda reward_gain, cost_change: reward_gain)
