"""How close to the demonstration each MMD-driven run stays: MMD^2 of its batches, by quarter of training.

    python results/pilot_halfcheetah_200k/mmd_levels.py results/pilot_halfcheetah_200k [more folders] > mmd_levels.md

For every finished run (``final_eval.json``) whose ``train.log`` logs ``train/mmd2`` (SoftConstraintTRPO, MMD-IL,
the two penalty methods): the first batch's MMD^2 against the demos, the median MMD^2 of each quarter of the
updates, the median absolute change of log MMD^2 from one update to the next over the second half (how much
the batch estimate jumps), and, where a tolerance is logged (SoftConstraintTRPO), the last tolerance and the
share of second-half updates whose batch was above it. The final return (50 episodes, dense reward) closes
each row.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sb3_softconstraint.tools.diagnostics import read_updates


def row(final_path: Path) -> str | None:
    updates = read_updates(final_path.parent / "train.log")
    if not updates:
        return None
    final = json.loads(final_path.read_text())
    mmd2 = np.array([float(update["train/mmd2"]) for update in updates])
    quarters = [float(np.median(part)) for part in np.array_split(mmd2, 4)]
    late = slice(len(mmd2) // 2, None)
    jumps = float(np.median(np.abs(np.diff(np.log(mmd2[late])))))
    tolerance = [float(update["train/tolerance"]) for update in updates if update.get("train/tolerance")]
    if tolerance:
        above = float(np.mean(mmd2[late] > np.array(tolerance)[late]))
        tolerance_cells = f"{tolerance[-1]:.3g} | {above:.0%}"
    else:
        tolerance_cells = "- | -"
    return (
        f"| {final_path.parent.name} | {mmd2[0]:.3g} | "
        + " / ".join(f"{value:.3g}" for value in quarters)
        + f" | {jumps:.2f} | {tolerance_cells} | {final['final_mean']:.0f} |"
    )


def main(folders: list[Path]) -> None:
    print(
        "| run | first MMD^2 | median MMD^2 by quarter of updates | median abs. change of log MMD^2, 2nd half "
        "| last tolerance | 2nd-half updates above tolerance | final return |"
    )
    print("|---|---|---|---|---|---|---|")
    for folder in folders:
        for final_path in sorted(folder.glob("runs/*/final_eval.json")):
            line = row(final_path)
            if line:
                print(line)


if __name__ == "__main__":
    main([Path(argument) for argument in sys.argv[1:]])
