"""Plot a SoftConstraintTRPO run's constraint diagnostics from its SB3 ``progress.csv``.

    python -m sb3_softconstraint.diagnostics runs/quickstart/InvertedDoublePendulum-v5_0/progress.csv --out run.png

Top: MMD^2 of each batch against the demos and the annealed tolerance d_k, the update's step case
marked underneath. Bottom: the dense episode return (and the sparse one when logged).
"""

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CASE_COLOURS = {"recovery": "tab:red", "no_reward": "tab:orange", "constrained": "tab:blue", "trpo": "tab:green"}


def plot_progress(progress: Path, out: Path, title: str | None = None) -> None:
    with open(progress) as file:
        rows = [row for row in csv.DictReader(file) if row.get("train/mmd2")]
    steps = [float(row["time/total_timesteps"]) for row in rows]
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    top.plot(steps, [float(row["train/mmd2"]) for row in rows], label="MMD$^2$ (batch vs demos)")
    top.plot(steps, [float(row["train/tolerance"]) for row in rows], label="tolerance $d_k$")
    for case, colour in CASE_COLOURS.items():
        marks = [step for step, row in zip(steps, rows, strict=True) if row["train/step_case"] == case]
        top.scatter(marks, [0] * len(marks), marker="|", color=colour, label=f"step: {case} ({len(marks)})")
    top.set_yscale("symlog", linthresh=1e-3)
    top.set_ylabel("MMD$^2$")
    top.legend(fontsize=7)
    bottom.plot(steps, [float(row["rollout/ep_rew_mean"]) for row in rows], label="dense episode return (train)")
    if rows and rows[0].get("rollout/sparse_ep_rew_mean"):
        twin = bottom.twinx()
        twin.plot(steps, [float(row["rollout/sparse_ep_rew_mean"] or "nan") for row in rows], color="grey", linewidth=0.8)
        twin.set_ylabel("sparse return", color="grey")
    bottom.set_xlabel("environment steps")
    bottom.set_ylabel("dense return")
    bottom.legend(fontsize=7)
    figure.suptitle(title or str(progress.parent.name))
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("progress", type=Path, help="progress.csv of a SoftConstraintTRPO run")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--title", default=None)
    args = parser.parse_args()
    plot_progress(args.progress, args.out, args.title)


if __name__ == "__main__":
    main()
