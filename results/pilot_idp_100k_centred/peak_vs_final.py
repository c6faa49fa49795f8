"""Final policy against the best periodic evaluation, per run of a benchmark folder.

    python results/pilot_idp_100k_centred/peak_vs_final.py results/pilot_idp_100k_centred > peak_vs_final.md

For each finished run (``final_eval.json``): the final policy's mean over its final episodes, the last and the best
periodic evaluation of ``evaluations.npz`` (the zoo's EvalCallback, ``--eval-episodes`` each) and the step of the
best. A method that reaches a high return and loses it shows a best far above its final. Then, per method (and
variant, from the run id), the means over its runs of the final return, of the best periodic evaluation and
of all its periodic evaluations (the area under the learning curve divided by its length).
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def main(folder: Path) -> None:
    print("| run | final (50 ep.) | last periodic eval | best periodic eval | step of best |")
    print("|---|---|---|---|---|")
    per_method: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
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
        algo, _, variant = final["run_id"].split("__")[:3]
        method = algo if variant == "default" else f"{algo} ({variant})"
        per_method[method].append((final["final_mean"], means[best], means.mean()))
    print()
    print("| method | runs | mean final | mean best periodic eval | mean of all periodic evals |")
    print("|---|---|---|---|---|")
    summary = [(method, len(values), *np.mean(values, axis=0)) for method, values in per_method.items()]
    for method, runs, final_mean, best_mean, curve_mean in sorted(summary, key=lambda row: -row[4]):
        print(f"| {method} | {runs} | {final_mean:.0f} | {best_mean:.0f} | {curve_mean:.0f} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
