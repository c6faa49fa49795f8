"""The paper's ablations from a grid of the ablation presets: demo amount and quality (Sec. 5.3, Fig. 3), a fixed
tolerance and its annealing (Sec. 5.4, Fig. 4).

``write_ablations`` (part of ``benchmark report``) writes ``ablations.md`` / ``ablations.json`` and one
``ablations_<task>.png`` when the grid holds runs of the presets ``tolerance``, ``annealing``, ``amount`` or
``quality`` (``benchmark run --preset``), which it recognises by the variant names they give their runs. Per preset
and task: every seed's final return at every setting with the mean and std over seeds, and the paper's finding
beside a measurement that can support or contradict it. The paper's figures carry no numbers, so its findings are
stated as the orderings they claim:

- tolerance: with a large d_0 the constraint never binds and the demos do nothing; a too small d_0 lowers the
  final return. Here: each d_0's step cases (plain TRPO, constrained, recovery, no reward) per run.
- annealing: annealed runs (epsilon > 0) end above the fixed ones (epsilon = 0), and the epsilons > 0 end at about
  the same level. Here: P(annealed > fixed) per d_0, and the tolerance growth (1 + epsilon)^updates.
- amount and quality: ours ends above Pre-train and POfD at every setting. Here: at how many settings ours has the
  highest mean, and rliable's probability of improvement of ours over each, the settings taken as tasks.
"""

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.paper import METHOD_NAMES
from sb3_softconstraint.tools.benchmark.records import OURS, evaluations_path, improvement_interval, rounded, update_summary

#: the variant names ``build_specs`` gives each preset's runs, and the settings they carry
PRESET_VARIANTS = {
    "tolerance": re.compile(r"d0=(?P<d0>[^,]+)"),
    "annealing": re.compile(r"d0=(?P<d0>[^,]+),eps=(?P<eps>[^,]+)"),
    "amount": re.compile(r"amount=(?P<pairs>[^,]+)"),
    "quality": re.compile(r"quality=(?P<expert_share>[^,]+)"),
}

#: one preset's runs on one task: ``settings[setting][algo][seed]`` is a run's record
Settings = dict[tuple[float, ...], dict[str, dict[int, dict[str, Any]]]]

#: the paper's finding per preset, in the orderings it claims (Sec. 5.3 and 5.4)
PAPER_FINDINGS = {
    "tolerance": "a large d_0 leaves the demos without effect (the constraint never binds); a too small d_0 lowers "
    "the final return (Fig. 4 left, learning curves)",
    "annealing": "with either d_0, the annealed runs (epsilon > 0) end above the fixed one (epsilon = 0), and the "
    "three epsilons > 0 end at about the same level (Fig. 4 right, learning curves)",
    "amount": "ours ends above Pre-train and POfD at every amount, the gap growing with the amount; every method "
    "gains from more pairs up to a point, ours loses least with fewer (Fig. 3 left)",
    "quality": "every method gains from a larger share of expert pairs; ours ends above Pre-train and POfD at every "
    "share, 1.0 included (Fig. 3 right)",
}

#: the paper's figure of each preset
PAPER_FIGURES = {"tolerance": "Fig. 4 left", "annealing": "Fig. 4 right", "amount": "Fig. 3 left", "quality": "Fig. 3 right"}

#: what the setting of each preset is called in the tables
SETTING_NAMES = {"tolerance": "d_0", "annealing": "d_0, epsilon", "amount": "demo pairs", "quality": "expert share"}


#: the update cases of ours, in the order the tables give them
STEP_CASES = ("trpo", "constrained", "recovery", "no_reward")


def preset_setting(variant: str) -> tuple[str, tuple[float, ...]] | None:
    """The ablation preset a run's variant belongs to and its setting (``d0=0.1`` -> ``("tolerance", (0.1,))``), or
    None for a variant no preset makes."""
    for preset, pattern in PRESET_VARIANTS.items():
        match = pattern.fullmatch(variant)
        if match:
            try:
                return preset, tuple(float(value) for value in match.groups())
            except ValueError:
                return None
    return None


def _setting_text(setting: tuple[float, ...]) -> str:
    return ", ".join(f"{value:g}" for value in setting)


def _setting_order(preset: str, setting: tuple[float, ...]) -> tuple[float, ...]:
    # the paper's order: d_0 from large to small, epsilon, amount and share from small to large
    return (-setting[0], *setting[1:]) if preset in ("tolerance", "annealing") else setting


