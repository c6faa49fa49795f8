"""Plot a SoftConstraintTRPO run's constraint diagnostics from its SB3 ``progress.csv`` or stdout log.

    sb3-softcon diagnostics runs/quickstart/InvertedDoublePendulum-v5_0/progress.csv --out run.png
    sb3-softcon diagnostics before/train.log after/train.log --labels before after --out cmp.png
    sb3-softcon diagnostics run/train.log --summary    # step cases, line search, nu > 0, ...
    sb3-softcon diagnostics pofd_run/train.log --summary    # POfD: when its discriminator separates

One run: top, MMD^2 of each batch against the demos and the annealed tolerance d_k, the update's step
case marked underneath; bottom, the dense episode return (and the sparse one when logged). Several runs:
MMD^2, mean episode length and dense return of each, side by side. A log is either SB3's ``progress.csv``
or the text its stdout logger prints (the ``train.log`` of a benchmark run). ``--summary`` also reads
POfD's logs, which have no MMD^2 but the discriminator's accuracy and bonus of every batch.
"""

import argparse
import csv
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

#: a row with one of these keys carries a batch's update: the MMD methods log train/mmd2, POfD its discriminator
UPDATE_KEYS = ("train/mmd2", "train/discriminator_accuracy")
#: POfD's discriminator has separated the agent's pairs from the demos' once its accuracy on the batch stays
#: at or above SEPARATED_ACCURACY for SEPARATED_UPDATES batches in a row; its bonus then vanishes
SEPARATED_ACCURACY = 0.99
SEPARATED_UPDATES = 10

CASE_COLOURS = {"recovery": "tab:red", "no_reward": "tab:orange", "constrained": "tab:blue", "trpo": "tab:green"}


def _stdout_tables(path: Path) -> list[dict[str, str]]:
    """The key/value tables SB3's stdout logger prints, one dict per dump, keys as in progress.csv."""
    rows: list[dict[str, str]] = []
    row: dict[str, str] = {}
    section = ""
    for line in path.read_text().splitlines():
        if line.startswith("---"):
            if row:
                rows.append(row)
            row, section = {}, ""
            continue
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")] if line.startswith("|") else []
        if len(cells) != 2:
            continue
        key, value = cells
        if key.endswith("/") and not value:
            section = key
        elif key:
            row[section + key] = value
    if row:
        rows.append(row)
    return rows


def read_rows(log: Path) -> list[dict[str, str]]:
    """Every dump of a run's log, from progress.csv or a stdout log."""
    if log.suffix == ".csv":
        with open(log) as file:
            return list(csv.DictReader(file))
    return _stdout_tables(log)


def carries_update(row: dict[str, str]) -> bool:
    """Whether a row of a run's log carries an update (``train/mmd2``, or POfD's ``train/discriminator_accuracy``)."""
    return any(row.get(key) for key in UPDATE_KEYS)


def read_updates(log: Path) -> list[dict[str, str]]:
    """Rows of a run's log that carry an update (:func:`carries_update`)."""
    return [row for row in read_rows(log) if carries_update(row)]


def separated_at(accuracy: list[float]) -> int | None:
    """The first batch (counted from 1) from which the accuracy stays separated for SEPARATED_UPDATES batches."""
    run = 0
    for batch, value in enumerate(accuracy, start=1):
        run = run + 1 if value >= SEPARATED_ACCURACY else 0
        if run == SEPARATED_UPDATES:
            return batch - SEPARATED_UPDATES + 1
    return None


def plot_comparison(logs: list[Path], labels: list[str], out: Path, title: str | None = None) -> None:
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for log, label in zip(logs, labels, strict=True):
        # An evaluation dumps mid-rollout, taking the last update's train/ keys with it: read every dump.
        rows = read_rows(log)
        for axis, key in zip(axes, ("train/mmd2", "rollout/ep_len_mean", "rollout/ep_rew_mean"), strict=True):
            logged = [row for row in rows if row.get(key)]
            axis.plot([float(row["time/total_timesteps"]) for row in logged], [float(row[key]) for row in logged], label=label)
    for axis, name in zip(axes, ("MMD$^2$ (batch vs demos)", "mean episode length", "dense episode return"), strict=True):
        axis.set_title(name, fontsize=9)
        axis.set_xlabel("environment steps")
    axes[0].legend(fontsize=7)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)


def constraint_bound(row: dict[str, str]) -> bool:
    """Whether the constraint, not the reward, decided an update's step: the recovery step, or the linearised
    constraint active at the step's optimum (``lagrange_nu`` > 0). A constrained case with nu = 0 (the TRPO step
    already feasible) is not bound."""

    def number(key: str) -> float:
        try:
            return float(row.get(key) or "nan")
        except ValueError:
            return math.nan

    return number("train/recovery") == 1 or number("train/lagrange_nu") > 0


