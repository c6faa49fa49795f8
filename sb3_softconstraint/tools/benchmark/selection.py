"""Choosing among a grid's configurations: each one's normalised score beside its reference, and what its updates did.

``benchmark compare`` writes, beside ``paired.md``:

- ``ranking.md`` / ``ranking.json``: per method and budget, each configuration's score on every seed that it
  finished on all of the chosen tasks (the mean over them of (R - random) / (demo - random), as in ``iqm.md``), the
  reference variant's score on the same seeds, and the difference. Rows are ordered by the number of such seeds,
  then by the mean score, so that "the first k rows of a method" is a rule anyone can apply to the committed runs;
- ``mechanisms.md`` / ``mechanisms.json``: per task, budget, method and configuration, means over its seeds (and the
  reference's on the same seeds) of how firmly the demonstrations held the run, read from its log: the share of
  updates that the constraint decided and the last of them, the tolerance d_k and the penalty's weight at the end,
  and the batch's MMD^2 at the end.
"""

import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.paper import METHOD_NAMES
from sb3_softconstraint.tools.benchmark.records import demo_returns, normalised, random_returns, rounded, update_summary

#: the fields of :func:`demo_hold` averaged over a configuration's seeds
HOLD_FIELDS = ("final_mean", "bound_share", "last_bound_update", "last_tolerance", "penalty_left", "last_mmd2")


def normalised_scores(records: list[dict[str, Any]], envs: list[str]) -> dict[tuple[str, int, str], dict[int, float]]:
    """``scores[(algo, budget, variant)][seed]``: the mean over ``envs`` of the demo-normalised return, for each seed
    that the configuration finished on every task of ``envs``."""
    demos, randoms = demo_returns(), random_returns()
    missing = [env for env in envs if env not in demos]
    if missing:
        raise SystemExit(f"no shipped demonstration return for {', '.join(missing)}: name scored tasks with --envs")
    finals: dict[tuple[str, int, str], dict[int, dict[str, float]]] = {}
    for record in records:
        if record["env"] in envs:
            seeds = finals.setdefault((record["algo"], int(record["budget"]), record["variant"]), {})
            seeds.setdefault(int(record["seed"]), {})[record["env"]] = float(record["final_mean"])
    scores: dict[tuple[str, int, str], dict[int, float]] = {}
    for key, seeds in finals.items():
        complete = {
            seed: float(np.mean([normalised(returns[env], env, demos, randoms) for env in envs]))
            for seed, returns in sorted(seeds.items())
            if set(returns) == set(envs)
        }
        if complete:
            scores[key] = complete
    return scores


def ranking(
    records: list[dict[str, Any]],
    references: list[dict[str, Any]] | None,
    envs: list[str],
    reference_variant: str = "default",
) -> list[dict[str, Any]]:
    """Per method and budget, its configurations in ``records`` by the number of seeds scored on ``envs``, then by mean
    score (highest first), each beside ``reference_variant`` of ``references`` (None: ``records`` themselves, whose
    reference rows are then not ranked) on the same seeds (None where the reference lacks one of them)."""
    scores = normalised_scores(records, envs)
    reference = normalised_scores([r for r in (references or records) if r["variant"] == reference_variant], envs)
    rows = []
    for (algo, budget, variant), seeds in scores.items():
        if variant == reference_variant and references is None:
            continue
        base = reference.get((algo, budget, reference_variant), {})
        mean = float(np.mean(list(seeds.values())))
        base_mean = float(np.mean([base[seed] for seed in seeds])) if all(seed in base for seed in seeds) else None
        rows.append({"algo": algo, "budget": budget, "variant": variant, "seeds": list(seeds),
                     "scores": list(seeds.values()), "mean": mean, "reference_mean": base_mean,
                     "difference": None if base_mean is None else mean - base_mean})  # fmt: skip
    return sorted(rows, key=lambda row: (row["algo"], row["budget"], -len(row["seeds"]), -row["mean"], row["variant"]))