def _group(records: list[dict[str, Any]]) -> dict[tuple[str, int, str], Settings]:
    """``groups[(env, budget, preset)]``: the runs of each preset on each task."""
    groups: dict[tuple[str, int, str], Settings] = {}
    for record in records:
        found = preset_setting(record["variant"])
        if found is None:
            continue
        preset, setting = found
        runs = groups.setdefault((record["env"], int(record["budget"]), preset), {}).setdefault(setting, {})
        runs.setdefault(record["algo"], {})[int(record["seed"])] = record
    return groups


def _step_cases(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None) -> dict[str, Any] | None:
    """The update counts of ours' runs summed over the runs whose log is here, with their number."""
    cases: dict[str, int] = {}
    logs, updates, last_mmd2 = 0, 0, []
    for record in records:
        summary = update_summary(record, out, folders)
        if summary is None:
            continue
        logs += 1
        updates += summary["updates"]
        for case, count in summary["step_cases"].items():
            cases[case] = cases.get(case, 0) + count
        if summary["last_mmd2"] is not None:
            last_mmd2.append(summary["last_mmd2"])
    if not logs:
        return None
    return {"runs": logs, "updates": updates, "step_cases": cases,
            "last_mmd2_mean": float(np.mean(last_mmd2)) if last_mmd2 else None}  # fmt: skip


def _improvement(ours: list[list[float]], other: list[list[float]]) -> dict[str, Any] | None:
    """P(ours > other) over settings taken as tasks (the first common number of seeds of each), with its interval."""
    n_ours, n_other = min(map(len, ours), default=0), min(map(len, other), default=0)
    if not n_ours or not n_other:
        return None
    point, low, high = improvement_interval(
        np.array([values[:n_ours] for values in ours]).T, np.array([values[:n_other] for values in other]).T
    )
    return {"probability": point, "ci95": [low, high], "runs": [n_ours, n_other], "settings": len(ours)}


def ablation_summary(preset: str, settings: Settings, out: Path, folders: dict[str, Path] | None = None) -> dict[str, Any]:
    """One preset's runs on one task: per setting and method the seeds' final returns, and the measurement that goes
    beside the paper's finding (see the module's docstring)."""
    rows = []
    for setting in sorted(settings, key=lambda s: _setting_order(preset, s)):
        methods = {}
        for algo, by_seed in settings[setting].items():
            finals = {seed: float(by_seed[seed]["final_mean"]) for seed in sorted(by_seed)}
            values = np.array(list(finals.values()))
            methods[algo] = {"finals": finals, "mean": float(values.mean()), "std": float(values.std())}
        row: dict[str, Any] = {"setting": list(setting), "methods": methods}
        if preset in ("tolerance", "annealing") and OURS in settings[setting]:
            row["steps"] = _step_cases(list(settings[setting][OURS].values()), out, folders)
            if preset == "annealing" and row["steps"]:
                per_run = row["steps"]["updates"] / row["steps"]["runs"]
                row["tolerance_growth"] = float((1 + setting[1]) ** per_run)
        rows.append(row)
    summary: dict[str, Any] = {"preset": preset, "paper": PAPER_FINDINGS[preset], "rows": rows}
    if preset == "annealing":
        summary["annealed_vs_fixed"] = {}
        for d0 in sorted({row["setting"][0] for row in rows}, reverse=True):
            fixed = [list(r["methods"][OURS]["finals"].values()) for r in rows
                     if r["setting"] == [d0, 0.0] and OURS in r["methods"]]  # fmt: skip
            annealed = [v for r in rows if r["setting"][0] == d0 and r["setting"][1] > 0 and OURS in r["methods"]
                        for v in r["methods"][OURS]["finals"].values()]  # fmt: skip
            if fixed and annealed:
                # one task: every annealed run against every fixed run of this d_0
                summary["annealed_vs_fixed"][f"{d0:g}"] = _improvement([annealed], fixed)
    if preset in ("amount", "quality"):
        others = sorted({algo for row in rows for algo in row["methods"]} - {OURS})
        with_ours = [row for row in rows if OURS in row["methods"]]
        best = [row for row in with_ours if max(row["methods"], key=lambda algo: row["methods"][algo]["mean"]) == OURS]
        summary["ours_best"] = [len(best), len(with_ours)]
        summary["improvement"] = {}
        for algo in others:
            shared = [row for row in rows if OURS in row["methods"] and algo in row["methods"]]
            found = _improvement([list(row["methods"][OURS]["finals"].values()) for row in shared],
                                 [list(row["methods"][algo]["finals"].values()) for row in shared])  # fmt: skip
            if found:
                summary["improvement"][algo] = found
    return summary


