"""The numbers the paper reports (Jing et al., AAAI 2020, Table 1 and Sec. 5.1), written once.

Task ids are the Gymnasium ids this project runs (``-v5`` MuJoCo tasks); the paper used the Gym ids of its time.
"""

#: Table 1, per method and task: mean and std of the final policy's exact (dense) return over 5 seeds.
TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "ppo": {
        "MountainCarContinuous-v0": (-0.74, 9.61), "InvertedDoublePendulum-v5": (302.77, 37.09),
        "Hopper-v5": (17.09, 13.54), "Walker2d-v5": (1.54, 5.75), "HalfCheetah-v5": (978.84, 665.61),
        "Ant-v5": (-2332.95, 2193.85),
    },
    "mmd_il": {
        "MountainCarContinuous-v0": (82.99, 4.57), "InvertedDoublePendulum-v5": (218.43, 13.72),
        "Hopper-v5": (118.66, 0.38), "Walker2d-v5": (8.88, 6.07), "HalfCheetah-v5": (161.74, 219.85),
        "Ant-v5": (967.83, 0.87),
    },
    "pretrain": {
        "MountainCarContinuous-v0": (83.35, 6.32), "InvertedDoublePendulum-v5": (8928.79, 388.61),
        "Hopper-v5": (1356.47, 470.43), "Walker2d-v5": (2607.38, 301.94), "HalfCheetah-v5": (3831.96, 150.30),
        "Ant-v5": (-5377.25, 1682.56),
    },
    "pofd": {
        "MountainCarContinuous-v0": (45.01, 28.16), "InvertedDoublePendulum-v5": (628.47, 69.36),
        "Hopper-v5": (32.13, 24.23), "Walker2d-v5": (-1.48, 0.03), "HalfCheetah-v5": (2801.59, 66.03),
        "Ant-v5": (-68.59, 19.17),
    },
    "penalty": {
        "MountainCarContinuous-v0": (-120.29, 48.30), "InvertedDoublePendulum-v5": (1902.95, 210.41),
        "Hopper-v5": (1225.03, 296.52), "Walker2d-v5": (286.23, 12.46), "HalfCheetah-v5": (1517.68, 35.85),
        "Ant-v5": (-3711.12, 794.97),
    },
    "penalty_ann": {
        "MountainCarContinuous-v0": (79.00, 1.04), "InvertedDoublePendulum-v5": (1671.78, 108.80),
        "Hopper-v5": (1220.10, 112.74), "Walker2d-v5": (282.00, 6.70), "HalfCheetah-v5": (2592.94, 870.04),
        "Ant-v5": (-116.89, 88.01),
    },
    "softcon": {
        "MountainCarContinuous-v0": (83.46, 1.42), "InvertedDoublePendulum-v5": (9331.40, 5.95),
        "Hopper-v5": (2329.89, 125.85), "Walker2d-v5": (3483.78, 269.59), "HalfCheetah-v5": (4106.69, 95.47),
        "Ant-v5": (2645.58, 118.55),
    },
}  # fmt: skip
#: Table 1's "Demo" row: the return of the imperfect demonstration per task (paper Sec. 5.1).
DEMO_RETURNS: dict[str, float] = {
    "MountainCarContinuous-v0": 81.25, "InvertedDoublePendulum-v5": 1488.28, "Hopper-v5": 969.71,
    "Walker2d-v5": 1843.75, "HalfCheetah-v5": 2109.80, "Ant-v5": 1942.05,
}  # fmt: skip
#: Table 1's row names, per ``--algo``.
METHOD_NAMES: dict[str, str] = {
    "ppo": "PPO", "trpo": "TRPO", "mmd_il": "MMD-IL", "pretrain": "Pre-train", "pofd": "POfD",
    "penalty": "Penalty", "penalty_ann": "Penalty + Ann.", "softcon": "Ours (SoftConstraintTRPO)",
}  # fmt: skip
#: Table 1's methods, in its row order.
TABLE1_ALGOS: list[str] = ["ppo", "mmd_il", "pretrain", "pofd", "penalty", "penalty_ann", "softcon"]
