"""MMD penalty baselines: maximise eta - lambda MMD^2, with lambda fixed or annealed (paper Sec. 2, 4, 5.2)."""

from typing import Any

from sb3_softconstraint.common.guided import DemoGuidedTRPO, LinearisedProblem, StepProposal

PENALTY_SCHEDULES = ("constant", "exponential", "linear")


class MMDPenaltyTRPO(DemoGuidedTRPO):
    """
    RL from demonstrations with a penalty departure: maximise eta(pi) - lambda MMD^2(agent, demos).

    The paper's eq. (penalty) with MMD as the discrepancy (Table 1's "Penalty" row; "Penalty + Ann." with
    an annealed lambda, Sec. 4). Each update is TRPO's step along H^-1 (g - lambda b), with g the reward
    surrogate gradient (normalised advantages) and b the gradient of MMD^2 through the witness cost, and
    the line search asks for a better penalised surrogate. With lambda = 0 it is TRPO's update.

    lambda after k updates: ``constant``: lambda_0; ``exponential``: lambda_0 * penalty_decay**k;
    ``linear``: lambda_0 * max(0, 1 - k / penalty_anneal_updates).

    :param policy: the policy model (MlpPolicy, ...)
    :param env: the environment to learn from
    :param penalty_coef: lambda_0, the weight of MMD^2 (in units of normalised advantage per unit of MMD^2)
    :param penalty_schedule: ``"constant"``, ``"exponential"`` or ``"linear"`` (see above)
    :param penalty_decay: factor per update of the exponential schedule
    :param penalty_anneal_updates: updates until lambda reaches 0 in the linear schedule
    :param kwargs: every other parameter of :class:`~sb3_softconstraint.common.guided.DemoGuidedTRPO`
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        penalty_coef: float = 1.0,
        penalty_schedule: str = "constant",
        penalty_decay: float = 0.99,
        penalty_anneal_updates: int = 500,
        **kwargs: Any,
    ):
        if penalty_schedule not in PENALTY_SCHEDULES:
            raise ValueError(f"penalty_schedule must be one of {PENALTY_SCHEDULES}, got {penalty_schedule!r}")
        if not penalty_coef >= 0 or not 0 < penalty_decay <= 1 or penalty_anneal_updates < 1:
            raise ValueError("need penalty_coef >= 0, 0 < penalty_decay <= 1 and penalty_anneal_updates >= 1")
        self.penalty_coef = penalty_coef
        self.penalty_schedule = penalty_schedule
        self.penalty_decay = penalty_decay
        self.penalty_anneal_updates = penalty_anneal_updates
        super().__init__(policy, env, **kwargs)

    def penalty_at(self, n_updates: int) -> float:
        """lambda after ``n_updates`` updates (derived from the saved update count, so loading keeps it)."""
        if self.penalty_schedule == "exponential":
            return self.penalty_coef * self.penalty_decay**n_updates
        if self.penalty_schedule == "linear":
            return self.penalty_coef * max(0.0, 1.0 - n_updates / self.penalty_anneal_updates)
        return self.penalty_coef

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        lam = self.penalty_at(self._n_updates)
        proposal = self._trpo_proposal(
            problem, problem.g - lam * problem.b, lambda reward_gain, mmd2_change: reward_gain - lam * mmd2_change
        )
        proposal.info["penalty_coef"] = lam
        return proposal


class AnnealedMMDPenaltyTRPO(MMDPenaltyTRPO):
    """
    :class:`MMDPenaltyTRPO` with lambda annealed towards zero (Table 1's "Penalty + Ann.").

    Same parameters; the schedule defaults to ``"exponential"`` with ``penalty_decay=0.99`` per update.
    """

    def __init__(self, policy: Any, env: Any, penalty_schedule: str = "exponential", **kwargs: Any):
        super().__init__(policy, env, penalty_schedule=penalty_schedule, **kwargs)