def fixed_repeats(tolerance: Settings, annealing: Settings) -> list[dict[str, Any]]:
    """The annealing preset's epsilon = 0 runs beside the tolerance preset's runs of the same d_0 and seed: the same
    settings trained twice, so the pairs show whether a run repeats (bit for bit on one machine, if training is
    deterministic there)."""
    pairs = []
    for setting, methods in sorted(annealing.items()):
        d0, eps = setting
        if eps != 0 or (d0,) not in tolerance:
            continue
        fixed = tolerance[(d0,)].get(OURS, {})
        for seed, record in sorted(methods.get(OURS, {}).items()):
            if seed in fixed:
                pairs.append({"d0": d0, "seed": seed, "tolerance": float(fixed[seed]["final_mean"]),
                              "annealing": float(record["final_mean"])})  # fmt: skip
    return pairs


def _interval(entry: dict[str, Any]) -> str:
    return f"{entry['probability']:.2f} [{entry['ci95'][0]:.2f}, {entry['ci95'][1]:.2f}]"


def _section(env: str, budget: int, summary: dict[str, Any]) -> list[str]:
    preset, rows = summary["preset"], summary["rows"]
    algos = sorted({algo for row in rows for algo in row["methods"]}, key=lambda algo: (algo != OURS, algo))
    seeds = sorted({seed for row in rows for method in row["methods"].values() for seed in method["finals"]})
    lines = [f"### {env}, {budget:,} steps, {preset}", "", f"Paper: {summary['paper']}.", ""]
    name = SETTING_NAMES[preset]
    if preset in ("tolerance", "annealing"):
        extra = " | tolerance growth" if preset == "annealing" else ""
        lines += [
            f"| {name}{extra} | " + " | ".join(f"seed {seed}" for seed in seeds)
            + " | mean +- std (runs) | updates per run: TRPO / constrained / recovery / no reward | last MMD^2 |",
            "|---|" + ("---|" if extra else "") + "---|" * len(seeds) + "---|---|---|",
        ]  # fmt: skip
        for row in rows:
            ours = row["methods"].get(OURS)
            if ours is None:
                continue
            steps = row.get("steps")
            if steps:
                cases = " / ".join(f"{steps['step_cases'].get(case, 0) / steps['runs']:.3g}" for case in STEP_CASES)
                mmd2 = "-" if steps["last_mmd2_mean"] is None else f"{steps['last_mmd2_mean']:.3g}"
            else:
                cases, mmd2 = "-", "-"
            growth = f" | x{row['tolerance_growth']:.3f}" if "tolerance_growth" in row else (" | -" if extra else "")
            finals = " | ".join(rounded(ours["finals"][seed]) if seed in ours["finals"] else "-" for seed in seeds)
            lines.append(
                f"| {_setting_text(tuple(row['setting']))}{growth} | {finals} | {rounded(ours['mean'])} +- "
                f"{rounded(ours['std'])} ({len(ours['finals'])}) | {cases} | {mmd2} |"
            )
        for d0, entry in summary.get("annealed_vs_fixed", {}).items():
            lines += ["", f"d_0 = {d0}: P(annealed > fixed) = {_interval(entry)} ({entry['runs'][0]} annealed runs, "
                      f"{entry['runs'][1]} fixed)."]  # fmt: skip
        repeats = summary.get("repeats")
        if repeats:
            same = sum(1 for pair in repeats if pair["tolerance"] == pair["annealing"])
            largest = max(abs(pair["tolerance"] - pair["annealing"]) for pair in repeats)
            lines += ["", f"The epsilon = 0 runs repeat the tolerance preset's runs of the same d_0 and seed: {same} of "
                      f"{len(repeats)} pairs end at the same final return, the largest difference is "
                      f"{rounded(largest)}."]  # fmt: skip
    else:
        lines += [
            f"| {name} | " + " | ".join(METHOD_NAMES.get(algo, algo) for algo in algos) + " | highest mean |",
            "|---|" + "---|" * len(algos) + "---|",
        ]
        for row in rows:
            cells = []
            for algo in algos:
                method = row["methods"].get(algo)
                cells.append("-" if method is None else
                             f"{rounded(method['mean'])} +- {rounded(method['std'])} ({len(method['finals'])})")  # fmt: skip
            best = max(row["methods"], key=lambda algo: row["methods"][algo]["mean"])
            lines.append(f"| {_setting_text(tuple(row['setting']))} | " + " | ".join(cells)
                         + f" | {METHOD_NAMES.get(best, best).split(' (')[0]} |")  # fmt: skip
        best, total = summary["ours_best"]
        lines += ["", f"Ours has the highest mean at {best} of the {total} settings it has run."]
        for algo, entry in summary["improvement"].items():
            lines.append(
                f"P(ours > {METHOD_NAMES.get(algo, algo)}) over the {entry['settings']} settings taken as tasks: "
                f"{_interval(entry)} ({entry['runs'][0]} and {entry['runs'][1]} runs per setting)."
            )
    return lines + [""]


