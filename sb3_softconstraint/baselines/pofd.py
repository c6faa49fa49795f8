"""POfD: policy optimisation from demonstrations (Kang, Jie, Feng, ICML 2018), a baseline of paper Sec. 5.2."""

from collections.abc import Sequence
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.nn import functional as F

from sb3_softconstraint.common.guided import DemoFeatures, DemoGuidedTRPO, DemoSource, LinearisedProblem, StepProposal
from sb3_softconstraint.common.parameter_docs import document_parameters


@document_parameters
class POfD(DemoGuidedTRPO):
    """
    TRPO on a reward reshaped by a discriminator between the agent's and the demos' state-action pairs.

    After each rollout a discriminator D (an MLP on the standardised [observation, action] features of
    the MMD methods) is trained to tell agent pairs (label 1) from demo pairs (label 0) with a few Adam
    minibatch steps; the reward becomes r - lambda log D_agent(s, a), which is large where the
    discriminator takes the agent for the demonstrator, and GAE is recomputed on it before the usual
    TRPO update (Kang et al. 2018, eq. 9: occupancy-measure matching as a penalty). Discriminator weights
    and optimiser are saved with the model.

    It measures no MMD (``uses_mmd`` is False), so it takes none of the MMD and cost-critic settings.

    :param pofd_coef: lambda, the weight of the discriminator bonus in (possibly VecNormalize'd) reward units
    :param discriminator_net_arch: hidden layers of the discriminator (tanh)
    :param discriminator_learning_rate: its Adam learning rate
    :param discriminator_steps: minibatch steps per update
    :param discriminator_batch_size: agent pairs and demo pairs per minibatch (each)
    """

    uses_mmd: ClassVar[bool] = False

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        demo_features: DemoFeatures | None = None,
        pofd_coef: float = 0.1,
        discriminator_net_arch: Sequence[int] = (100, 100),
        discriminator_learning_rate: float = 3e-4,
        discriminator_steps: int = 10,
        discriminator_batch_size: int = 256,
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
        if not pofd_coef >= 0:
            raise ValueError(f"pofd_coef (lambda) must be >= 0, got {pofd_coef!r}")
        if not discriminator_learning_rate > 0:
            raise ValueError(f"discriminator_learning_rate must be > 0, got {discriminator_learning_rate!r}")
        if discriminator_steps < 1 or discriminator_batch_size < 2:
            raise ValueError(
                f"discriminator_steps must be >= 1 and discriminator_batch_size >= 2, got {discriminator_steps} and "
                f"{discriminator_batch_size}"
            )
        self.pofd_coef = pofd_coef
        self.discriminator_net_arch = discriminator_net_arch
        self.discriminator_learning_rate = discriminator_learning_rate
        self.discriminator_steps = discriminator_steps
        self.discriminator_batch_size = discriminator_batch_size
        super().__init__(
            policy,
            env,
            demos=demos,
            demo_features=demo_features,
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

    def _setup_model(self) -> None:
        super()._setup_model()
        # The width of the features it compares (a custom or "varying" feature map needs the demos here); saved, so
        # that load() rebuilds the same network before reading its weights.
        if getattr(self, "discriminator_input_dim_", None) is None:
            self.discriminator_input_dim_ = self._feature_width()
        layers = create_mlp(self.discriminator_input_dim_, 1, list(self.discriminator_net_arch), nn.Tanh)
        self.discriminator = nn.Sequential(*layers).to(self.device)
        self.discriminator_optimizer = th.optim.Adam(self.discriminator.parameters(), lr=self.discriminator_learning_rate)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, torch_vars = super()._get_torch_save_params()
        return [*state_dicts, "discriminator", "discriminator_optimizer"], torch_vars

    def _train_discriminator(self, agent_x: th.Tensor, demo_x: th.Tensor) -> float:
        """A few cross-entropy minibatch steps, agent = 1 and demos = 0; returns the final accuracy on the batch."""
        n = self.discriminator_batch_size
        for _ in range(self.discriminator_steps):
            rng, rng_device = self._torch_rng, self._torch_rng.device
            agent_batch = agent_x[th.randint(len(agent_x), (n,), generator=rng, device=rng_device).to(agent_x.device)]
            demo_batch = demo_x[th.randint(len(demo_x), (n,), generator=rng, device=rng_device).to(demo_x.device)]
            logits = self.discriminator(th.cat([agent_batch, demo_batch])).flatten()
            labels = th.cat([th.ones(n, device=logits.device), th.zeros(n, device=logits.device)])
            loss = F.binary_cross_entropy_with_logits(logits, labels)
            self.discriminator_optimizer.zero_grad()
            loss.backward()
            self.discriminator_optimizer.step()
        with th.no_grad():
            agent_right = (self.discriminator(agent_x) > 0).float().mean()
            demo_right = (self.discriminator(demo_x) <= 0).float().mean()
        return float(0.5 * (agent_right + demo_right))

    def demo_bonus(self, features: th.Tensor) -> th.Tensor:
        """-log D_agent(x) for standardised features x: large where D takes the pairs for the demonstrator's."""
        with th.no_grad():
            return F.softplus(-self.discriminator(features).flatten())

    def collect_rollouts(self, env: VecEnv, callback: Any, rollout_buffer: Any, n_rollout_steps: int) -> bool:
        if not super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps):
            return False
        agent_x, demo_x = self._standardised_features()
        accuracy = self._train_discriminator(agent_x, demo_x)
        bonus = self.demo_bonus(agent_x).cpu().numpy().reshape(rollout_buffer.rewards.shape)
        rollout_buffer.rewards += self.pofd_coef * bonus
        with th.no_grad():
            last_values = self.policy.predict_values(obs_as_tensor(self._last_obs, self.device))
        rollout_buffer.compute_returns_and_advantage(last_values, self._last_episode_starts)
        # The reshaped reward is never all zero: every batch carries a signal.
        self._rollout_has_reward = True
        self.logger.record("train/discriminator_accuracy", accuracy)
        self.logger.record("train/pofd_bonus_mean", float(bonus.mean()))
        return True

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        return self._trpo_proposal(problem, problem.g, lambda reward_gain, cost_change: reward_gain)
