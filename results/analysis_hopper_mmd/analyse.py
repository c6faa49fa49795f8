"""How far from the demo, in SoftConstraintTRPO's own MMD^2, are the final policies of the Hopper pilot?

SoftConstraintTRPO keeps MMD^2(policy, demo) <= d_k with d_0 = 0.1 x the first MMD^2 and d_k growing by
(1 + eps) per update. If the policies that beat the demo's return sit far outside that tolerance, the
constraint itself (not the optimiser) is what keeps SoftConstraintTRPO near the demo level.

The metric is the one the seed-0 SoftConstraintTRPO run trained with: its VecNormalize statistics, its demo
standardisation, its kernel bandwidth (the median heuristic of its first update) and the unbiased estimator.
Every final policy (and the shipped imperfect/expert policies) is rolled out deterministically for
``--episodes`` episodes (seeds 10000+i) on sparse Hopper-v5; their (s, a) pairs, subsampled to one batch
(2048 pairs), are compared with the demo. Also at half and twice the bandwidth.

Run from the repository root (needs the run folders with their model zips, i.e. a machine that ran the
pilot; the zips are not committed)::

    python results/analysis_hopper_mmd/analyse.py --episodes 10 > results/analysis_hopper_mmd/mmd_of_final_policies.md
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import torch as th
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint.common.mmd import mmd2
from sb3_softconstraint.common.policies import load_policy
from sb3_softconstraint.common.rollout import rollout
from sb3_softconstraint.envs import make_sparse_env
from sb3_softconstraint.zoo import register

ENV = "Hopper-v5"
PILOT = Path("results/pilot_hopper_200k/runs")
REFERENCE = PILOT / "softcon__Hopper-v5__default__s0__200000"
DEMOS = Path("demos/Hopper-v5")
BATCH = 2048


def _normalizer(path: Path) -> VecNormalize:
    normalizer = VecNormalize.load(str(path), make_vec_env(ENV, n_envs=1))
    normalizer.training = False
    normalizer.norm_reward = False
    return normalizer


def _zoo_policy(run: Path):
    algo = run.name.split("__")[0]
    folder = run / algo / f"{ENV}_1"
    model = ALGOS[algo].load(folder / f"{ENV}.zip", device="cpu")
    return model, _normalizer(folder / ENV / "vecnormalize.pkl")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    register()
    th.set_num_threads(1)
    rng = np.random.default_rng(0)

    ref_folder = REFERENCE / "softcon" / f"{ENV}_1"
    ref_norm = _normalizer(ref_folder / ENV / "vecnormalize.pkl")
    reference = ALGOS["softcon"].load(
        ref_folder / f"{ENV}.zip", env=ref_norm, device="cpu", demos=str(DEMOS / "imperfect.npz")
    )
    bandwidth = list(reference.kernel_bandwidth_)
    demo_x = reference._demo_features(reference._resolve_demos())
    mean, std = reference._standardiser(demo_x)
    demo_x = (demo_x - mean) / std
    log = (REFERENCE / "train.log").read_text()
    tolerances = [float(v) for v in re.findall(r"\|\s+tolerance\s+\|\s+([-0-9.e+]+)", log)]

    def features(episodes) -> th.Tensor:
        obs = np.concatenate([e.obs for e in episodes])
        acts = np.concatenate([e.acts for e in episodes])
        x = reference._features(th.as_tensor(ref_norm.normalize_obs(obs)), th.as_tensor(acts))
        x = (x - mean) / std
        if len(x) > BATCH:
            x = x[th.as_tensor(rng.choice(len(x), BATCH, replace=False))]
        return x

    policies = []
    for run in sorted(PILOT.iterdir()):
        if (run / "final_eval.json").exists() and "__default__" in run.name:
            policies.append((run.name.split("__")[0], int(run.name.split("__")[3][1:]), *_zoo_policy(run)))
    manifest = json.loads((DEMOS / "manifest.json").read_text())
    for name in ("imperfect", "expert"):
        entry = manifest[name]["policy"]
        policies.append(
            (f"shipped {name} policy", "-", *load_policy(DEMOS / entry["model"], DEMOS / entry["vecnormalize"], ENV))
        )

    env = make_sparse_env(ENV)
    print(f"Reference metric: {REFERENCE.name} (bandwidth {bandwidth}, unbiased MMD^2, {BATCH} pairs per policy).")
    print(f"Its tolerance d_k: first {tolerances[0]:.4f}, last {tolerances[-1]:.4f} ({len(tolerances)} updates).")
    print(f"{args.episodes} deterministic episodes per policy, seeds 10000..{10000 + args.episodes - 1}.\n")
    print(
        "| policy | seed | dense return | sparse return | length "
        "| MMD^2 (x0.5 bw) | MMD^2 | MMD^2 (x2 bw) | MMD^2 / last d_k |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, seed, model, normalizer in policies:
        episodes = [rollout(model, normalizer, env, seed=10_000 + i) for i in range(args.episodes)]
        x = features(episodes)
        values = [float(mmd2(x, demo_x, [b * k for b in bandwidth], unbiased=True)) for k in (0.5, 1.0, 2.0)]
        ret = np.mean([e.episode_return for e in episodes])
        sparse = np.mean([e.sparse_return for e in episodes])
        length = np.mean([len(e) for e in episodes])
        print(
            f"| {name} | {seed} | {ret:.1f} | {sparse:.1f} | {length:.0f} | {values[0]:.4f} | {values[1]:.4f} | "
            f"{values[2]:.4f} | {values[1] / tolerances[-1]:.1f} |"
        )


if __name__ == "__main__":
    main()