def _plot(env: str, budget: int, summaries: list[dict[str, Any]], runs_of: dict[str, Settings], out: Path,
          folders: dict[str, Path] | None) -> None:  # fmt: skip
    """``ablations_<env>.png``: final return against the setting (amount, quality; the paper's Fig. 3) and mean
    learning curves per setting of ours (tolerance, annealing; the paper's Fig. 4), one panel per preset."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(summaries), figsize=(5.5 * len(summaries), 4.2), squeeze=False)
    for axis, summary in zip(axes[0], summaries, strict=True):
        preset, rows = summary["preset"], summary["rows"]
        if preset in ("amount", "quality"):
            for algo in sorted({algo for row in rows for algo in row["methods"]}):
                points = [(row["setting"][0], row["methods"][algo]) for row in rows if algo in row["methods"]]
                axis.errorbar([x for x, _ in points], [m["mean"] for _, m in points], yerr=[m["std"] for _, m in points],
                              marker="o", capsize=3, label=METHOD_NAMES.get(algo, algo).split(" (")[0])  # fmt: skip
            if preset == "amount":
                axis.set_xscale("log")
            axis.set(xlabel=SETTING_NAMES[preset], ylabel="final return (dense)")
        else:
            for row in rows:
                runs = []
                for record in runs_of[preset][tuple(row["setting"])].get(OURS, {}).values():
                    _, path = evaluations_path(record, out, folders)
                    if path.exists():
                        data = np.load(path)
                        runs.append((data["timesteps"], data["results"].mean(axis=1)))
                if not runs:
                    continue
                length = min(len(steps) for steps, _ in runs)
                mean = np.mean([values[:length] for _, values in runs], axis=0)
                axis.plot(runs[0][0][:length], mean, label=f"{SETTING_NAMES[preset]} = "
                          f"{_setting_text(tuple(row['setting']))} ({len(runs)})")  # fmt: skip
            axis.set(xlabel="environment steps", ylabel="evaluation return (dense)")
        axis.set_title(f"{preset} (paper {PAPER_FIGURES[preset]})", fontsize=10)
        if axis.get_legend_handles_labels()[0]:  # no curve where no run's evaluations are on this machine
            axis.legend(fontsize=7)
    figure.suptitle(f"{env}, {budget:,} steps: the paper's ablations (mean over seeds)", fontsize=10)
    figure.tight_layout()
    figure.savefig(out / f"ablations_{env}.png", dpi=100)
    plt.close(figure)


def write_ablations(records: list[dict[str, Any]], out: Path, folders: dict[str, Path] | None = None) -> None:
    """``ablations.md`` / ``ablations.json`` and ``ablations_<env>.png`` from the runs of the ablation presets (see
    the module's docstring); ``folders[run_id]`` is a run's folder where it is not ``<out>/runs/<run id>``. Nothing is
    written when no run belongs to a preset."""
    groups = _group(records)
    if not groups:
        return
    result, lines, by_task = [], [], {}
    presets = list(PRESET_VARIANTS)
    for (env, budget, preset), settings in sorted(groups.items(), key=lambda item: (*item[0][:2], presets.index(item[0][2]))):
        summary = ablation_summary(preset, settings, out, folders)
        if preset == "annealing" and (env, budget, "tolerance") in groups:
            summary["repeats"] = fixed_repeats(groups[env, budget, "tolerance"], settings)
        result.append({"env": env, "budget": budget, **summary})
        lines += _section(env, budget, summary)
        by_task.setdefault((env, budget), []).append((summary, preset, settings))
    (out / "ablations.json").write_text(json.dumps(result, indent=2) + "\n")
    head = ("Final returns (50 episodes of the dense reward) of the ablation presets' runs, each beside the paper's "
            "finding (its figures give no numbers). A seed's column is that run; `-`: not finished.")  # fmt: skip
    (out / "ablations.md").write_text("\n".join([head, "", *lines]))
    for (env, budget), entries in by_task.items():
        _plot(env, budget, [summary for summary, _, _ in entries], {preset: settings for _, preset, settings in entries},
              out, folders)  # fmt: skip