def summarise(log: Path) -> dict[str, Any]:
    """Counts and means over a run's updates: step cases, line search, how often the MMD^2 constraint binds.

    For a POfD log also its discriminator: the first batch's accuracy, the batch from which it has separated
    the agent's pairs from the demos' (``discriminator_separated_at``; None if never) and the mean bonus -log D of the
    first and the last batch (the reward it adds is ``pofd_coef`` times that).

    Where the run ended: the last logged ``rollout/ep_rew_mean`` and ``rollout/sparse_ep_rew_mean`` (SB3 averages
    both over the last ``stats_window_size`` training episodes, 100 by default) and the policy's mean action
    standard deviation ``train/std`` after its last update (None where a log has no such key). How firmly the
    demonstrations held it: the updates the constraint decided (:func:`constraint_bound`) and the last of them, the
    penalty methods' weight ``train/penalty_coef`` at the first and the last update.
    """
    rows = read_updates(log)

    def values(key: str) -> list[float]:
        return [float(row[key]) for row in rows if row.get(key) not in (None, "")]

    def mean(logged: list[float]) -> float | None:
        return float(np.mean(logged)) if logged else None

    nu = values("train/lagrange_nu")
    shrinks = values("train/line_search_shrinks")
    accepted = values("train/is_line_search_success")
    mmd = values("train/mmd2")
    accuracy = values("train/discriminator_accuracy")
    bound = [index for index, row in enumerate(rows, start=1) if constraint_bound(row)]

    def first(key: str) -> float | None:
        logged = values(key)
        return logged[0] if logged else None

    def last(key: str) -> float | None:
        logged = values(key)
        return logged[-1] if logged else None

    return {
        "log": str(log),
        "updates": len(rows),
        "step_cases": dict(Counter(row.get("train/step_case", "") for row in rows)),
        "line_search_rejected": int(sum(1 for a in accepted if a == 0)),
        "line_search_mean_shrinks": mean(shrinks),
        # nu > 0: the linearised MMD^2 constraint is active at the step's optimum; of the updates that solved the
        # dual (SoftConstraintTRPO, batches with reward)
        "constraint_active_fraction": float(np.mean([n > 0 for n in nu])) if nu else None,
        "mean_kl": mean(values("train/kl_divergence_loss")),
        "mean_cost_explained_variance": mean(values("train/cost_explained_variance")),
        "first_mmd2": first("train/mmd2"),
        "last_mmd2": last("train/mmd2"),
        # the closest any batch came to the demos: an annealed tolerance that grows past it changes the constraint
        "min_mmd2": min(mmd) if mmd else None,
        "last_tolerance": last("train/tolerance"),
        # the updates whose step the constraint decided (constraint_bound), and the last of them (counted from 1; 0: none)
        "bound_updates": len(bound),
        "last_bound_update": bound[-1] if bound else 0,
        "first_penalty_coef": first("train/penalty_coef"),
        "last_penalty_coef": last("train/penalty_coef"),
        "first_discriminator_accuracy": first("train/discriminator_accuracy"),
        "discriminator_separated_at": separated_at(accuracy),
        "first_pofd_bonus": first("train/pofd_bonus_mean"),
        "last_pofd_bonus": last("train/pofd_bonus_mean"),
        "last_ep_rew_mean": last("rollout/ep_rew_mean"),
        "last_sparse_ep_rew_mean": last("rollout/sparse_ep_rew_mean"),
        "last_action_std": last("train/std"),
    }


def plot_progress(progress: Path, out: Path, title: str | None = None) -> None:
    dumps = read_rows(progress)
    rows = [row for row in dumps if row.get("train/mmd2")]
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
    # Episode statistics from every dump that has them (an evaluation dump carries train/ keys but no rollout/).
    episodes = [row for row in dumps if row.get("rollout/ep_rew_mean")]
    episode_steps = [float(row["time/total_timesteps"]) for row in episodes]
    bottom.plot(episode_steps, [float(row["rollout/ep_rew_mean"]) for row in episodes], label="dense episode return (train)")
    if episodes and episodes[0].get("rollout/sparse_ep_rew_mean"):
        twin = bottom.twinx()
        sparse = [float(row.get("rollout/sparse_ep_rew_mean") or "nan") for row in episodes]
        twin.plot(episode_steps, sparse, color="grey", linewidth=0.8)
        twin.set_ylabel("sparse return", color="grey")
    bottom.set_xlabel("environment steps")
    bottom.set_ylabel("dense return")
    bottom.legend(fontsize=7)
    figure.suptitle(title or str(progress.parent.name))
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", type=Path, nargs="+", help="progress.csv or stdout log of each run")
    parser.add_argument("--labels", nargs="+", default=None, help="one per log (default: the file names)")
    parser.add_argument("--out", type=Path, default=None, help="the PNG to write")
    parser.add_argument("--title", default=None)
    parser.add_argument("--summary", action="store_true", help="print per-run counts and means as JSON")
    args = parser.parse_args(argv)
    if args.out is None and not args.summary:
        parser.error("give --out PLOT.png, --summary, or both")
    for log in args.logs:
        if not log.is_file():
            parser.error(f"{log}: no such file; give a run's progress.csv or its stdout log")
        rows = read_rows(log)
        if not any(carries_update(row) for row in rows):
            parser.error(f"{log}: no update rows (train/mmd2 or train/discriminator_accuracy); is it a demo-guided run's log?")
        if args.out is not None and not any(row.get("train/mmd2") for row in rows):
            parser.error(f"{log}: no train/mmd2 to plot (a POfD log?); drop --out and read it with --summary")
    if args.summary:
        print(json.dumps([summarise(log) for log in args.logs], indent=2))
    if args.out is None:
        return
    if len(args.logs) == 1:
        plot_progress(args.logs[0], args.out, args.title)
        return
    labels = args.labels or [str(log) for log in args.logs]
    if len(labels) != len(args.logs):
        parser.error(f"{len(args.logs)} logs but {len(labels)} labels")
    plot_comparison(args.logs, labels, args.out, args.title)


if __name__ == "__main__":
    main()
