"""Choosing among a grid's configurations: each one's normalised score beside its reference, and what its updates did.

``benchmark compare`` writes, beside ``paired.md``:

- ``ranking.md`` / ``ranking.json``: per method, each configuration's score on every seed that it finished on all of
  the grid's tasks (the mean over those tasks of (R - random) / (demo - random), as in ``iqm.md``), the reference
  variant's score on the same seeds, and the difference; rows in the order of the mean score within each method, so
  that "the first k rows of a method" is a rule anyone can apply to the committed runs;
- ``mechanisms.md`` / ``mechanisms.json``: per task, method and configuration, means over its seeds (and over the
  reference's same seeds) of what the run's log says about the demonstrations' hold: the share of updates on which
  the constraint bound the step (constrained or recovery), the last update that did, the tolerance d_k and the
  penalty's weight at the end, and the batch's MMD^2 at the end.
"""

import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.paper import METHOD_NAMES
from sb3_softconstraint.tools.benchmark.records import demo_returns, random_returns, rounded, update_summary
from sb3_softconstraint.tools.diagnostics import BOUND_CASES


def normalised_scores(records: list[dict[str, Any]], envs: list[str]) -> dict[tuple[str, str], dict[int, float]]:
    """``scores[(algo, variant)][seed]``: the mean over ``envs`` of (R - random) / (demo - random), for each seed
    that the configuration finished on every task of ``envs``."""
    demos, randoms = demo_returns(), random_returns()
    missing = [env for env in envs if env not in demos or env not in randoms]
    if missing:
        raise SystemExit(f"no demo or random-policy return for {', '.join(missing)}: a task needs both in its shipped "
                         "manifest and demos/calibration.json to be scored")  # fmt: skip
    finals: dict[tuple[str, str], dict[int, dict[str, float]]] = {}
    for record in records:
        if record["env"] in envs:
            seeds = finals.setdefault((record["algo"], record["variant"]), {})
            seeds.setdefault(int(record["seed"]), {})[record["env"]] = float(record["final_mean"])
    scores: dict[tuple[str, str], dict[int, float]] = {}
    for key, seeds in finals.items():
        complete = {seed: returns for seed, returns in seeds.items() if set(returns) == set(envs)}
        normalised = {
            seed: float(np.mean([(returns[env] - randoms[env]) / (demos[env] - randoms[env]) for env in envs]))
            for seed, returns in complete.items()
        }
        if normalised:
            scores[key] = dict(sorted(normalised.items()))
    return scores


def ranking(
    records: list[dict[str, Any]], references: list[dict[str, Any]], reference_variant: str = "default"
) -> list[dict[str, Any]]:
    """Per method, its configurations in ``records`` by mean normalised score over the grid's tasks (highest first),
    each beside ``reference_variant`` of ``references`` on the same seeds (None where the reference lacks one)."""
    envs = sorted({record["env"] for record in records})
    scores = normalised_scores(records, envs)
    reference = normalised_scores([r for r in references if r["variant"] == reference_variant], envs)
    rows = []
    for (algo, variant), seeds in scores.items():
        if variant == reference_variant and records is references:
            continue
        base = reference.get((algo, reference_variant), {})
        same = all(seed in base for seed in seeds)
        mean = float(np.mean(list(seeds.values())))
        base_mean = float(np.mean([base[seed] for seed in seeds])) if same else None
        rows.append({"algo": algo, "variant": variant, "tasks": envs, "scores": seeds, "mean": mean,
                     "reference_mean": base_mean,
                     "difference": None if base_mean is None else mean - base_mean})  # fmt: skip
    return sorted(rows, key=lambda row: (row["algo"], -row["mean"], row["variant"]))


