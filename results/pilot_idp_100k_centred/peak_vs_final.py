"""Final policy against the best periodic evaluation, per run of a benchmark folder.

    python results/pilot_idp_100k_centred/peak_vs_final.py results/pilot_idp_100k_centred > peak_vs_final.md

For each finished run (``final_eval.json``): the final policy's mean over its final episodes, the last and the best
periodic evaluation of ``evaluations.npz`` (the zoo's EvalCallback, ``--eval-episodes`` each) and the step of the
best. A method that reaches a high return and loses it shows a best far above its final.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def main(folder: Path) -> None:
    print("| run | final (50 ep.) | last periodic eval | best periodic eval | step of best |")
    print("|---|---|---|---|---|")
    for final_path in sorted(folder.glob("runs/*/final_eval.json")):
        final = json.loads(final_path.read_text())
        evaluations = next(final_path.parent.glob("*/*/evaluations.npz"))
        with np.load(evaluations) as data:
            means = data["results"].mean(axis=1)
            steps = data["timesteps"]
        best = int(np.argmax(means))
        print(
            f"| {final['run_id']} | {final['final_mean']:.0f} | {means[-1]:.0f} | {means[best]:.0f} | {int(steps[best]):,} |"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
