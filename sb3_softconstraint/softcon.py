"""SoftConstraintTRPO: reinforcement learning from imperfect demonstrations under soft expert guidance."""

import warnings
from collections.abc import Sequence
from functools import partial
from typing import Any, TypeVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_softconstraint.common.guided import (
    DemoFeatures,
    DemoGuidedTRPO,
    DemoSource,
    LinearisedProblem,
    StepProposal,
    fixed_demo_subset,
    release_threshold,
)
from sb3_softconstraint.common.mmd import mean_kernel
from sb3_softconstraint.common.parameter_docs import document_parameters
from sb3_softconstraint.common.trust_region import line_search_accepts, trust_region_step

SelfSoftConstraintTRPO = TypeVar("SelfSoftConstraintTRPO", bound="SoftConstraintTRPO")

TOLERANCE_SCALES = ("initial", "absolute", "demos")
#: what a batch without any reward does: the recovery step, no step, or the linearised problem's step with g = 0
NO_REWARD_STEPS = ("recovery", "none", "constrained")
#: what ``tolerance_growth`` is counted per: an update (paper eq. 4) or an environment step
GROWTH_UNITS = ("update", "step")
AGENT_ACTIONS = ("sampled", "mean")
#: d_k never exceeds this many times the number of kernels (MMD^2 <= 2 per kernel: such a d_k binds nothing)
TOLERANCE_CAP = 4.0