def ranking_table(rows: list[dict[str, Any]], reference_variant: str) -> str:
    """Markdown of :func:`ranking`."""
    lines = [
        f"| method | configuration | seeds | score per seed | mean | {reference_variant} on the same seeds | difference |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = ", ".join(f"s{seed}: {value:.2f}" for seed, value in row["scores"].items())
        base = "-" if row["reference_mean"] is None else f"{row['reference_mean']:.2f}"
        difference = "-" if row["difference"] is None else f"{row['difference']:+.2f}"
        lines.append(f"| {METHOD_NAMES.get(row['algo'], row['algo'])} | {row['variant']} | {len(row['scores'])} "
                     f"| {per_seed} | {row['mean']:.2f} | {base} | {difference} |")  # fmt: skip
    tasks = ", ".join(rows[0]["tasks"]) if rows else "-"
    lines.append(f"\nScore: the mean over {tasks} of (R - random) / (demo - random), on every seed that the "
                 "configuration finished on all of them.")  # fmt: skip
    return "\n".join(lines) + "\n"


def hold(summary: dict[str, Any]) -> dict[str, Any]:
    """What one run's update summary (:func:`~sb3_softconstraint.tools.diagnostics.summarise`) says about the
    demonstrations' hold on it: the share of its updates that they bound and the last one (methods with a tolerance
    only), the tolerance and the penalty's weight (as a share of its first) at the end, the last batch's MMD^2."""
    cases, updates = summary["step_cases"], summary["updates"]
    first, last = summary["first_penalty_coef"], summary["last_penalty_coef"]
    tolerance = summary["last_tolerance"]
    return {
        "bound_share": None if tolerance is None else sum(cases.get(case, 0) for case in BOUND_CASES) / updates,
        "last_bound_update": None if tolerance is None else summary["last_bound_update"],
        "updates": updates,
        "last_tolerance": tolerance,
        "penalty_left": last / first if first and last is not None else None,
        "last_mmd2": summary["last_mmd2"],
    }


def _mean(values: list[float | None]) -> float | None:
    present = [value for value in values if value is not None]
    return float(np.mean(present)) if present and len(present) == len(values) else None


def mechanisms(
    records: list[dict[str, Any]],
    references: list[dict[str, Any]],
    out: Path,
    reference_out: Path,
    reference_variant: str = "default",
) -> list[dict[str, Any]]:
    """Per task, method and configuration of ``records``: the means over its seeds of :func:`hold`, and the same for
    ``reference_variant`` of ``references`` on those seeds. A run without a log is left out."""
    reference = {(r["algo"], r["env"], int(r["budget"]), int(r["seed"])): r
                 for r in references if r["variant"] == reference_variant}  # fmt: skip
    groups: dict[tuple[str, int, str, str], list[tuple[dict[str, Any], dict[str, Any] | None]]] = {}
    for record in records:
        summary = update_summary(record, out, None)
        if summary is None:
            continue
        key = (record["algo"], record["env"], int(record["budget"]), int(record["seed"]))
        base_record = reference.get(key)
        base = update_summary(base_record, reference_out, None) if base_record else None
        groups.setdefault((record["env"], int(record["budget"]), record["algo"], record["variant"]), []).append(
            (hold(summary) | {"seed": key[3], "final_mean": float(record["final_mean"])},
             None if base is None else hold(base) | {"final_mean": float(base_record["final_mean"])}))  # fmt: skip
    result = []
    for (env, budget, algo, variant), runs in sorted(groups.items()):
        if variant == reference_variant and records is references:
            continue
        fields = ("final_mean", "bound_share", "last_bound_update", "last_tolerance", "penalty_left", "last_mmd2")
        bases = [base for _, base in runs]
        result.append({
            "env": env, "budget": budget, "algo": algo, "variant": variant,
            "seeds": [run["seed"] for run, _ in runs],
            "variant_means": {field: _mean([run[field] for run, _ in runs]) for field in fields},
            "reference_means": None if None in bases else {field: _mean([base[field] for base in bases]) for field in fields},
        })  # fmt: skip
    return result


def mechanisms_table(entries: list[dict[str, Any]], reference_variant: str) -> str:
    """Markdown of :func:`mechanisms`: each configuration's row, then its reference's on the same seeds."""

    def number(value: float | None, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}g}"

    def share(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.0f}%"

    lines = [
        "| task | method | configuration | seeds | final return | updates bound | last bound update | d_k at the end "
        "| penalty weight left | MMD^2 at the end |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for entry in entries:
        name = METHOD_NAMES.get(entry["algo"], entry["algo"])
        for label, means in ((entry["variant"], entry["variant_means"]), (reference_variant, entry["reference_means"])):
            if means is None:
                continue
            lines.append(
                f"| {entry['env']} | {name} | {label} | {len(entry['seeds'])} | {rounded(means['final_mean'])} "
                f"| {share(means['bound_share'])} | {number(means['last_bound_update'], 3)} "
                f"| {number(means['last_tolerance'])} | {number(means['penalty_left'], 2)} | {number(means['last_mmd2'])} |"
            )
    lines.append(f"\nMeans over the configuration's seeds; each {reference_variant} row is over the same seeds. "
                 "Updates bound: the share of updates whose step the constraint decided (constrained or recovery). "
                 "Penalty weight left: lambda at the last update over lambda at the first (lambda_0).")  # fmt: skip
    return "\n".join(lines) + "\n"


def write_selection(
    records: list[dict[str, Any]],
    references: list[dict[str, Any]],
    out: Path,
    reference_out: Path,
    reference_variant: str = "default",
    into: Path | None = None,
) -> None:
    """Write ``ranking.md`` / ``ranking.json`` and ``mechanisms.md`` / ``mechanisms.json`` into ``into`` (default
    ``out``, the grid whose runs ``records`` are)."""
    into = into or out
    rows = ranking(records, references, reference_variant)
    (into / "ranking.json").write_text(json.dumps(rows, indent=1) + "\n")
    (into / "ranking.md").write_text(ranking_table(rows, reference_variant))
    entries = mechanisms(records, references, out, reference_out, reference_variant)
    (into / "mechanisms.json").write_text(json.dumps(entries, indent=1) + "\n")
    (into / "mechanisms.md").write_text(mechanisms_table(entries, reference_variant))