def ranking_table(rows: list[dict[str, Any]], envs: list[str], reference_variant: str, cpu_hours: float) -> str:
    """Markdown of :func:`ranking`, with the CPU hours the grid's runs took (one core each)."""
    lines = [
        f"| method | budget | configuration | seeds | score per seed | mean | {reference_variant} on the same seeds "
        "| difference |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = ", ".join(f"s{seed}: {value:.2f}" for seed, value in zip(row["seeds"], row["scores"], strict=True))
        base = "-" if row["reference_mean"] is None else f"{row['reference_mean']:.2f}"
        difference = "-" if row["difference"] is None else f"{row['difference']:+.2f}"
        lines.append(f"| {METHOD_NAMES.get(row['algo'], row['algo'])} | {row['budget']:,} | {row['variant']} "
                     f"| {len(row['seeds'])} | {per_seed} | {row['mean']:.2f} | {base} | {difference} |")  # fmt: skip
    lines.append(f"\nScore: the mean over {', '.join(envs)} of (R - random) / (demo - random), on every seed that the "
                 "configuration finished on all of them; a configuration appears once it has one. The runs here "
                 f"trained for {cpu_hours:.1f} CPU hours (train_wall_s summed, one core a run).")  # fmt: skip
    return "\n".join(lines) + "\n"


def demo_hold(summary: dict[str, Any]) -> dict[str, Any]:
    """How firmly the demonstrations held one run, from its update summary
    (:func:`~sb3_softconstraint.tools.diagnostics.summarise`): the share of its updates that the constraint decided
    and the last of them (0: none; methods with a tolerance only), the tolerance and the penalty's weight (over its
    first) at the end, the last batch's MMD^2."""
    first, last = summary["first_penalty_coef"], summary["last_penalty_coef"]
    tolerance = summary["last_tolerance"]
    return {
        "bound_share": None if tolerance is None else summary["bound_updates"] / summary["updates"],
        "last_bound_update": None if tolerance is None else summary["last_bound_update"],
        "last_tolerance": tolerance,
        "penalty_left": last / first if first and last is not None else None,
        "last_mmd2": summary["last_mmd2"],
    }


def _mean(values: list[float | None]) -> float | None:
    """The mean, or None where any value is missing (a field the method does not log)."""
    return None if not values or None in values else float(np.mean(values))


def mechanisms(
    records: list[dict[str, Any]],
    references: list[dict[str, Any]] | None,
    out: Path,
    reference_out: Path,
    reference_variant: str = "default",
) -> list[dict[str, Any]]:
    """Per task, budget, method and configuration of ``records``: the means over its seeds of :func:`demo_hold`, and
    those of ``reference_variant`` of ``references`` (None: ``records``) on the same seeds (None where one of them
    has no run or no log). A run without a log is left out."""
    reference = {(r["algo"], r["env"], int(r["budget"]), int(r["seed"])): r
                 for r in (references or records) if r["variant"] == reference_variant}  # fmt: skip
    summaries: dict[str, dict[str, Any] | None] = {}

    def hold(record: dict[str, Any], folder: Path) -> dict[str, Any] | None:
        if record["run_id"] not in summaries:  # a reference run serves many configurations: read its log once
            summaries[record["run_id"]] = update_summary(record, folder, None)
        summary = summaries[record["run_id"]]
        return None if summary is None else demo_hold(summary) | {"final_mean": float(record["final_mean"])}

    groups: dict[tuple[str, int, str, str], list[tuple[int, dict[str, Any], dict[str, Any] | None]]] = {}
    for record in records:
        if record["variant"] == reference_variant and references is None:
            continue
        run = hold(record, out)
        if run is None:
            continue
        key = (record["algo"], record["env"], int(record["budget"]), int(record["seed"]))
        base = hold(reference[key], reference_out) if key in reference else None
        groups.setdefault((record["env"], key[2], record["algo"], record["variant"]), []).append((key[3], run, base))
    result = []
    for (env, budget, algo, variant), runs in sorted(groups.items()):
        bases = [base for _, _, base in runs]
        result.append({
            "env": env, "budget": budget, "algo": algo, "variant": variant, "seeds": [seed for seed, _, _ in runs],
            "means": {field: _mean([run[field] for _, run, _ in runs]) for field in HOLD_FIELDS},
            "reference_means": None if None in bases else {field: _mean([base[field] for base in bases])
                                                           for field in HOLD_FIELDS},
        })  # fmt: skip
    return result


def mechanisms_table(entries: list[dict[str, Any]], reference_variant: str) -> str:
    """Markdown of :func:`mechanisms`: each configuration's row; the reference's on the same seeds once per task,
    method and set of seeds."""

    def number(value: float | None, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}g}"

    def share(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.0f}%"

    lines = [
        "| task | budget | method | configuration | seeds | final return | updates bound | last bound update "
        "| d_k at the end | penalty weight left | MMD^2 at the end |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    shown = set()
    for entry in entries:
        name = METHOD_NAMES.get(entry["algo"], entry["algo"])
        rows = [(entry["variant"], entry["means"])]
        reference_key = (entry["env"], entry["budget"], entry["algo"], tuple(entry["seeds"]))
        if entry["reference_means"] is not None and reference_key not in shown:
            shown.add(reference_key)
            rows.insert(0, (f"{reference_variant} (reference)", entry["reference_means"]))
        for label, means in rows:
            last = means["last_bound_update"]
            lines.append(
                f"| {entry['env']} | {entry['budget']:,} | {name} | {label} | {len(entry['seeds'])} "
                f"| {rounded(means['final_mean'])} | {share(means['bound_share'])} "
                f"| {'-' if last is None else f'{last:.0f}'} | {number(means['last_tolerance'])} "
                f"| {number(means['penalty_left'], 2)} | {number(means['last_mmd2'])} |"
            )
    lines.append(f"\nMeans over the configuration's seeds; a {reference_variant} (reference) row is over the seeds of "
                 "the rows below it. Updates bound: the share of updates whose step the constraint decided (the "
                 "recovery step, or the linearised constraint active at the step's optimum, nu > 0); last bound "
                 "update: the last of them (0: none). Penalty weight left: lambda at the last update over lambda at "
                 "the first.")  # fmt: skip
    return "\n".join(lines) + "\n"


def write_selection(
    records: list[dict[str, Any]],
    references: list[dict[str, Any]] | None,
    envs: list[str],
    out: Path,
    reference_out: Path,
    into: Path,
    reference_variant: str = "default",
) -> None:
    """Write ``ranking.md`` / ``ranking.json`` and ``mechanisms.md`` / ``mechanisms.json`` into ``into``; ``records``
    are the runs of grid ``out``, ``references`` those of ``reference_out`` (None: ``records``)."""
    rows = ranking(records, references, envs, reference_variant)
    cpu_hours = sum(float(record.get("train_wall_s", 0.0)) for record in records) / 3600
    (into / "ranking.json").write_text(json.dumps({"tasks": envs, "rows": rows, "cpu_hours": cpu_hours}, indent=1) + "\n")
    (into / "ranking.md").write_text(ranking_table(rows, envs, reference_variant, cpu_hours))
    entries = mechanisms(records, references, out, reference_out, reference_variant)
    (into / "mechanisms.json").write_text(json.dumps(entries, indent=1) + "\n")
    (into / "mechanisms.md").write_text(mechanisms_table(entries, reference_variant))
