"""How long each run's policy stays up: episode lengths of the periodic evaluations, per run of a benchmark folder.

    python results/pilot_walker2d_200k/lengths.py results/pilot_walker2d_200k > results/pilot_walker2d_200k/lengths.md

Walker2d-v5 ends an episode when the walker falls (or at 1,000 steps), so a short episode is a fall. For each
finished run (``final_eval.json``), from its ``evaluations.npz`` (the zoo's EvalCallback, dense reward): the mean
episode length and mean return of the first and the last periodic evaluation, the longest mean episode length
of any periodic evaluation and its step, and how many of the last evaluation's episodes reached the time limit.
From ``train.log``: the training rollouts' sparse
episode return (``sparse_ep_rew_mean``, SB3's mean over the last 100 episodes, one value per logged iteration), its
largest value and the share of iterations where it was above zero (some recent episode earned a milestone).
The imperfect demonstration's length (its pairs and trajectories) is printed first for comparison.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.shipped import data_dir
from sb3_softconstraint.tools.diagnostics import read_rows

TIME_LIMIT = 1000  # Walker2d-v5, Hopper-v5, HalfCheetah-v5, Ant-v5 and InvertedDoublePendulum-v5 in Gymnasium


def main(folder: Path) -> None:
    finals = sorted(folder.glob("runs/*/final_eval.json"))
    envs = sorted({json.loads(path.read_text())["env"] for path in finals})
    for env in envs:
        demo = Demonstrations.load(data_dir("demos") / env / "imperfect.npz")
        print(f"{env} imperfect demo: {len(demo)} pairs in {demo.n_episodes} trajectory\n")
    print(
        "| run | final return (50 ep.) | first eval: length / return | last eval: length / return "
        f"| last eval episodes at {TIME_LIMIT} | longest mean length (step) | sparse_ep_rew_mean: max, share > 0 |"
    )
    print("|---|---|---|---|---|---|---|")
    for final_path in finals:
        final = json.loads(final_path.read_text())
        with np.load(next(final_path.parent.glob("*/*/evaluations.npz"))) as data:
            lengths = data["ep_lengths"]
            returns = data["results"]
            steps = data["timesteps"]
        mean_lengths = lengths.mean(axis=1)
        longest = int(np.argmax(mean_lengths))
        at_limit = int((lengths[-1] >= TIME_LIMIT).sum())
        rows = read_rows(final_path.parent / "train.log")
        sparse = np.array([float(row["rollout/sparse_ep_rew_mean"]) for row in rows if "rollout/sparse_ep_rew_mean" in row])
        print(
            f"| {final['run_id']} | {final['final_mean']:.0f} | {mean_lengths[0]:.0f} / {returns[0].mean():.0f} "
            f"| {mean_lengths[-1]:.0f} / {returns[-1].mean():.0f} | {at_limit} of {lengths.shape[1]} "
            f"| {mean_lengths[longest]:.0f} ({int(steps[longest]):,}) "
            f"| {sparse.max():.2f}, {(sparse > 0).mean():.0%} of {len(sparse)} |"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
