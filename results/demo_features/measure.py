"""What the constraint charges before the agent does anything: exploration noise, constant features, short demos.

    python results/demo_features/measure.py --out results/demo_features

For each shipped imperfect demonstration, with SoftConstraintTRPO's default features and kernel (x = [s, a]
standardised by the demos' statistics, sigma the demos' median distance) and its default d_0 (0.04 x the demos'
reference, ``tolerance_scale="demos"``):

* the demo's pairs and episodes, and the dimensions of x that are constant in it (``demo_features="varying"``
  leaves them out);
* the unbiased MMD^2 against the demos of the demos' own states with their actions plus Gaussian noise of std 1
  (the untrained policy's) and 0.3 (about where ours ends, ``train/std``), clipped to the bounds: what the
  constraint charges a policy that acts as the demonstrator does, for its exploration noise alone; 3 noise draws.

No environment step is taken; the numbers depend on the demos and the defaults only.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.common.guided import fixed_demo_subset
from sb3_softconstraint.common.mmd import median_bandwidth, mmd2
from sb3_softconstraint.shipped import shipped_tasks

NOISE_STDS = (1.0, 0.3)
DRAWS = 3


def measure(env_id: str) -> dict:
    model = SoftConstraintTRPO("MlpPolicy", env_id, demos=env_id, seed=0)
    demos = model._resolve_demos()
    demo_x = model._demo_features(demos)
    mean, std = model._standardiser(demo_x)
    standardised = (demo_x - mean) / std
    model.kernel_bandwidth_ = [median_bandwidth(fixed_demo_subset(standardised))]
    d0 = model.tolerance * model._demo_disjoint_mmd2()
    obs = th.tensor(np.asarray(demos.obs), dtype=th.float32)
    acts = th.tensor(np.asarray(demos.acts), dtype=th.float32)
    generator = th.Generator().manual_seed(0)
    noise = {}
    for noise_std in NOISE_STDS:
        values = []
        for _ in range(DRAWS):
            noisy = acts + noise_std * th.randn(acts.shape, generator=generator)
            x = (model._features(obs, noisy) - mean) / std  # _features clips to the action bounds
            values.append(float(mmd2(x, standardised, model.kernel_bandwidth_)))
        noise[f"{noise_std:g}"] = float(np.mean(values))
    flat = np.concatenate([np.asarray(demos.obs).reshape(len(demos), -1), np.asarray(demos.acts).reshape(len(demos), -1)], 1)
    return {"env": env_id, "pairs": len(demos), "episodes": int(demos.n_episodes), "features": flat.shape[1],
            "constant_features": int((flat.std(0) == 0).sum()), "d0": float(d0), "noisy_mmd2": noise}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/demo_features"))
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = [measure(env_id) for env_id in shipped_tasks()]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = [
        "| task | demo pairs (episodes) | features | constant in the demo | d_0 | MMD^2, actions + noise std 1 | std 0.3 |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(f"| {row['env']} | {row['pairs']} ({row['episodes']}) | {row['features']} | {row['constant_features']} | "
                     f"{row['d0']:.3f} | {row['noisy_mmd2']['1']:.3f} | {row['noisy_mmd2']['0.3']:.3f} |")  # fmt: skip
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
