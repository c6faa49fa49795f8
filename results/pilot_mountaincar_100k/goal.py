"""Per MountainCar run: final episodes that reach the goal, and the first periodic evaluation that does.

A dense MountainCarContinuous return is positive only when the goal's +100 was earned (otherwise it is minus
the action cost), so "reached the goal" is read as "return > 0". Usage (an optional second argument keeps the
runs of one task, for a grid of several):
    python results/pilot_mountaincar_100k/goal.py results/pilot_mountaincar_100k > results/pilot_mountaincar_100k/goal.md
    python results/pilot_mountaincar_100k/goal.py results/table1_protocol MountainCarContinuous-v0 \
        > results/table1_protocol/goal.md
"""

import json
import sys
from pathlib import Path

import numpy as np

out = Path(sys.argv[1])
task = sys.argv[2] if len(sys.argv) > 2 else None
rows, by_method = [], {}
for final in sorted(out.glob("runs/*/final_eval.json")):
    record = json.loads(final.read_text())
    if task is not None and record["env"] != task:
        continue
    returns = np.asarray(record["final_returns"])
    (evaluations,) = final.parent.glob("*/*/evaluations.npz")
    data = np.load(evaluations)
    success = np.flatnonzero((data["results"] > 0).all(axis=1))  # every episode of that evaluation reached it
    first = int(data["timesteps"][success[0]]) if len(success) else None
    rows.append((record["run_id"], (returns > 0).sum(), len(returns), record["final_mean"], first))
    by_method.setdefault(record["algo"], []).append((record["final_mean"], first))

print("| run | final episodes at the goal | final mean | first periodic evaluation with every episode at the goal |")
print("|---|---|---|---|")
for run_id, hits, n, mean, first in rows:
    print(f"| {run_id} | {hits} of {n} | {mean:.1f} | {'never' if first is None else f'{first:,}'} |")
print()
print("| method | runs | mean final | runs that reached the goal in a periodic evaluation | mean first step (those runs) |")
print("|---|---|---|---|---|")
for algo, values in sorted(by_method.items(), key=lambda item: -np.mean([v[0] for v in item[1]])):
    firsts = [f for _, f in values if f is not None]
    mean_first = f"{np.mean(firsts):,.0f}" if firsts else "-"
    print(f"| {algo} | {len(values)} | {np.mean([v[0] for v in values]):.1f} | {len(firsts)} | {mean_first} |")
