"""MMD imitation (MMD-IL): the paper's recovery objective alone, every update (paper Sec. 5.2)."""

from sb3_softconstraint.common.guided import DemoGuidedTRPO, LinearisedProblem, StepProposal
from sb3_softconstraint.common.parameter_docs import document_parameters


@document_parameters
class MMDImitation(DemoGuidedTRPO):
    """
    Imitation by minimising MMD^2 between the agent's state-action pairs and the demonstrations'.

    Each update is the recovery step of the paper's method (Sec. 3.3, eq. recovery): natural-gradient
    descent on MMD^2 inside the KL trust region, through the same witness cost, cost critic and line
    search as :class:`~sb3_softconstraint.SoftConstraintTRPO`. The environment reward is never used for
    the policy (Table 1's MMD-IL row; close to GMMIL, Kim & Park 2018, with a trust region and a cost
    critic); the value critic is still fitted so the logs stay comparable.

    Its constructor is :class:`~sb3_softconstraint.common.guided.DemoGuidedTRPO`'s.
    """

    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        return self._recovery_proposal(problem)
