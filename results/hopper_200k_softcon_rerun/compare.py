"""This rerun of ours against the committed Hopper-v5 200k grid, seed by seed: final returns and, from the runs'
train.log, how often each corrected rule could have mattered.

    python results/hopper_200k_softcon_rerun/compare.py > results/hopper_200k_softcon_rerun/compare.md

- "c > 0, reward down, accepted": constrained steps taken while the constraint was violated (c > 0) whose accepted
  point lowered the reward surrogate. The old line search rejected every such point, so in the old grid this count
  is 0 by construction and the same batches show up as rejected searches instead.
- "rejected searches": updates whose line search kept theta_k.
- "no-reward batches": updates of case no_reward (the reward watch decides them).
"""

import json
from pathlib import Path

import numpy as np

from sb3_softconstraint.tools.diagnostics import read_updates

HERE = Path(__file__).resolve().parent
GRIDS = {"committed grid": HERE.parent / "pilot_hopper_200k", "this rerun": HERE}


def counts(log: Path) -> dict[str, int]:
    updates = read_updates(log)
    constrained_down = sum(
        1
        for row in updates
        if row.get("train/step_case") == "constrained"
        and float(row.get("train/constraint_violation", 0)) > 0
        and float(row.get("train/reward_surrogate_gain", 0)) < 0
        and row.get("train/is_line_search_success") == "1"
    )
    return {
        "updates": len(updates),
        "c > 0, reward down, accepted": constrained_down,
        "rejected searches": sum(1 for row in updates if row.get("train/is_line_search_success") == "0"),
        "no-reward batches": sum(1 for row in updates if row.get("train/step_case") == "no_reward"),
        "recovery steps": sum(1 for row in updates if row.get("train/step_case") == "recovery"),
    }


def main() -> None:
    lines, header = [], []
    finals: dict[str, list[float]] = {name: [] for name in GRIDS}
    for seed in (0, 1, 2):
        for name, folder in GRIDS.items():
            run = folder / "runs" / f"softcon__Hopper-v5__default__s{seed}__200000"
            record = json.loads((run / "final_eval.json").read_text())
            finals[name].append(record["final_mean"])
            row = counts(run / "train.log")
            header = list(row)
            cells = " | ".join(str(row[key]) for key in header)
            lines.append(f"| {seed} | {name} | {record['final_mean']:.1f} +- {record['final_std']:.1f} | {cells} |")
    print("| seed | grid | final return (50 episodes) | " + " | ".join(header) + " |")
    print("|---|---|---|" + "---|" * len(header))
    print("\n".join(lines))
    print()
    for name, values in finals.items():
        print(f"- {name}: mean over seeds {np.mean(values):.1f} +- {np.std(values):.1f}")


if __name__ == "__main__":
    main()
