"""sb3_softconstraint: reinforcement learning from imperfect demonstrations under soft expert guidance.

Jing, Ma, Huang, Sun, Yang, Fang, Liu, AAAI 2020, as a Stable-Baselines3 plugin.
"""

from sb3_softconstraint.baselines import (
    AnnealedMMDPenaltyTRPO,
    MMDImitation,
    MMDPenaltyTRPO,
    POfD,
    PretrainedTRPO,
    pretrain_policy,
)
from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.softcon import SoftConstraintTRPO

__version__ = "0.1.0"

__all__ = [
    "AnnealedMMDPenaltyTRPO",
    "Demonstrations",
    "MMDImitation",
    "MMDPenaltyTRPO",
    "POfD",
    "PretrainedTRPO",
    "SoftConstraintTRPO",
    "__version__",
    "pretrain_policy",
]
