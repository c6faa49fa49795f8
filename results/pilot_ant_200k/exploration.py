"""How much each run still explores, and how long its training episodes last, per run of a benchmark folder.

    python results/pilot_ant_200k/exploration.py results/pilot_ant_200k > results/pilot_ant_200k/exploration.md

From each finished run's ``train.log`` (SB3's logger table, one row per iteration): ``train/std``, the mean
standard deviation of the Gaussian policy's actions (every method here starts at log std 0, i.e. 1, on actions
clipped to [-1, 1], except Pre-train whose behaviour cloning fits it first), at the first, middle and last
logged iteration; and ``rollout/ep_len_mean``, the training episodes' mean length (SB3's mean over the last 100
episodes), as the median over each quarter of the iterations. The final return (50 deterministic episodes) is
repeated from ``final_eval.json``. A random policy's mean episode length is printed first when
``demos/calibration.json`` has it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from sb3_softconstraint.shipped import data_dir
from sb3_softconstraint.tools.diagnostics import read_rows


def _series(rows: list[dict[str, str]], key: str) -> np.ndarray:
    return np.array([float(row[key]) for row in rows if key in row])


def main(folder: Path) -> None:
    finals = sorted(folder.glob("runs/*/final_eval.json"))
    calibration = json.loads((data_dir("demos") / "calibration.json").read_text())
    for env in sorted({json.loads(path.read_text())["env"] for path in finals}):
        random_length = calibration.get(env, {}).get("random_policy", {}).get("mean_length")
        if random_length is not None:
            print(f"{env}: a uniform random policy's episodes last {random_length:.1f} steps on average\n")
    print("| run | action std: first / middle / last | training episode length, median by quarter | final return |")
    print("|---|---|---|---|")
    for final_path in finals:
        final = json.loads(final_path.read_text())
        rows = read_rows(final_path.parent / "train.log")
        std = _series(rows, "train/std")
        lengths = _series(rows, "rollout/ep_len_mean")
        std_cell = f"{std[0]:.2f} / {std[len(std) // 2]:.2f} / {std[-1]:.2f}" if len(std) else "-"
        quarters = " / ".join(f"{np.median(part):.0f}" for part in np.array_split(lengths, 4)) if len(lengths) >= 4 else "-"
        print(f"| {final['run_id']} | {std_cell} | {quarters} | {final['final_mean']:.0f} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
