"""Running a benchmark grid: (algorithm x task x seed x variant) runs through rl-zoo3, resumable, N processes at once.

``run`` specifies the grid (:func:`build_specs`: Table 1's methods or an ablation preset), enqueues it into an Optuna
study (:mod:`~sb3_softconstraint.tools.benchmark.grid`; ``<out>/grid.db`` without ``--storage``) and, with
``--workers N``, works it off with N local workers (:mod:`~sb3_softconstraint.tools.benchmark.worker`), the same loop
``benchmark worker`` runs on other machines; each run trains and is evaluated as
:mod:`~sb3_softconstraint.tools.benchmark.execution` says.
"""

import argparse
import json
import os
import re
import shlex
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sb3_softconstraint.shipped import shipped_demos
from sb3_softconstraint.tools.benchmark.execution import write_atomically
from sb3_softconstraint.tools.benchmark.grid import Grid, storage_url
from sb3_softconstraint.tools.benchmark.spec import RunSpec
from sb3_softconstraint.tools.benchmark.worker import StartWindow, work

__all__ = ["build_specs", "derived_demos", "run"]


# ---------------------------------------------------------------------------- presets


def derived_demos(out: Path, env: str, kind: str, value: float, seed: int) -> Path:
    """A demo file for an ablation: ``amount`` subsamples imperfect_many, ``quality`` mixes expert into it."""
    from sb3_softconstraint.common.demos import Demonstrations

    path = out / "demos" / env / f"{kind}_{value:g}_seed{seed}.npz"
    if path.exists():
        return path
    many = Demonstrations.load(shipped_demos(env, "imperfect_many"))
    if kind == "amount":
        demos = many.subsample(int(value), seed=seed)
    else:
        expert = Demonstrations.load(shipped_demos(env, "expert"))
        demos = many.mix(expert, ratio=value, seed=seed, n_pairs=min(len(many), len(expert)))
    path.parent.mkdir(parents=True, exist_ok=True)
    demos.save(path)
    return path


#: characters a variant may have: it is part of every run folder's name
_VARIANT_NAME = re.compile(r"[A-Za-z0-9._=,:+-]+")


def build_specs(args: argparse.Namespace) -> list[RunSpec]:
    specs: list[RunSpec] = []
    for env in args.envs:
        for seed in args.seeds:
            if args.preset == "table1":
                overrides = dict(item.split(":", 1) for item in args.params)
                variant = args.variant or ",".join(f"{k}={v}" for k, v in overrides.items()) or "default"
                if not _VARIANT_NAME.fullmatch(variant):
                    raise ValueError(f"variant {variant!r} names run folders: use --variant NAME (letters, digits, ._=,:+-)")
                parsed = {key: _literal(value) for key, value in overrides.items()}
                specs += [RunSpec(algo, env, seed, args.budget, variant, parsed) for algo in args.algos]
            elif args.preset == "tolerance":
                # Paper Sec. 5.4: fixed tolerance (no annealing), on the paper's raw MMD^2 scale.
                for d0 in (1.0, 0.1, 1e-3, 1e-6):
                    params = {"tolerance": d0, "tolerance_scale": "absolute", "tolerance_growth": 0.0}
                    specs.append(RunSpec("softcon", env, seed, args.budget, f"d0={d0:g}", params))
            elif args.preset == "annealing":
                # Paper Sec. 5.4, "Fixed vs. Annealing": the two not-too-large d_0 (absolute scale) x epsilon.
                for d0 in (1e-3, 1e-6):
                    for eps in (0.0, 2e-3, 1e-3, 1e-6):
                        params = {"tolerance": d0, "tolerance_scale": "absolute", "tolerance_growth": eps}
                        specs.append(RunSpec("softcon", env, seed, args.budget, f"d0={d0:g},eps={eps:g}", params))
            elif args.preset in ("amount", "quality"):
                values = (50, 100, 500, 1000, 2000, 5000) if args.preset == "amount" else (0.0, 0.25, 0.5, 0.75, 1.0)
                for value in values:
                    demos = derived_demos(Path(args.out), env, args.preset, value, seed)
                    for algo in ("softcon", "pretrain", "pofd"):  # the methods of paper Fig. 3
                        specs.append(RunSpec(algo, env, seed, args.budget, f"{args.preset}={value:g}", {"demos": str(demos)}))
    return specs


def _literal(text: str) -> Any:
    """A ``--params`` value: a Python literal when it parses as one, else the string itself."""
    import ast

    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _record_invocation(out: Path, specs: list[RunSpec], command: str) -> None:
    """Add this invocation to the folder's ``specs.json`` and ``command.txt`` without dropping earlier ones, so a
    later subset invocation (``--seeds 1 --algos ppo``) into the same folder leaves the full grid on record."""
    known = json.loads((out / "specs.json").read_text()) if (out / "specs.json").exists() else []
    ids = {RunSpec(**entry).run_id for entry in known}
    known += [asdict(spec) for spec in specs if spec.run_id not in ids]
    write_atomically(out / "specs.json", json.dumps(known, indent=2) + "\n")
    commands = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
    if command not in commands:
        write_atomically(out / "command.txt", "\n".join([*commands, command]) + "\n")


def run(args: argparse.Namespace) -> None:
    """Enqueue the grid (once per run: a run already in the study is not added again) and, with workers, run it."""
    if args.max_runs is not None and args.max_runs < 0:
        raise ValueError(f"--max-runs {args.max_runs}: give 0 or more runs")
    out = Path(args.out)
    specs = build_specs(args)
    workers = args.workers if args.workers is not None else (0 if args.storage else 2)
    out.mkdir(parents=True, exist_ok=True)
    grid = Grid(storage_url(args), args.study, create=True, heartbeat_interval=args.heartbeat_interval,
                grace_period=args.grace_period, max_retry=args.max_retry)  # fmt: skip
    command = shlex.join(["sb3-softcon", "benchmark", *sys.argv[1:]])
    if args.storage:  # the study is the record every machine sees: every coordinating command on it
        commands = grid.study.user_attrs.get("commands", [])
        if command not in commands:
            grid.study.set_user_attr("commands", [*commands, command])
    # and the folder, which is what gets committed (a database is not), with paths under here made relative
    _record_invocation(out, specs, command.replace(f"{Path.cwd()}{os.sep}", ""))
    protocol = {"eval_freq": args.eval_freq or max(args.budget // 20, 1), "eval_episodes": args.eval_episodes,
                "final_episodes": args.final_episodes}  # fmt: skip
    queued = grid.enqueue(specs, protocol, retry_failed=args.retry_failed)
    print(f"{len(queued)} runs queued in {grid.study_name!r}; {len(specs) - len(queued)} of this grid were there already",
          flush=True)  # fmt: skip
    if workers:
        work(grid, out, workers, StartWindow(args.max_runs, args.no_start_after))
