"""MMD penalty baselines: maximise eta - lambda MMD^2, with lambda fixed or annealed (paper Sec. 2, 4, 5.2)."""

from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_softconstraint.common.guided import (
    DemoFeatures,
    DemoGuidedTRPO,
    DemoSource,
    LinearisedProblem,
    StepProposal,
    release_threshold,
)
from sb3_softconstraint.common.parameter_docs import document_parameters

PENALTY_SCHEDULES = ("constant", "exponential", "linear")


@document_parameters
class MMDPenaltyTRPO(DemoGuidedTRPO):
    """
    RL from demonstrations with a penalty departure: maximise eta(pi) - lambda MMD^2(agent, demos).

    The paper's eq. (penalty) with MMD as the discrepancy (Table 1's "Penalty" row; "Penalty + Ann." with
    an annealed lambda, Sec. 4). Each update is TRPO's step along H^-1 (g - lambda b), with g the reward
    surrogate gradient (normalised advantages) and b the gradient of MMD^2 through the witness cost, and
    the line search asks for a better penalised surrogate. With lambda = 0 it is TRPO's update.

    lambda after k updates: ``constant``: lambda_0; ``exponential``: lambda_0 * penalty_decay**k;
    ``linear``: lambda_0 * max(0, 1 - k / penalty_anneal_updates).

    :param penalty_coef: lambda_0, the weight of MMD^2 (in units of normalised advantage per unit of MMD^2)
    :param penalty_schedule: ``"constant"``, ``"exponential"`` or ``"linear"`` (see above)
    :param penalty_decay: factor per update of the exponential schedule
    :param penalty_anneal_updates: updates until lambda reaches 0 in the linear schedule
    :param release_return: the sparse episode return at which the demonstrations stop binding (a departure from the
        paper): once the mean of the last ``stats_window_size`` training episodes reaches it, lambda halves every
        update on top of its schedule. A number, ``"demos"`` (the shipped demonstration's own sparse return) or
        None (default: never)
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        demo_features: DemoFeatures | None = None,
        penalty_coef: float = 1.0,
        penalty_schedule: str = "constant",
        penalty_decay: float = 0.99,
        penalty_anneal_updates: int = 500,
        release_return: float | str | None = None,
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
        bandwidth: float | Sequence[float] | str | None = "demos",
        mmd_estimator: str = "unbiased",
        mmd_max_demo_samples: int | None = 5000,
        mmd_max_batch_samples: int | None = None,
        cost_gamma: float = 0.99,
        cost_gae_lambda: float = 0.95,
        cost_truncation_bootstrap: bool = False,
        cost_critic_net_arch: Sequence[int] | None = (64, 64),
        cost_learning_rate: float | None = None,
        center_cost: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if penalty_schedule not in PENALTY_SCHEDULES:
            raise ValueError(f"penalty_schedule must be one of {PENALTY_SCHEDULES}, got {penalty_schedule!r}")
        if not penalty_coef >= 0 or not 0 < penalty_decay <= 1 or penalty_anneal_updates < 1:
            raise ValueError("need penalty_coef >= 0, 0 < penalty_decay <= 1 and penalty_anneal_updates >= 1")
        self.penalty_coef = penalty_coef
        self.penalty_schedule = penalty_schedule
        self.penalty_decay = penalty_decay
        self.penalty_anneal_updates = penalty_anneal_updates
        release_threshold(release_return, None)  # the value's type, checked before any demos are read
        self.release_return = release_return
        # the factor the release has applied to lambda so far (1 until the agent passes release_return)
        self.release_scale_ = 1.0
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
            bandwidth=bandwidth,
            mmd_estimator=mmd_estimator,
            mmd_max_demo_samples=mmd_max_demo_samples,
            mmd_max_batch_samples=mmd_max_batch_samples,
            cost_gamma=cost_gamma,
            cost_gae_lambda=cost_gae_lambda,
            cost_truncation_bootstrap=cost_truncation_bootstrap,
            cost_critic_net_arch=cost_critic_net_arch,
            cost_learning_rate=cost_learning_rate,
            center_cost=center_cost,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )
        if self.demos is not None:  # "demos" needs shipped demonstrations: say so now, not after the first update
            self._resolve_demos()

    def penalty_at(self, n_updates: int) -> float:
        """lambda after ``n_updates`` updates of the schedule (derived from the saved update count, so loading keeps
        it), times the factor the release has applied so far."""
        if self.penalty_schedule == "exponential":
            return self.release_scale_ * self.penalty_coef * self.penalty_decay**n_updates
        if self.penalty_schedule == "linear":
            return self.release_scale_ * self.penalty_coef * max(0.0, 1.0 - n_updates / self.penalty_anneal_updates)
        return self.release_scale_ * self.penalty_coef

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        lam = self.penalty_at(self._n_updates)
        proposal = self._trpo_proposal(
            problem, problem.g - lam * problem.b, lambda reward_gain, mmd2_change: reward_gain - lam * mmd2_change
        )
        proposal.info["penalty_coef"] = lam
        return proposal

    def _after_update(self) -> None:
        # Once the agent does better than the demonstrations on its own reward, they stop binding.
        if self._released():
            self.release_scale_ *= 0.5


@document_parameters
class AnnealedMMDPenaltyTRPO(MMDPenaltyTRPO):
    """
    :class:`MMDPenaltyTRPO` with lambda annealed towards zero (Table 1's "Penalty + Ann.", paper Sec. 4).

    The same parameters; only the schedule's default differs: ``"exponential"``, with ``penalty_decay=0.99`` per
    update.

    :param penalty_coef: lambda_0, the weight of MMD^2 at the first update
    :param penalty_schedule: ``"exponential"`` (default), ``"linear"`` or ``"constant"`` (see :class:`MMDPenaltyTRPO`)
    :param penalty_decay: factor per update of the exponential schedule
    :param penalty_anneal_updates: updates until lambda reaches 0 in the linear schedule
    :param release_return: the sparse episode return at which the demonstrations stop binding (a departure from the
        paper): once the mean of the last ``stats_window_size`` training episodes reaches it, lambda halves every
        update on top of its schedule. A number, ``"demos"`` (the shipped demonstration's own sparse return) or
        None (default: never)
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        demo_features: DemoFeatures | None = None,
        penalty_coef: float = 1.0,
        penalty_schedule: str = "exponential",
        penalty_decay: float = 0.99,
        penalty_anneal_updates: int = 500,
        release_return: float | str | None = None,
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
        bandwidth: float | Sequence[float] | str | None = "demos",
        mmd_estimator: str = "unbiased",
        mmd_max_demo_samples: int | None = 5000,
        mmd_max_batch_samples: int | None = None,
        cost_gamma: float = 0.99,
        cost_gae_lambda: float = 0.95,
        cost_truncation_bootstrap: bool = False,
        cost_critic_net_arch: Sequence[int] | None = (64, 64),
        cost_learning_rate: float | None = None,
        center_cost: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            demos=demos,
            demo_features=demo_features,
            penalty_coef=penalty_coef,
            penalty_schedule=penalty_schedule,
            penalty_decay=penalty_decay,
            penalty_anneal_updates=penalty_anneal_updates,
            release_return=release_return,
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
            bandwidth=bandwidth,
            mmd_estimator=mmd_estimator,
            mmd_max_demo_samples=mmd_max_demo_samples,
            mmd_max_batch_samples=mmd_max_batch_samples,
            cost_gamma=cost_gamma,
            cost_gae_lambda=cost_gae_lambda,
            cost_truncation_bootstrap=cost_truncation_bootstrap,
            cost_critic_net_arch=cost_critic_net_arch,
            cost_learning_rate=cost_learning_rate,
            center_cost=center_cost,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )
