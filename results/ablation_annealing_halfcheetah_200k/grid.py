"""The annealing preset's finished runs as one d_0 x epsilon table of final returns.

    cd results/ablation_annealing_halfcheetah_200k && python grid.py . > grid.md

Each cell is the final return (50 deterministic episodes of the dense reward, ``final_eval.json``) of the run with
that initial tolerance d_0 (absolute MMD^2 scale) and annealing factor epsilon, d_{k+1} = d_k (1 + epsilon); with
several seeds, their mean and the seeds' values. The growth column is what epsilon does to the tolerance over the
run's updates, (1 + epsilon)^updates, with the number of updates read from ``train.log``.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

from sb3_softconstraint.tools.diagnostics import read_updates


def main(folder: Path) -> None:
    cells: dict[tuple[float, float], list[float]] = defaultdict(list)
    updates: dict[float, list[int]] = defaultdict(list)
    for path in sorted(folder.glob("runs/*/final_eval.json")):
        final = json.loads(path.read_text())
        d0, eps = float(final["params"]["tolerance"]), float(final["params"]["tolerance_growth"])
        cells[(d0, eps)].append(final["final_mean"])
        updates[eps].append(len(read_updates(path.parent / "train.log")))
    d0s = sorted({d0 for d0, _ in cells}, reverse=True)
    epsilons = sorted({eps for _, eps in cells})
    print("| epsilon | tolerance growth over the run | " + " | ".join(f"d_0 = {d0:g}" for d0 in d0s) + " |")
    print("|---|---|" + "---|" * len(d0s))
    for eps in epsilons:
        n = max(updates[eps])
        row = [f"{eps:g}", f"x{(1 + eps) ** n:.3f} ({n} updates)"]
        for d0 in d0s:
            values = cells.get((d0, eps), [])
            if not values:
                row.append("-")
            elif len(values) == 1:
                row.append(f"{values[0]:.0f}")
            else:
                row.append(f"{sum(values) / len(values):.0f} ({', '.join(f'{v:.0f}' for v in values)})")
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