@document_parameters
class SoftConstraintTRPO(DemoGuidedTRPO):
    """
    TRPO with the demonstrations as a soft constraint (Algorithm 1 of the paper).

    Paper: Jing, Ma, Huang, Sun, Yang, Fang, Liu, "Reinforcement Learning from Imperfect Demonstrations
    under Soft Expert Guidance", AAAI 2020. Each update maximises the linearised return subject to the
    KL trust region and the linearised constraint MMD^2(agent, demos) <= d_k (Sec. 3.2, eq.
    approx_objective), solved in closed form on its dual (eq. dual, solution); when no point of the trust
    region satisfies the constraint it takes the recovery step, natural-gradient descent on MMD^2 (Sec.
    3.3, eq. recovery). A backtracking line search accepts the first point with KL <= delta and a predicted
    MMD^2 change <= max(-c, 0), and asks for a better reward surrogate only while the constraint holds
    (c <= 0), as CPO does; the tolerance is annealed, d_{k+1} = d_k (1 + epsilon) (eq. 4).

    A batch that carries no reward at all (common on sparse tasks) says nothing about the return; its
    reward gradient is set to zero and, by default, the step is the recovery step (case ``"no_reward"``): with
    nothing to gain, the demonstrations decide where the agent explores (see ``no_reward_step``).

    The per-step cost is 2 f(s, a), f the MMD witness function of the batch against the demos, whose
    policy gradient is the gradient of MMD^2; it has its own critic (refit on each batch before its
    advantages are computed) and GAE. Features are [observation through the live VecNormalize
    statistics, clipped or one-hot action], standardised by the demos' statistics.

    :param tolerance: d_0, the first tolerance on MMD^2, read as ``tolerance_scale`` says; a relative d_0 is floored at
        the estimator's noise level K (1/n + 1/m) with a warning. Default 0.04 (:doc:`/modules/softcon`, *The defaults*)
    :param tolerance_growth: epsilon of the annealing d_{k+1} = d_k (1 + epsilon), per ``tolerance_growth_unit``
    :param tolerance_scale: what ``tolerance`` multiplies: ``"demos"`` (default) the MMD^2 that a batch like the demos
        but out of the kernel's reach would score, 2 mean_{i != j} k(y_i, y_j) over the demo features, the same for
        every seed; ``"initial"`` the first batch's MMD^2; ``"absolute"`` 1, the paper's raw d_0 (eq. final_objective)
    :param no_reward_step: the step of a batch without any reward (case ``"no_reward"``, g = 0): ``"recovery"``
        (default) the recovery step, ``"none"`` keep theta_k, ``"constrained"`` the linearised problem with g = 0
        through the same closed form (:doc:`/modules/softcon`, *The defaults*)
    :param tolerance_growth_unit: ``"update"`` (default, the paper's eq. 4) or ``"step"``: epsilon per environment
        step, d_{k+1} = d_k (1 + epsilon)^(steps of the update), so that the budget, not the batch size, sets how far
        d_k grows (a departure from the paper)
    :param release_return: the sparse episode return at which the demonstrations stop binding (a departure from the
        paper): once the mean of the last ``stats_window_size`` training episodes reaches it, d_k doubles every
        update. A number, ``"demos"`` (the shipped demonstration's sparse return, its manifest) or None (default)
    :param checked_constraint: judge each line-search point by the batch's MMD^2 reweighted by the point's
        likelihood ratios (:class:`~sb3_softconstraint.common.mmd.ReweightedMMD2`), not by the linearised b.x (a
        departure from the paper); logged as ``train/reweighted_mmd2_change``. Default False
    :param agent_actions: the actions in the agent's pairs: ``"sampled"`` (default, the executed Gaussian samples) or
        ``"mean"`` (the policy's mean action, noise-free like the demos'; b then adds the gradient through the mean,
        a departure from the paper)
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        demo_features: DemoFeatures | None = None,
        tolerance: float = 0.04,
        tolerance_growth: float = 1e-3,
        tolerance_scale: str = "demos",
        no_reward_step: str = "recovery",
        tolerance_growth_unit: str = "update",
        release_return: float | str | None = None,
        checked_constraint: bool = False,
        agent_actions: str = "sampled",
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
        if tolerance_scale not in TOLERANCE_SCALES:
            raise ValueError(f"tolerance_scale must be one of {TOLERANCE_SCALES}, got {tolerance_scale!r}")
        if no_reward_step not in NO_REWARD_STEPS:
            raise ValueError(f"no_reward_step must be one of {NO_REWARD_STEPS}, got {no_reward_step!r}")
        if not tolerance >= 0:
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        if not tolerance_growth >= 0:
            raise ValueError(f"tolerance_growth (epsilon) must be >= 0, got {tolerance_growth}")
        if tolerance_growth_unit not in GROWTH_UNITS:
            raise ValueError(f"tolerance_growth_unit must be one of {GROWTH_UNITS}, got {tolerance_growth_unit!r}")
        release_threshold(release_return, None)  # the value's type, checked before any demos are read
        self.tolerance_growth_unit = tolerance_growth_unit
        self.release_return = release_return
        self.checked_constraint = checked_constraint
        if agent_actions not in AGENT_ACTIONS:
            raise ValueError(f"agent_actions must be one of {AGENT_ACTIONS}, got {agent_actions!r}")
        self.agent_actions = agent_actions
        # Set before the base constructor, which builds the model and checks the demos.
        self.tolerance = tolerance
        self.tolerance_growth = tolerance_growth
        self.tolerance_scale = tolerance_scale
        self.no_reward_step = no_reward_step
        # d_k, set at the first update and annealed after each one; not a constructor argument, so that
        # loading with the constructor's hyperparameters (rl-zoo3 ``-i``) continues from it.
        self.current_tolerance_: float | None = None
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
        if agent_actions == "mean" and not isinstance(self.action_space, spaces.Box):
            raise ValueError("agent_actions='mean' needs Box actions: the mode of a Discrete policy has no gradient")

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        if self.current_tolerance_ is None:
            self.current_tolerance_ = self.tolerance * self._tolerance_unit(mmd2_now)
        delta = self.target_kl
        violation = mmd2_now - self.current_tolerance_  # c > 0: the constraint is violated now
        info = {"tolerance": self.current_tolerance_, "constraint_violation": violation}

        if not problem.has_reward:
            proposal = self._no_reward_proposal(problem, violation)
            proposal.info.update(info)
            return self._checked(proposal)

        # v = H^-1 g and w = H^-1 b, sharing each Fisher product.
        problem.solve_v_and_w()
        # Round-off of q and s is judged against their Cauchy-Schwarz bounds |g||v|, |b||w|: scale-free.
        step = trust_region_step(problem.q, problem.r, problem.s, violation, delta, q_ref=problem.q_ref, s_ref=problem.s_ref)
        info.update(lagrange_lambda=step.lam, lagrange_nu=step.nu, q=problem.q, r=problem.r, s=problem.s)
        if step.case == "recovery":
            # No point of the trust region satisfies the linearised constraint (paper eq. recovery).
            proposal = self._recovery_proposal(problem)
            proposal.info.update(info)
            return self._checked(proposal)

        # The dual's solution x = (v - nu w) / lambda (paper eq. solution), or TRPO's step where the
        # constraint does not bind. CPO's line-search rule (docs/modules/softcon.md, step 5; line_search_accepts): KL <= delta,
        # predicted MMD^2 change <= max(-c, 0), and a reward gain only while the constraint holds (c <= 0);
        # while it is violated the linearised optimum may lower the reward surrogate.
        accept = partial(line_search_accepts, step.case, c=violation, delta=delta)
        direction = step.alpha * problem.v + step.beta * problem.w
        return self._checked(StepProposal(direction, accept, step.case, info))

    def _checked(self, proposal: StepProposal) -> StepProposal:
        """With ``checked_constraint``, the proposal's line search reads the reweighted MMD^2 instead of b.x."""
        if self.checked_constraint and proposal.direction is not None:
            proposal.check = self._reweighted_mmd2_change()
        return proposal

    def _no_reward_proposal(self, problem: LinearisedProblem, violation: float) -> StepProposal:
        """The step of a batch without any reward (g = 0), by ``no_reward_step``; its case is ``"no_reward"``."""
        if self.no_reward_step == "recovery":
            # Nothing to gain on the return: the demonstrations decide where the agent explores.
            return self._recovery_proposal(problem, case="no_reward")
        if self.no_reward_step == "none":
            return StepProposal(None, _no_point, "no_reward")
        # "constrained": the linearised problem with g = 0 (q = r = 0), solved by the same closed form. With c <= 0
        # x = 0 satisfies it; with 0 < c <= sqrt(2 delta s) the minimal-KL point of b.x = -c, x = -(c / s) w; with
        # c > sqrt(2 delta s) no point of the trust region satisfies it: the recovery step. b ~ 0: x = 0.
        delta = self.target_kl
        step = trust_region_step(0.0, 0.0, problem.s, violation, delta, s_ref=problem.s_ref)
        info = {"lagrange_lambda": step.lam, "lagrange_nu": step.nu, "s": problem.s}
        if step.case == "recovery":
            proposal = self._recovery_proposal(problem, case="no_reward")
        elif step.beta == 0.0:
            # No step needed (or none can change the constraint): keep theta_k rather than search along x = 0.
            proposal = StepProposal(None, _no_point, "no_reward")
        else:
            accept = partial(line_search_accepts, step.case, c=violation, delta=delta)
            proposal = StepProposal(step.beta * problem.w, accept, "no_reward")
        proposal.info.update(info)
        return proposal

    def _mmd2_noise_floor(self) -> float:
        """K (1/n + 1/m): K Gaussian kernels, n batch and m demo pairs entering MMD^2 (after the caps).

        Each kernel has k(x, x) = 1, so this bounds the bias of the biased (V-statistic) estimator when the batch
        and the demos come from the same distribution, and the unbiased estimator's fluctuation there is of the
        same order or smaller: an MMD^2 below it cannot be told from a perfect match. Relative to the kernel scale
        (MMD^2 lies in [0, 2K]), so it means the same on every task.
        """
        n_batch = self.rollout_buffer.buffer_size * self.rollout_buffer.n_envs
        n_demo = len(self._resolve_demos())
        if self.mmd_max_batch_samples is not None:
            n_batch = min(n_batch, self.mmd_max_batch_samples)
        if self.mmd_max_demo_samples is not None:
            n_demo = min(n_demo, self.mmd_max_demo_samples)
        n_kernels = len(self.kernel_bandwidth_) if self.kernel_bandwidth_ else 1
        return n_kernels * (1.0 / n_batch + 1.0 / n_demo)

    def _demo_disjoint_mmd2(self) -> float:
        """MMD^2 of the demos against a copy of them moved out of the kernel's reach: 2 mean_{i != j} k(y_i, y_j)
        over a fixed subset of the standardised demo features (with the biased estimator the diagonal counts too).

        It depends on the demos and the kernel only; with ``bandwidth="demos"`` or a given sigma it is the same for
        every seed.
        """
        demo_x = self._demo_features(self._resolve_demos())
        mean, std = self._standardiser(demo_x)
        demo_x = fixed_demo_subset((demo_x - mean) / std)
        self_similarity = mean_kernel(demo_x, self.kernel_bandwidth_)
        if self.mmd_estimator == "biased":
            m, n_kernels = len(demo_x), len(self.kernel_bandwidth_)
            self_similarity = (n_kernels + (m - 1) * self_similarity) / m
        return 2.0 * self_similarity

    def _tolerance_unit(self, first_mmd2: float) -> float:
        """What ``tolerance`` multiplies into d_0: 1 (``"absolute"``), the first batch's MMD^2 (``"initial"``) or the
        MMD^2 of the demos against a disjoint copy of them (``"demos"``, :meth:`_demo_disjoint_mmd2`).

        Either is floored at the estimator's noise level (:meth:`_mmd2_noise_floor`), with a warning: a
        behaviour-cloned or warm-started policy can start at an unbiased MMD^2 <= 0, and d_0 <= 0 would stay
        <= 0 for ever (d_k = d_0 (1 + epsilon)^k), a constraint no batch can meet.
        """
        if self.tolerance_scale == "absolute":
            return 1.0
        floor = self._mmd2_noise_floor()
        if self.tolerance_scale == "demos":
            # Floored alike: only a sigma far below the demos' spacing brings it near 0.
            reference = self._demo_disjoint_mmd2()
            if not reference >= floor:
                warnings.warn(
                    f"{type(self).__name__}: the demos' reference MMD^2 ({reference:.3g}) is below the estimator's "
                    f"noise level K (1/n + 1/m) = {floor:.3g} (a bandwidth far below the demos' spacing?); "
                    f"tolerance_scale='demos' reads tolerance={self.tolerance} against that noise level.",
                    stacklevel=2,
                )
                return floor
            return reference
        if not first_mmd2 >= floor:
            warnings.warn(
                f"{type(self).__name__}: the first batch's MMD^2 ({first_mmd2:.3g}) is below the estimator's noise "
                f"level K (1/n + 1/m) = {floor:.3g} (a policy already close to the demos?); tolerance_scale='initial' "
                f"reads tolerance={self.tolerance} against that noise level, d_0 = {self.tolerance * floor:.3g}. Use "
                "tolerance_scale='absolute' to set d_0 directly.",
                stacklevel=2,
            )
            return floor
        return first_mmd2

    def _after_update(self) -> None:
        # Soft constraint: the tolerance grows every update (paper eq. 4), or by epsilon per environment step.
        assert self.current_tolerance_ is not None
        steps = self.n_steps * self.env.num_envs if self.tolerance_growth_unit == "step" else 1
        try:
            self.current_tolerance_ *= (1.0 + self.tolerance_growth) ** steps
        except OverflowError:
            self.current_tolerance_ = float("inf")
        # Once the agent does better than the demonstrations on its own reward, they stop binding.
        if self._released():
            self.current_tolerance_ *= 2.0
        # MMD^2 <= 2 K for K Gaussian kernels: beyond that d_k binds nothing, and a finite d_k keeps c finite.
        self.current_tolerance_ = min(self.current_tolerance_, TOLERANCE_CAP * len(self.kernel_bandwidth_))

    def learn(
        self: SelfSoftConstraintTRPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "SoftConstraintTRPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfSoftConstraintTRPO:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )


def _no_point(reward_gain: float, cost_change: float, kl: float) -> bool:
    """The acceptance rule of a proposal without a step (never consulted: the line search is not run)."""
    return False
