"""SoftConstraintTRPO: reinforcement learning from imperfect demonstrations under soft expert guidance."""

from collections.abc import Sequence
from functools import partial
from typing import Any, ClassVar, TypeVar

import torch as th
from sb3_contrib.trpo.policies import CnnPolicy, MlpPolicy, MultiInputPolicy
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule

from sb3_softconstraint.common.guided import DemoGuidedTRPO, DemoSource, LinearisedProblem, StepProposal
from sb3_softconstraint.common.trust_region import line_search_accepts, trust_region_step

SelfSoftConstraintTRPO = TypeVar("SelfSoftConstraintTRPO", bound="SoftConstraintTRPO")

TOLERANCE_SCALES = ("initial", "absolute")


class SoftConstraintTRPO(DemoGuidedTRPO):
    """
    TRPO with the demonstrations as a soft constraint (Algorithm 1 of the paper).

    Paper: Jing, Ma, Huang, Sun, Yang, Fang, Liu, "Reinforcement Learning from Imperfect Demonstrations
    under Soft Expert Guidance", AAAI 2020. Each update maximises the linearised return subject to the
    KL trust region and the linearised constraint MMD^2(agent, demos) <= d_k (Sec. 3.2, eq.
    approx_objective), solved in closed form on its dual (eq. dual, solution); when no point of the trust
    region satisfies the constraint it takes the recovery step, natural-gradient descent on MMD^2 (Sec.
    3.3, eq. recovery). A backtracking line search checks the KL, the reward surrogate and the predicted
    MMD^2 change, and the tolerance is annealed, d_{k+1} = d_k (1 + epsilon) (eq. 4).

    A batch that carries no reward at all (common on sparse tasks) says nothing about the return; its
    reward gradient is set to zero and the step is the recovery step (case ``"no_reward"``): with nothing
    to gain, the demonstrations decide where the agent explores.

    The per-step cost is 2 f(s, a), f the MMD witness function of the batch against the demos, whose
    policy gradient is the gradient of MMD^2; it has its own critic (refit on each batch before its
    advantages are computed) and GAE. Features are [observation through the live VecNormalize
    statistics, clipped or one-hot action], standardised by the demos' statistics.

    :param policy: the policy model (MlpPolicy, CnnPolicy, ...); the paper uses
        ``policy_kwargs=dict(net_arch=[300, 400], activation_fn=th.nn.Tanh)`` (the default is SB3's 64x64)
    :param env: the environment to learn from (if registered in Gymnasium, can be str)
    :param demos: the demonstrations (path to an ``.npz``, dict of arrays, list of trajectories,
        ``"minari:<id>"`` or :class:`~sb3_softconstraint.Demonstrations`); only a reference is saved,
        re-attach with ``load(path, env=env, demos=...)`` or :meth:`set_demos`
    :param tolerance: d_0. With ``tolerance_scale="initial"`` (default) a fraction of the MMD^2 of the
        first batch (that of the untrained policy); with ``"absolute"`` the raw MMD^2 value of the paper's
        eq. final_objective (the paper uses 1e-3 on its own, unreported, MMD scale)
    :param tolerance_growth: epsilon of the annealing d_{k+1} = d_k (1 + epsilon), per update
    :param tolerance_scale: ``"initial"`` or ``"absolute"``, how ``tolerance`` is read (see above).
        Relative is the default because MMD^2 values depend on the task, the features and the bandwidth:
        on Hopper a fresh batch of the demonstrator itself scores 2e-3..6e-3 against its own one-trajectory
        demo, above the paper's 1e-3, while a random policy scores ~0.14
    :param learning_rate: learning rate of the value critic (and of the cost critic unless
        ``cost_learning_rate`` is set), a float or a schedule of the remaining progress
    :param n_steps: steps per environment per update (batch = n_steps * n_envs)
    :param batch_size: minibatch size of the critic fits
    :param gamma: discount factor of the reward
    :param cg_max_steps: conjugate-gradient iterations for each of H^-1 g and H^-1 b
    :param cg_damping: damping added to the Fisher-vector product
    :param line_search_shrinking_factor: backtracking factor of the line search (0.8 in the paper's
        CPO lineage)
    :param line_search_max_iter: points tried by the line search before theta_k is kept
    :param n_critic_updates: epochs of each critic fit per update
    :param gae_lambda: GAE lambda of the reward advantages
    :param use_sde: whether to use generalized State Dependent Exploration
    :param sde_sample_freq: sample a new gSDE noise matrix every n steps (-1: once per rollout)
    :param normalize_advantage: normalise the reward advantages (as TRPO); the cost advantages are only
        centred so that b keeps MMD^2's units
    :param target_kl: delta, the radius of the KL trust region
    :param sub_sampling_factor: use every n-th pair of the batch in the policy step
    :param bandwidth: kernel sigma on the standardised features (float, or list for a sum of kernels);
        None: median heuristic at the first update, then fixed
    :param mmd_estimator: ``"unbiased"`` or ``"biased"`` estimator of MMD^2
    :param mmd_max_demo_samples: cap on demo pairs entering MMD^2 and the witness (resampled every
        update); None for all
    :param mmd_max_batch_samples: cap on batch pairs entering MMD^2 and the witness; None for all
    :param cost_gamma: discount of the cost returns
    :param cost_gae_lambda: GAE lambda of the cost advantages
    :param cost_critic_net_arch: hidden layers of the cost critic (None: as the value network); small by default,
        since the witness is smooth and the cost critic is refit every update
    :param cost_learning_rate: Adam learning rate of the cost critic (None: ``learning_rate``)
    :param center_cost: centre the per-step cost on the batch mean so that episode length is neutral (see
        :class:`~sb3_softconstraint.common.guided.DemoGuidedTRPO`); False: the raw witness
    :param stats_window_size: episodes averaged in the rollout logs
    :param tensorboard_log: tensorboard log folder (None: no tensorboard)
    :param policy_kwargs: extra arguments of the policy
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: seed of the pseudo random generators
    :param device: torch device (cpu, cuda, auto)
    :param _init_setup_model: whether to build the networks at construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        tolerance: float = 0.1,
        tolerance_growth: float = 1e-3,
        tolerance_scale: str = "initial",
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
        bandwidth: float | Sequence[float] | None = None,
        mmd_estimator: str = "unbiased",
        mmd_max_demo_samples: int | None = 5000,
        mmd_max_batch_samples: int | None = None,
        cost_gamma: float = 0.99,
        cost_gae_lambda: float = 0.95,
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
        if not tolerance >= 0:
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        if not tolerance_growth >= 0:
            raise ValueError(f"tolerance_growth (epsilon) must be >= 0, got {tolerance_growth}")
        # Set before the base constructor, which builds the model and checks the demos.
        self.tolerance = tolerance
        self.tolerance_growth = tolerance_growth
        self.tolerance_scale = tolerance_scale
        # d_k, set at the first update and annealed after each one; not a constructor argument, so that
        # loading with the constructor's hyperparameters (rl-zoo3 ``-i``) continues from it.
        self.current_tolerance_: float | None = None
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
            bandwidth=bandwidth,
            mmd_estimator=mmd_estimator,
            mmd_max_demo_samples=mmd_max_demo_samples,
            mmd_max_batch_samples=mmd_max_batch_samples,
            cost_gamma=cost_gamma,
            cost_gae_lambda=cost_gae_lambda,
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

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        if self.current_tolerance_ is None:
            scale = mmd2_now if self.tolerance_scale == "initial" else 1.0
            self.current_tolerance_ = self.tolerance * scale
        delta = self.target_kl
        violation = mmd2_now - self.current_tolerance_  # c > 0: the constraint is violated now
        info = {"tolerance": self.current_tolerance_, "constraint_violation": violation}

        if not problem.has_reward:
            # Nothing to gain on the return: the demonstrations decide where the agent explores.
            proposal = self._recovery_proposal(problem, case="no_reward")
            proposal.info.update(info)
            return proposal

        step = trust_region_step(problem.q, problem.r, problem.s, violation, delta)
        info.update(lagrange_lambda=step.lam, lagrange_nu=step.nu, q=problem.q, r=problem.r, s=problem.s)
        if step.case == "recovery":
            # No point of the trust region satisfies the linearised constraint (paper eq. recovery).
            proposal = self._recovery_proposal(problem)
            proposal.info.update(info)
            return proposal

        # The dual's solution x = (v - nu w) / lambda (paper eq. solution), or TRPO's step where the
        # constraint does not bind. CPO's line-search rule (DESIGN §3, see line_search_accepts): KL <= delta,
        # predicted MMD^2 change <= max(-c, 0), and a reward gain only while the constraint holds (c <= 0);
        # while it is violated the linearised optimum may lower the reward surrogate.
        accept = partial(line_search_accepts, step.case, c=violation, delta=delta)
        direction = step.alpha * problem.v + step.beta * problem.w
        return StepProposal(direction, accept, step.case, info)

    def _after_update(self) -> None:
        # Soft constraint: the tolerance grows every update (paper eq. 4).
        assert self.current_tolerance_ is not None
        self.current_tolerance_ *= 1.0 + self.tolerance_growth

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
