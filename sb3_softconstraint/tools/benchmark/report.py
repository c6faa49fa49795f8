"""Reporting a benchmark grid: tables beside the paper's Table 1, rliable's IQM, learning curves.

``report`` writes ``runs.csv`` (every run), ``table.md`` (mean +- std over seeds per method and task,
the paper's Table 1 beside it, steps/s per method), ``seeds.md`` (every seed), ``iqm.md`` / ``iqm.json``
(rliable's IQM with 95% stratified-bootstrap intervals of returns normalised as (R - random) / (demo - random)),
``improvement.md`` / ``improvement.json`` (rliable's probability that ours beats each other method, per task and over
the tasks), ``order.md`` / ``order.json`` (the methods' order here and in the paper, Kendall's tau), ``diagnostics.md`` /
``diagnostics.json`` (what the updates of ours did, from each run's log), ``peaks.md`` / ``peaks.json``
(each run's best in-training evaluation beside its final return), ``distance.md`` / ``distance.json`` (how far the
batches of the methods that log MMD^2 ended from the demos) and one learning-curve PNG per task from the zoo's
``evaluations.npz``; for the runs of the ablation presets, ``ablations.md`` / ``ablations.json`` and their figure
(:mod:`~sb3_softconstraint.tools.benchmark.ablations`). ``compare`` sets the runs of a grid's variants beside a
reference grid's runs of the same seeds. ``tables`` keeps the result tables quoted in the docs equal to the
``seeds.md`` they come from. The runs' records and the statistics over them come from
:mod:`~sb3_softconstraint.tools.benchmark.records`, below this module and the ablations alike.
"""

import argparse
import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.paper import DEMO_RETURNS as PAPER_DEMO_RETURN
from sb3_softconstraint.paper import METHOD_NAMES
from sb3_softconstraint.paper import TABLE1 as PAPER_TABLE1
from sb3_softconstraint.tools.benchmark.ablations import write_ablations
from sb3_softconstraint.tools.benchmark.records import (
    OURS,
    demo_returns,
    evaluations_path,
    improvement_interval,
    iqm_intervals,
    load_records,
    normalised,
    random_returns,
    rounded,
    run_folder,
    run_log,
    update_summary,
)


