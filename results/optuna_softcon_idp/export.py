"""Export an Optuna study of ``train -optimize``: every trial to CSV, and the best trial as benchmark ``--params``.

    python results/optuna_softcon_idp/export.py --storage sqlite:///runs/optuna_idp/softcon_idp_50k.db \
        --study softcon_idp_50k --out results/optuna_softcon_idp

writes ``trials.csv`` (state, final value, each intermediate evaluation, sampled parameters), ``best.json`` (the
best complete trial: sampled and constructor parameters) and ``best_params.txt`` (``key:value`` words for
``sb3-softcon benchmark run --params``; the converted values, which the zoo would build).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import optuna

from sb3_softconstraint.zoo.samplers import convert_params


def _param_word(key: str, value: object) -> str:
    if key == "policy_kwargs":  # the zoo evaluates this string; classes are written as nn.<name>
        arch, activation = value["net_arch"], value["activation_fn"].__name__
        return f"policy_kwargs:dict(net_arch={arch!r},activation_fn=nn.{activation})".replace(" ", "")
    return f"{key}:{value!r}".replace(" ", "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--storage", required=True)
    parser.add_argument("--study", required=True)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    study = optuna.load_study(study_name=args.study, storage=args.storage)
    trials = study.get_trials(deepcopy=False)
    names = sorted({name for trial in trials for name in trial.params})
    steps = sorted({step for trial in trials for step in trial.intermediate_values})
    with open(out / "trials.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["number", "state", "value", *(f"eval_{step}" for step in steps), *names])
        for trial in trials:
            writer.writerow(
                [trial.number, trial.state.name, trial.value]
                + [trial.intermediate_values.get(step) for step in steps]
                + [trial.params.get(name) for name in names]
            )
    best = study.best_trial
    converted = convert_params(best.params)
    (out / "best.json").write_text(
        json.dumps(
            dict(
                study=args.study,
                number=best.number,
                value=best.value,
                sampled=best.params,
                constructor={k: (repr(v) if k == "policy_kwargs" else v) for k, v in converted.items()},
            ),
            indent=2,
        )  # fmt: skip
        + "\n"
    )
    (out / "best_params.txt").write_text(" ".join(_param_word(k, v) for k, v in sorted(converted.items())) + "\n")
    states = [trial.state.name for trial in trials]
    print(f"{len(trials)} trials ({states.count('COMPLETE')} complete, {states.count('PRUNED')} pruned); "
          f"best #{best.number}: {best.value:.1f}")  # fmt: skip
    print((out / "best_params.txt").read_text(), end="")


if __name__ == "__main__":
    main()
