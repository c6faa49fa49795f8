"""The demo-guided baselines of the paper's Table 1, on the same base class as SoftConstraintTRPO."""

from sb3_softconstraint.baselines.mmd_il import MMDImitation
from sb3_softconstraint.baselines.penalty import AnnealedMMDPenaltyTRPO, MMDPenaltyTRPO
from sb3_softconstraint.baselines.pofd import POfD
from sb3_softconstraint.baselines.pretrain import PretrainedTRPO, pretrain_policy

__all__ = ["AnnealedMMDPenaltyTRPO", "MMDImitation", "MMDPenaltyTRPO", "POfD", "PretrainedTRPO", "pretrain_policy"]