def write_table(records: list[dict[str, Any]], out: Path) -> None:
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["env"], record["variant"], record["algo"], record["budget"]), []).append(record)
    demos = demo_returns()
    lines = [
        "| task | budget | variant | method | seeds | ours: mean +- std | paper Table 1 | steps/s (wall) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (env, variant, algo, budget), group in sorted(groups.items()):
        finals = [record["final_mean"] for record in group]
        paper = PAPER_TABLE1.get(algo, {}).get(env) if variant == "default" else None
        paper_text = f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else "-"
        speed = np.mean([record["steps_per_s"] for record in group])
        lines.append(
            f"| {env} | {budget:,} | {variant} | {METHOD_NAMES.get(algo, algo)} | {len(group)} | "
            f"{np.mean(finals):.2f} +- {np.std(finals):.2f} | {paper_text} | {speed:.0f} |"
        )
    shown = [f"{env} {demos[env]:.2f} / {PAPER_DEMO_RETURN[env]:.2f}" for env in sorted(demos) if env in PAPER_DEMO_RETURN]
    lines += ["", "Demo returns (ours / paper): " + ", ".join(shown)]
    (out / "table.md").write_text("\n".join(lines) + "\n")


def write_seed_table(records: list[dict[str, Any]], out: Path) -> None:
    """``seeds.md``: every run's final return by seed per task, budget and variant (best mean first), with the IQM of
    the demo-normalised return on that task alone."""
    groups: dict[tuple[str, int, str], dict[str, dict[int, float]]] = {}
    for record in records:
        key = (record["env"], record["budget"], record["variant"])
        groups.setdefault(key, {}).setdefault(record["algo"], {})[int(record["seed"])] = float(record["final_mean"])
    randoms, demos = random_returns(), demo_returns()
    lines = []
    for (env, budget, variant), methods in sorted(groups.items()):
        seeds = sorted({seed for finals in methods.values() for seed in finals})
        iqm: dict[str, tuple[float, float, float]] = {}
        if env in demos:  # this task alone, normalised as in iqm.md
            iqm = iqm_intervals({algo: normalised(np.array([list(finals.values())]).T, env, demos, randoms)
                                 for algo, finals in sorted(methods.items())})  # fmt: skip
        lines += [f"### {env}, {budget:,} steps, {variant}", ""]
        head = " | ".join(f"seed {seed}" for seed in seeds)
        lines.append(f"| method | {head} | mean +- std (runs) | IQM [95% CI] | paper Table 1 |")
        lines.append("|---|" + "---|" * len(seeds) + "---|---|---|")
        for algo, finals in sorted(methods.items(), key=lambda item: -np.mean(list(item[1].values()))):
            values = np.array(list(finals.values()))
            paper = PAPER_TABLE1.get(algo, {}).get(env) if variant == "default" else None
            cells = " | ".join(rounded(finals[seed]) if seed in finals else "-" for seed in seeds)
            interval = f"{iqm[algo][0]:.2f} [{iqm[algo][1]:.2f}, {iqm[algo][2]:.2f}]" if algo in iqm else "-"
            lines.append(
                f"| {METHOD_NAMES.get(algo, algo)} | {cells} | {rounded(values.mean())} +- {rounded(values.std())} "
                f"({len(values)}) | {interval} | {f'{paper[0]:.2f} +- {paper[1]:.2f}' if paper else '-'} |"
            )
        lines.append("")
    (out / "seeds.md").write_text("\n".join(lines))


def write_iqm(records: list[dict[str, Any]], out: Path) -> None:
    """rliable's IQM with 95% stratified-bootstrap intervals, returns normalised by the demo (and random) return."""
    randoms, demos = random_returns(), demo_returns()
    table1 = [record for record in records if record["variant"] == "default" and record["env"] in demos]
    envs = sorted({record["env"] for record in table1})
    scores: dict[str, np.ndarray] = {}
    for algo in sorted({record["algo"] for record in table1}):
        per_env = []
        for env in envs:
            finals = [r["final_mean"] for r in table1 if r["algo"] == algo and r["env"] == env]
            per_env.append([normalised(value, env, demos, randoms) for value in finals])
        n_seeds = min(len(values) for values in per_env)
        if n_seeds == 0:
            continue
        scores[algo] = np.array([values[:n_seeds] for values in per_env]).T  # (runs, tasks)
    if not scores:
        return
    estimates = iqm_intervals(scores)
    result = {algo: {"iqm": estimates[algo][0], "ci95": list(estimates[algo][1:]), "runs_per_task": int(scores[algo].shape[0])}
              for algo in scores}  # fmt: skip
    (out / "iqm.json").write_text(json.dumps({"tasks": envs, "normalisation": "(R - random) / (demo - random)",
                                              "methods": result}, indent=2) + "\n")  # fmt: skip
    lines = ["| method | IQM of normalised return | 95% CI | runs per task |", "|---|---|---|---|"]
    for algo, value in sorted(result.items(), key=lambda item: -item[1]["iqm"]):
        low, high = value["ci95"]
        name, runs = METHOD_NAMES.get(algo, algo), value["runs_per_task"]
        lines.append(f"| {name} | {value['iqm']:.3f} | [{low:.3f}, {high:.3f}] | {runs} |")
    lines.append(f"\nTasks: {', '.join(envs)}; normalisation (R - random) / (demo - random).")
    (out / "iqm.md").write_text("\n".join(lines) + "\n")


def _grouped_finals(records: list[dict[str, Any]], variant: str = "default") -> dict[str, dict[tuple[str, int], list[float]]]:
    """``finals[algo][(env, budget)]``: the final returns of ``variant``'s runs, in seed order."""
    finals: dict[str, dict[tuple[str, int], list[float]]] = {}
    for record in sorted(records, key=lambda record: int(record["seed"])):
        if record["variant"] == variant:
            task = (record["env"], int(record["budget"]))
            finals.setdefault(record["algo"], {}).setdefault(task, []).append(float(record["final_mean"]))
    return finals


def write_improvement(records: list[dict[str, Any]], out: Path) -> None:
    """``improvement.md`` / ``improvement.json``: the probability that ours beats each other method of the grid's
    default variant, on each task and over the tasks both ran (with the same number of runs on each: the first
    seeds), with 95% intervals. Nothing is written without ours and one other method."""
    finals = _grouped_finals(records)
    if OURS not in finals or len(finals) < 2:
        return
    tasks = sorted({task for per_task in finals.values() for task in per_task})
    result: dict[str, dict[str, Any]] = {}
    for algo in sorted(set(finals) - {OURS}):
        shared = [task for task in tasks if task in finals[algo] and task in finals[OURS]]
        if not shared:
            continue
        entry: dict[str, Any] = {"tasks": {}}
        for env, budget in shared:
            ours, other = np.array([finals[OURS][env, budget]]).T, np.array([finals[algo][env, budget]]).T
            point, low, high = improvement_interval(ours, other)
            entry["tasks"][f"{env}/{budget}"] = {"probability": point, "ci95": [low, high],
                                                 "runs": [len(ours), len(other)]}  # fmt: skip
        n_ours = min(len(finals[OURS][task]) for task in shared)
        n_other = min(len(finals[algo][task]) for task in shared)
        ours = np.array([finals[OURS][task][:n_ours] for task in shared]).T
        other = np.array([finals[algo][task][:n_other] for task in shared]).T
        point, low, high = improvement_interval(ours, other)
        entry["all"] = {"probability": point, "ci95": [low, high], "runs": [n_ours, n_other],
                        "tasks": [f"{env}/{budget}" for env, budget in shared]}  # fmt: skip
        result[algo] = entry
    if not result:
        return
    (out / "improvement.json").write_text(json.dumps({"ours": OURS, "methods": result}, indent=2) + "\n")
    labels = [f"{env}/{budget}" for env, budget in tasks]
    lines = [
        f"P(ours > method): the probability that a run of {METHOD_NAMES.get(OURS, OURS)} ends above a run of the method "
        "(rliable's probability of improvement; 0.5 is a tie), with 95% stratified-bootstrap intervals.",
        "",
        "| method | " + " | ".join(f"{env}, {budget:,}" for env, budget in tasks) + " | all tasks |",
        "|---|" + "---|" * len(tasks) + "---|",
    ]

    def cell(value: dict[str, Any] | None) -> str:
        return f"{value['probability']:.2f} [{value['ci95'][0]:.2f}, {value['ci95'][1]:.2f}]" if value else "-"

    for algo, entry in sorted(result.items(), key=lambda item: item[1]["all"]["probability"]):
        cells = " | ".join(cell(entry["tasks"].get(label)) for label in labels)
        lines.append(f"| {METHOD_NAMES.get(algo, algo)} | {cells} | {cell(entry['all'])} |")
    (out / "improvement.md").write_text("\n".join(lines) + "\n")


def kendall_tau(first: list[float], second: list[float]) -> float:
    """Kendall's tau-a of two scorings of the same items: (concordant - discordant pairs) / all pairs."""
    pairs = [(i, j) for i in range(len(first)) for j in range(i + 1, len(first))]
    if not pairs:
        return float("nan")
    signs = [np.sign(first[i] - first[j]) * np.sign(second[i] - second[j]) for i, j in pairs]
    return float(np.sum(signs) / len(pairs))


def write_order(records: list[dict[str, Any]], out: Path) -> None:
    """``order.md`` / ``order.json``: per task, the methods the paper's Table 1 reports ordered by their mean final
    return here and in the paper, the rank of ours in each and Kendall's tau between the two orders. Nothing is
    written for a task with fewer than two such methods."""
    finals = _grouped_finals(records)
    tasks = sorted({task for per_task in finals.values() for task in per_task})
    result = []
    for env, budget in tasks:
        algos = [algo for algo in finals if (env, budget) in finals[algo] and env in PAPER_TABLE1.get(algo, {})]
        if len(algos) < 2:
            continue
        here = {algo: float(np.mean(finals[algo][env, budget])) for algo in algos}
        paper = {algo: PAPER_TABLE1[algo][env][0] for algo in algos}
        order_here = sorted(algos, key=lambda algo: -here[algo])
        order_paper = sorted(algos, key=lambda algo: -paper[algo])
        runs = [len(finals[algo][env, budget]) for algo in algos]
        result.append({
            "env": env, "budget": budget, "runs": [min(runs), max(runs)], "here": order_here, "paper": order_paper,
            "ours_rank": [order_here.index(OURS) + 1, order_paper.index(OURS) + 1] if OURS in algos else None,
            "kendall_tau": kendall_tau([here[algo] for algo in algos], [paper[algo] for algo in algos]),
        })  # fmt: skip
    if not result:
        return
    (out / "order.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "The methods ordered by mean final return, here and in the paper's Table 1 (the methods both report), the "
        "rank of ours in each, and Kendall's tau between the two orders (1: the same order, -1: reversed).",
        "",
        "| task | steps | runs per method | order here | order in the paper | ours: rank here / paper | Kendall's tau |",
        "|---|---|---|---|---|---|---|",
    ]

    def names(order: list[str]) -> str:
        return " > ".join(METHOD_NAMES.get(algo, algo).split(" (")[0] for algo in order)

    for entry in result:
        low, high = entry["runs"]
        rank = f"{entry['ours_rank'][0]} / {entry['ours_rank'][1]} of {len(entry['here'])}" if entry["ours_rank"] else "-"
        lines.append(
            f"| {entry['env']} | {entry['budget']:,} | {low if low == high else f'{low}-{high}'} | {names(entry['here'])} | "
            f"{names(entry['paper'])} | {rank} | {entry['kendall_tau']:.2f} |"
        )
    (out / "order.md").write_text("\n".join(lines) + "\n")


def write_diagnostics(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None = None) -> None:
    """``diagnostics.md`` / ``diagnostics.json``: for each run of ours (the default variant) whose folder holds its
    log, what its updates did (``sb3-softcon diagnostics --summary``): how many took the plain TRPO step,
    the constrained step, the recovery step or found no reward in the batch, how often the MMD^2 constraint was
    active at the step's optimum, and the batch's MMD^2 against the demos at the first and last update beside the
    tolerance at the end. Nothing is written when no such run exists."""
    result = []
    for record in sorted(records, key=lambda r: (r["env"], int(r["budget"]), int(r["seed"]))):
        if record["algo"] != OURS or record["variant"] != "default":
            continue
        summary = update_summary(record, out, folders)
        if summary is None:
            continue
        log = Path(summary["log"])
        summary["log"] = str(log.relative_to(out)) if log.is_relative_to(out) else log.name
        result.append({"env": record["env"], "budget": int(record["budget"]), "seed": int(record["seed"]),
                       "final_mean": float(record["final_mean"]), **summary})  # fmt: skip
    if not result:
        return
    (out / "diagnostics.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "What the updates of ours did (`sb3-softcon diagnostics --summary` of each run's log): how many took "
        "the plain TRPO step (no point of the trust region violates the linearised MMD^2 constraint), the "
        "constrained step (the constraint cuts the trust region; its optimum may still be the TRPO step), the "
        "recovery step (no point of the trust region satisfies the constraint) and the no-reward rule's step (a "
        "batch without sparse reward); the share of the updates with the constraint active at the optimum "
        "(nu > 0); the batch's MMD^2 against the demos at the first and the last update, and the tolerance d_k at "
        "the end.",
        "",
        "| task | steps | seed | return | updates | TRPO | constrained | recovery | no reward | constraint active "
        "| MMD^2 first / last | d_k at end |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def number(value: float | None, digits: int = 3) -> str:
        return "-" if value is None else f"{value:.{digits}g}"

    for entry in result:
        cases = entry["step_cases"]
        active = entry["constraint_active_fraction"]
        lines.append(
            f"| {entry['env']} | {entry['budget']:,} | {entry['seed']} | {entry['final_mean']:.0f} | {entry['updates']} | "
            + " | ".join(str(cases.get(case, 0)) for case in ("trpo", "constrained", "recovery", "no_reward"))
            + f" | {'-' if active is None else f'{100 * active:.0f}%'} | {number(entry['first_mmd2'])} / "
            f"{number(entry['last_mmd2'])} | {number(entry['last_tolerance'])} |"
        )
    (out / "diagnostics.md").write_text("\n".join(lines) + "\n")


def paired_runs(
    records: list[dict[str, Any]], references: list[dict[str, Any]], reference_variant: str = "default"
) -> dict[tuple[str, int, str, str], list[tuple[int, float, float]]]:
    """``pairs[(env, budget, algo, variant)]``: (seed, reference return, variant return) for each seed that a variant
    of ``records`` and ``reference_variant`` of ``references`` both ran (same method, task and budget)."""
    reference = {(r["algo"], r["env"], int(r["budget"]), int(r["seed"])): float(r["final_mean"])
                 for r in references if r["variant"] == reference_variant}  # fmt: skip
    pairs: dict[tuple[str, int, str, str], list[tuple[int, float, float]]] = {}
    for record in records:
        key = (record["algo"], record["env"], int(record["budget"]), int(record["seed"]))
        if key in reference and not (record["variant"] == reference_variant and records is references):
            group = pairs.setdefault((record["env"], int(record["budget"]), record["algo"], record["variant"]), [])
            group.append((key[3], reference[key], float(record["final_mean"])))
    return {key: sorted(group) for key, group in sorted(pairs.items())}


def paired_table(pairs: dict[tuple[str, int, str, str], list[tuple[int, float, float]]], reference_variant: str) -> str:
    """Markdown of :func:`paired_runs`: both means, the paired difference (variant - reference) and how many seeds the
    variant raised."""
    lines = [
        f"| task | budget | method | variant | seeds | {reference_variant}: mean +- std | variant: mean +- std "
        "| paired difference: mean +- std | seeds raised | per seed (variant - reference) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (env, budget, algo, variant), group in pairs.items():
        base, new = np.array([pair[1] for pair in group]), np.array([pair[2] for pair in group])
        difference = new - base
        per_seed = ", ".join(f"s{seed}: {rounded(value - ref)}" for seed, ref, value in group)
        lines.append(
            f"| {env} | {budget:,} | {METHOD_NAMES.get(algo, algo)} | {variant} | {len(group)} "
            f"| {rounded(base.mean())} +- {rounded(base.std())} | {rounded(new.mean())} +- {rounded(new.std())} "
            f"| {rounded(difference.mean())} +- {rounded(difference.std())} | {int((difference > 0).sum())} of {len(group)} "
            f"| {per_seed} |"
        )
    return "\n".join(lines) + "\n"


def compare(args: argparse.Namespace) -> None:
    """Write ``--output`` (default ``paired.md``) into ``--into`` (default ``--out``): the variants of ``--out`` against
    ``--reference``'s runs (default: ``--out`` itself), then the configurations' ranking over ``--envs`` (default:
    every task of ``--out``) and what their updates did
    (:func:`~sb3_softconstraint.tools.benchmark.selection.write_selection`); ``--seeds`` keeps only those seeds."""
    from sb3_softconstraint.tools.benchmark.selection import write_selection

    out = Path(args.out)
    records = load_records(out)
    if args.seeds is not None:
        found = sorted({int(record["seed"]) for record in records})
        records = [record for record in records if int(record["seed"]) in args.seeds]
        if not records:
            raise SystemExit(f"no finished run under {out / 'runs'} has seed {' or '.join(map(str, args.seeds))}; "
                             f"the finished runs have seeds {', '.join(map(str, found))}")  # fmt: skip
    if not records:
        raise SystemExit(f"no finished runs under {out / 'runs'}")
    reference_out = Path(args.reference) if args.reference else out
    own = reference_out.resolve() == out.resolve()  # a grid's own default runs are the reference
    references = records if own else load_records(reference_out)
    pairs = paired_runs(records, references, args.reference_variant)
    if not pairs:
        raise SystemExit(f"no run under {out / 'runs'} has a run of variant {args.reference_variant!r} with the same method, "
                         f"task, budget and seed under {reference_out / 'runs'}: name the reference grid "
                         "with --reference and its variant with --reference-variant")  # fmt: skip
    into = Path(args.into) if args.into else out
    into.mkdir(parents=True, exist_ok=True)
    path = into / args.output
    path.write_text(paired_table(pairs, args.reference_variant))
    envs = args.envs or sorted({record["env"] for record in records})
    write_selection(records, None if own else references, envs, out, reference_out, into, args.reference_variant)
    print(path.read_text())
    print((into / "ranking.md").read_text())


def write_curves(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None = None) -> None:
    """One PNG per task from the runs' ``evaluations.npz``; ``folders[run_id]`` is a run's folder where it is not
    ``<out>/runs/<run id>``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for env in sorted({record["env"] for record in records}):
        figure, axis = plt.subplots(figsize=(7, 4.5))
        series: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for record in records:
            if record["env"] != env:
                continue
            spec, path = evaluations_path(record, out, folders)
            if path.exists():
                data = np.load(path)
                label = METHOD_NAMES.get(spec.algo, spec.algo) + ("" if spec.variant == "default" else f" [{spec.variant}]")
                series.setdefault(label, []).append((data["timesteps"], data["results"].mean(axis=1)))
        for label, runs in sorted(series.items()):
            length = min(len(steps) for steps, _ in runs)
            steps = runs[0][0][:length]
            values = np.array([returns[:length] for _, returns in runs])
            axis.plot(steps, values.mean(axis=0), label=f"{label} ({len(runs)})")
            if len(runs) > 1:
                axis.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.15)
        if env in PAPER_DEMO_RETURN:
            axis.axhline(PAPER_DEMO_RETURN[env], color="grey", linestyle="--", linewidth=1, label="paper's demo return")
        axis.set(title=f"{env} (sparse reward; dense evaluation return)", xlabel="environment steps", ylabel="return")
        axis.legend(fontsize=7)
        figure.tight_layout()
        figure.savefig(out / f"curves_{env}.png", dpi=110)
        plt.close(figure)


def _by_method(entries: list[dict[str, Any]]) -> dict[tuple[str, int, str], list[dict[str, Any]]]:
    """Per-run entries grouped by (task, budget, algorithm), in their order."""
    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for entry in entries:
        groups.setdefault((entry["env"], entry["budget"], entry["algo"]), []).append(entry)
    return groups


def write_peaks(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None = None) -> None:
    """``peaks.md`` / ``peaks.json``: per task and method of the default variant, the best in-training evaluation
    of each run (the zoo's ``evaluations.npz``: mean over its episodes, and the step it came at) beside the final
    policy's return, so that a method that reaches a level and falls back is told from one that never reaches it,
    and the mean episode length at that evaluation and at the last one, so that on a task that terminates a policy
    that falls early is told from one that stands still. Runs without ``evaluations.npz`` are left out; nothing is
    written when none has one."""
    result = []
    for record in sorted(records, key=lambda r: (r["env"], int(r["budget"]), r["algo"], int(r["seed"]))):
        if record["variant"] != "default":
            continue
        spec, path = evaluations_path(record, out, folders)
        if not path.exists():
            continue
        data = np.load(path)
        curve = data["results"].mean(axis=1)
        lengths = data["ep_lengths"].mean(axis=1)
        best = int(np.argmax(curve))
        result.append({"env": spec.env, "budget": int(spec.budget), "algo": spec.algo, "seed": int(spec.seed),
                       "final_mean": float(record["final_mean"]), "best_eval": float(curve[best]),
                       "best_step": int(data["timesteps"][best]), "eval_episodes": int(data["results"].shape[1]),
                       "best_length": float(lengths[best]), "last_length": float(lengths[-1])})  # fmt: skip
    if not result:
        return
    (out / "peaks.json").write_text(json.dumps(result, indent=2) + "\n")
    episodes = sorted({entry["eval_episodes"] for entry in result})
    lines = [
        "The best in-training evaluation of each run (the zoo's periodic evaluation, mean over "
        f"{' or '.join(map(str, episodes))} episodes of the dense reward, with the step it came at) beside the final "
        "policy's return (50 episodes): a method whose best lies well above its final return reached that level and "
        "did not keep it. The best is the largest of a run's noisy estimates, so it lies above the level the policy "
        "held at that step. The episode lengths are those of the best and of the last in-training evaluation, "
        "averaged over the runs.",
        "",
        "| task | steps | method | best in training, mean (runs) | final, mean | best (step) per seed "
        "| episode length at best / last |",
        "|---|---|---|---|---|---|---|",
    ]
    groups = _by_method(result)
    best = {key: float(np.mean([run["best_eval"] for run in runs])) for key, runs in groups.items()}
    for key in sorted(groups, key=lambda key: (key[:2], -best[key])):
        env, budget, algo = key
        runs = groups[key]
        seeds = ", ".join(f"s{r['seed']}: {r['best_eval']:.0f} ({r['best_step'] / 1000:.0f}k)" for r in runs)
        final = np.mean([run["final_mean"] for run in runs])
        length = " / ".join(f"{np.mean([run[f'{when}_length'] for run in runs]):.0f}" for when in ("best", "last"))
        lines.append(
            f"| {env} | {budget:,} | {METHOD_NAMES.get(algo, algo)} | {best[key]:.0f} ({len(runs)}) | {final:.0f} | {seeds} "
            f"| {length} |"
        )
    (out / "peaks.md").write_text("\n".join(lines) + "\n")


def write_distance(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None = None) -> None:
    """``distance.md`` / ``distance.json``: per task and method of the default variant, how far the policy's batches
    ended from the demonstrations, for the methods that log it (``train/mmd2`` in the run's log: ours,
    Penalty, Penalty + Ann., MMD-IL): the batch MMD^2 against the demos averaged over the last tenth of the updates
    beside the final return, with the kernel bandwidth the runs measured it with (MMD^2 values compare only under
    one bandwidth). Nothing is written when no run logs it."""
    from sb3_softconstraint.tools.diagnostics import read_updates

    result = []
    for record in sorted(records, key=lambda r: (r["env"], int(r["budget"]), r["algo"], int(r["seed"]))):
        if record["variant"] != "default":
            continue
        log = run_log(record, out, folders)
        updates = read_updates(log) if log else []
        if not updates:
            continue
        tail = updates[-max(1, len(updates) // 10) :]
        bandwidths = sorted({float(row["train/kernel_bandwidth"]) for row in tail if row.get("train/kernel_bandwidth")})
        result.append({"env": record["env"], "budget": int(record["budget"]), "algo": record["algo"],
                       "seed": int(record["seed"]), "final_mean": float(record["final_mean"]),
                       "last_mmd2": float(np.mean([float(row["train/mmd2"]) for row in tail])),
                       "last_updates": len(tail), "kernel_bandwidth": bandwidths})  # fmt: skip
    if not result:
        return
    (out / "distance.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "How far each method's policy ended from the demonstrations: the batch MMD^2 against the demos (logged at each "
        "update by the methods that use it), averaged over the last tenth of a run's updates, beside the final "
        "return (50 episodes); the kernel bandwidth is the one the runs measured the MMD^2 with. Ordered by the "
        "distance.",
        "",
        "| task | steps | method | MMD^2 at the end, mean (runs) | final, mean | MMD^2 at the end per seed | bandwidth |",
        "|---|---|---|---|---|---|---|",
    ]
    groups = _by_method(result)
    distance = {key: float(np.mean([run["last_mmd2"] for run in runs])) for key, runs in groups.items()}
    for key in sorted(groups, key=lambda key: (key[:2], distance[key])):
        env, budget, algo = key
        runs = groups[key]
        seeds = ", ".join(f"s{run['seed']}: {run['last_mmd2']:.3g}" for run in runs)
        final = np.mean([run["final_mean"] for run in runs])
        bandwidths = ", ".join(f"{value:.3g}" for value in sorted({b for run in runs for b in run["kernel_bandwidth"]})) or "-"
        lines.append(
            f"| {env} | {budget:,} | {METHOD_NAMES.get(algo, algo)} | {distance[key]:.3g} ({len(runs)}) | {final:.0f} "
            f"| {seeds} | {bandwidths} |"
        )
    (out / "distance.md").write_text("\n".join(lines) + "\n")


def storage_records(url: str, study: str) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """The finished runs of a grid's study and the folders their workers recorded (those this machine can read)."""
    from sb3_softconstraint.tools.benchmark.grid import Grid

    grid = Grid(url, study)
    finished = [state.trial for state in grid.run_states().values() if state.state.name == "COMPLETE"]
    folders = {trial.user_attrs["run_id"]: Path(trial.user_attrs["folder"]) for trial in finished
               if "folder" in trial.user_attrs and Path(trial.user_attrs["folder"]).is_dir()}  # fmt: skip
    return grid.records(), folders


def kept_records(records: list[dict[str, Any]], keep_from: Path) -> list[dict[str, Any]]:
    """The finished runs of ``keep_from`` whose method has no run in ``records``: the methods a rerun left as they
    were keep their runs."""
    rerun = {record["algo"] for record in records}
    kept = [record for record in load_records(keep_from) if record["algo"] not in rerun]
    if not kept:
        raise SystemExit(f"--keep-from {keep_from}: no finished run there of a method other than "
                         f"{', '.join(sorted(rerun))}")  # fmt: skip
    return kept


def report(args: argparse.Namespace) -> None:
    """Write the report into ``--out`` from its ``runs/*/final_eval.json``, or with ``--storage`` from the study: its
    finished trials' records, and for the curves the run folders the workers recorded or, where this machine cannot
    read those, ``<out>/runs/<run id>/`` (copy the workers' ``runs/`` there). ``--seeds`` keeps only the runs of
    those seeds and ``--into`` writes the report to another folder (the runs are still read from ``--out``): a
    snapshot over a fixed set of seeds, e.g. a balanced one while further seeds train. ``--keep-from`` adds another
    grid's runs of the methods that ``--out`` has none of (:func:`kept_records`)."""
    out = Path(args.out)
    storage = getattr(args, "storage", None)
    if storage:
        records, folders = storage_records(storage, args.study)
    else:
        records, folders = load_records(out), {}
    if not records:
        raise SystemExit(f"no finished runs in study {args.study!r}" if storage else f"no finished runs under {out / 'runs'}")
    folders = {record["run_id"]: run_folder(record["run_id"], out, folders) for record in records}
    records = [record | {"grid": ""} for record in records]
    keep_from = getattr(args, "keep_from", None)
    if keep_from:
        kept = [record | {"grid": str(keep_from)} for record in kept_records(records, Path(keep_from))]
        records = [*records, *kept]
        folders |= {record["run_id"]: Path(keep_from) / "runs" / record["run_id"] for record in kept}
    seeds = getattr(args, "seeds", None)
    if seeds is not None:
        found = sorted({record["seed"] for record in records})
        records = [record for record in records if record["seed"] in seeds]
        if not records:
            raise SystemExit(
                f"no finished run has seed {' or '.join(map(str, seeds))}; the finished runs have seeds "
                f"{', '.join(map(str, found))}: pass some of those to --seeds"
            )
    out = Path(getattr(args, "into", None) or out)
    out.mkdir(parents=True, exist_ok=True)
    columns = ["run_id", "algo", "env", "variant", "seed", "budget", "final_mean", "final_std", "final_episodes",
               "steps_per_s", "train_wall_s", "mujoco", "grid"]  # fmt: skip
    with open(out / "runs.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        # the MuJoCo version a run trained under (empty for runs finished before final_eval.json kept versions) and
        # the grid a kept run was read from (--keep-from; empty for the report's own runs)
        writer.writerows({**record, "mujoco": record.get("versions", {}).get("mujoco", "")} for record in records)
    write_table(records, out)
    write_seed_table(records, out)
    write_iqm(records, out)
    write_improvement(records, out)
    write_order(records, out)
    write_diagnostics(records, out, folders)
    write_peaks(records, out, folders)
    write_distance(records, out, folders)
    write_curves(records, out, folders)
    write_ablations(records, out, folders)
    print((out / "table.md").read_text())


#: a block of a Markdown page kept equal to one section of a results folder's seeds.md (``benchmark tables``);
#: PATH is relative to the page's folder
TABLE_BLOCK = re.compile(r"(<!-- seeds: (?P<path>\S+) :: (?P<heading>[^>]+?) -->\n)(?P<body>.*?)(<!-- /seeds -->)", re.S)


def seed_sections(path: Path) -> dict[str, str]:
    """Each ``### <heading>`` of a seeds.md with the table under it."""
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: run `sb3-softcon benchmark report --out {path.parent}` first")
    return {
        block.split("\n", 1)[0].strip(): block.split("\n", 1)[1].strip() + "\n" for block in path.read_text().split("### ")[1:]
    }


def seed_table_section(path: Path, heading: str) -> str:
    """The table under ``### <heading>`` in a seeds.md."""
    sections = seed_sections(path)
    if heading not in sections:
        raise KeyError(f"{path} has no section {heading!r}; it has: {', '.join(sections)}")
    return sections[heading]


def sync_tables(text: str, root: Path) -> str:
    """``text`` with every ``<!-- seeds: PATH :: HEADING -->`` ... ``<!-- /seeds -->`` block refilled from PATH."""
    return TABLE_BLOCK.sub(
        lambda m: m.group(1) + seed_table_section(root / m.group("path"), m.group("heading")) + m.group(5), text
    )


#: a summary row quoting one method of a results folder:
#: ``| task | steps | mean +- std (runs) | IQM [CI] | k of n | paper | `results/FOLDER` |``
SUMMARY_ROW = re.compile(
    r"^\| (?P<task>[^|]+?) \| (?P<steps>[^|]+?) \| [^|]+ \| [^|]+ \| \d+ of \d+ \| (?P<paper>[^|]+?) \| "
    r"`results/(?P<folder>[^`/]+)` \|$",
    re.M,
)


def _method_rows(seeds: Path, task: str) -> list[list[str]]:
    """The method rows, in seeds.md's (mean-ranked) order, of the section of ``seeds`` whose heading names ``task``."""
    for heading, body in seed_sections(seeds).items():
        if heading.split(",")[0].strip() == task:
            lines = [line for line in body.splitlines() if line.startswith("| ") and not line.startswith("| method ")]
            return [[cell.strip() for cell in line.strip().strip("|").split("|")] for line in lines]
    raise KeyError(f"{seeds} has no section for {task}")


def sync_summary_rows(text: str, results: Path) -> str:
    """``text`` with every summary row refilled from ``results/<folder>/seeds.md``: the method is the one whose paper
    value the row quotes (unique per task), its mean, IQM and rank by mean are taken from its row there."""

    def refill(match: re.Match) -> str:
        rows = _method_rows(results / match.group("folder") / "seeds.md", match.group("task"))
        found = [(rank, row) for rank, row in enumerate(rows, 1) if row[-1] == match.group("paper") and row[-1] != "-"]
        if len(found) != 1:
            raise KeyError(f"no single method of {match.group('task')} in results/{match.group('folder')}/seeds.md "
                           f"has the paper value {match.group('paper')!r}: fix the row or the folder")  # fmt: skip
        rank, row = found[0]
        cells = [match.group("task"), match.group("steps"), row[-3], row[-2], f"{rank} of {len(rows)}", row[-1]]
        return "| " + " | ".join(cells) + f" | `results/{match.group('folder')}` |"

    return SUMMARY_ROW.sub(refill, text)


def pages_with_tables(files: list[str]) -> list[Path]:
    """The given Markdown files, or README.md and every page under docs/ of the working directory."""
    if files:
        return [Path(file) for file in files]
    return [path for path in [Path("README.md"), *sorted(Path("docs").rglob("*.md"))] if path.is_file()]


def tables(args: argparse.Namespace) -> None:
    pages = pages_with_tables(args.files)
    if not pages:
        raise SystemExit("no Markdown pages found: run from the checkout's top folder or name the files")
    stale = []
    for path in pages:
        text = path.read_text()
        synced = sync_summary_rows(sync_tables(text, path.parent), Path("results"))
        if synced == text:
            continue
        if args.check:
            stale.append(str(path))
        else:
            path.write_text(synced)
            print(f"{path}: {len(TABLE_BLOCK.findall(text))} result tables refreshed")
    if stale:
        raise SystemExit(f"result tables differ from the seeds.md they quote in: {', '.join(stale)}; "
                         "run `sb3-softcon benchmark tables`")  # fmt: skip
