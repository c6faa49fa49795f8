"""First-batch MMD^2 (the unit of tolerance_scale="initial") against the demo-only references of bandwidth="demos"
and tolerance_scale="demos": an untrained policy's first batch (zoo settings, 2 envs x 1024 steps, the paper's
network), shipped imperfect demos of Hopper-v5 and HalfCheetah-v5, seeds 0-2. The numbers quoted in the
SoftConstraintTRPO docstring and docs/modules/softcon.md.

    python results/demo_references/measure.py   # writes results/demo_references/measure.json
"""

import json
from pathlib import Path

import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.common.mmd import mmd2
from sb3_softconstraint.envs import SparseReward

HERE = Path(__file__).resolve().parent
th.set_num_threads(1)


def collect_one_batch(model: SoftConstraintTRPO) -> None:
    """Fill the model's rollout buffer once, as learn() does before its first update."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)


out = {}
for env_id in ["Hopper-v5", "HalfCheetah-v5"]:
    for seed in range(3):
        venv = VecNormalize(make_vec_env(env_id, n_envs=2, seed=seed, wrapper_class=SparseReward), gamma=0.99)
        model = SoftConstraintTRPO(
            "MlpPolicy",
            venv,
            demos=env_id,
            n_steps=1024,
            batch_size=128,
            seed=seed,
            policy_kwargs=dict(net_arch=[300, 400], activation_fn=nn.Tanh),
        )
        model.set_logger(configure(None, []))
        collect_one_batch(model)
        row = {}
        row["mmd2_first_pooled_sigma"] = model._compute_guidance()
        row["sigma_pooled"] = model.kernel_bandwidth_[0]
        row["initial_unit"] = model._tolerance_unit(row["mmd2_first_pooled_sigma"])
        row["demos_ref_pooled_sigma"] = model._demo_disjoint_mmd2()
        model.kernel_bandwidth_, model.bandwidth = None, "demos"
        row["mmd2_first_demo_sigma"] = model._compute_guidance()
        row["sigma_demos"] = model.kernel_bandwidth_[0]
        row["demos_ref_demo_sigma"] = model._demo_disjoint_mmd2()
        # the demos' temporal halves (one trajectory: they differ systematically), for comparison
        _, demo_x = model._standardised_features()
        half = len(demo_x) // 2
        row["halves_mmd2_demo_sigma"] = float(mmd2(demo_x[:half], demo_x[half:], model.kernel_bandwidth_))
        perm = th.randperm(len(demo_x), generator=th.Generator().manual_seed(0))
        row["random_halves_mmd2_demo_sigma"] = float(mmd2(demo_x[perm[:half]], demo_x[perm[half:]], model.kernel_bandwidth_))
        out[f"{env_id}/seed{seed}"] = row
        print(env_id, seed, json.dumps({k: round(v, 4) for k, v in row.items()}), flush=True)
(HERE / "measure.json").write_text(json.dumps(out, indent=1) + "\n")
