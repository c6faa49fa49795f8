"""Per finished run: its evaluations (deterministic policy, 5 episodes every 25k steps, `evaluations.npz`) around
the 150k-step peak and over the last 50k steps, beside the final 50-episode evaluation; then per method.

python results/pilot_idp_500k/peak_vs_final.py results/pilot_idp_500k > results/pilot_idp_500k/peak_vs_final.txt
"""

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

WINDOWS = {"125k-175k": (125_000, 175_000), "450k-500k": (450_000, 500_000)}

by_method = defaultdict(list)
print("run | evaluations 125k-175k | evaluations 450k-500k | final (50 episodes)")
for path in sorted(Path(sys.argv[1]).glob("runs/*/final_eval.json")):
    record = json.loads(path.read_text())
    (npz,) = path.parent.glob("*/*/evaluations.npz")
    evaluations = np.load(npz)
    steps, returns = evaluations["timesteps"], evaluations["results"]
    means = []
    for low, high in WINDOWS.values():
        inside = (steps >= low) & (steps <= high)
        means.append(returns[inside].mean())
    final = float(np.mean(record["final_returns"]))
    by_method[path.parent.name.split("__")[0]].append((*means, final))
    print(f"{record['run_id']} | {means[0]:.0f} | {means[1]:.0f} | {final:.0f}")

print("\nmethod (runs) | mean of 125k-175k | mean of 450k-500k | mean final")
for method, rows in sorted(by_method.items(), key=lambda item: -np.mean([row[0] for row in item[1]])):
    peak, late, final = np.mean(rows, axis=0)
    print(f"{method} ({len(rows)}) | {peak:.0f} | {late:.0f} | {final:.0f}")
