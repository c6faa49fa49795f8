"""Sparse-reward tasks of the paper (Sec. 5.1): see :mod:`sb3_softconstraint.envs.sparse`."""

from sb3_softconstraint.envs.sparse import (
    DENSE_REWARD_ENV_VAR,
    FORWARD_DISTANCE,
    SPARSE_SETTINGS,
    TIP_HEIGHT_THRESHOLD,
    ForwardMilestones,
    GoalReached,
    SparseReturnLogger,
    SparseReward,
    TipAboveHeight,
    make_sparse_env,
    make_sparse_vec_env,
)

__all__ = [
    "DENSE_REWARD_ENV_VAR",
    "FORWARD_DISTANCE",
    "SPARSE_SETTINGS",
    "TIP_HEIGHT_THRESHOLD",
    "ForwardMilestones",
    "GoalReached",
    "SparseReturnLogger",
    "SparseReward",
    "TipAboveHeight",
    "make_sparse_env",
    "make_sparse_vec_env",
]
