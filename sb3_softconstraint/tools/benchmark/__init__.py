"""Benchmark harness: the paper's Table 1 and ablations, run through rl-zoo3 and reported beside the paper.

    # run (resumable: finished runs are skipped, interrupted ones restart), then aggregate
    sb3-softcon benchmark run --envs InvertedDoublePendulum-v5 --seeds 0 1 2 --budget 500000 --workers 2 --out results/pilot
    sb3-softcon benchmark report --out results/pilot
    # an ablation preset instead of Table 1's methods
    sb3-softcon benchmark run --preset tolerance --envs HalfCheetah-v5 --seeds 0 --out results/ablation
    # inside a fixed time window: start nothing after 120 minutes, let the runs in progress finish
    sb3-softcon benchmark run --envs Hopper-v5 --budget 1000000 --no-start-after 120 --out results/h
    # keep the tables quoted in the docs equal to the results they quote
    sb3-softcon benchmark tables --check

:mod:`~sb3_softconstraint.tools.benchmark.run` runs the grid, :mod:`~sb3_softconstraint.tools.benchmark.report`
aggregates it.
"""

import argparse

from sb3_softconstraint.paper import TABLE1_ALGOS
from sb3_softconstraint.tools.benchmark import report, run
from sb3_softconstraint.zoo.registration import ALGORITHMS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run", help="run (algorithm x task x seed), resumable")
    run_parser.add_argument("--preset", choices=["table1", "amount", "quality", "tolerance", "annealing"], default="table1")
    run_parser.add_argument("--algos", nargs="+", default=TABLE1_ALGOS, choices=sorted([*ALGORITHMS, "ppo", "trpo"]))
    run_parser.add_argument("--envs", nargs="+", default=["InvertedDoublePendulum-v5", "Hopper-v5"])
    run_parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    run_parser.add_argument("--budget", type=int, default=500_000, help="environment steps per run")
    run_parser.add_argument(
        "--params", nargs="*", default=[], help="hyperparameter overrides key:value for every run (a variant of its own)"
    )
    run_parser.add_argument("--variant", default=None, help="name of the --params variant (default: the overrides joined)")
    run_parser.add_argument("--workers", type=int, default=2, help="training processes at a time (one core each)")
    run_parser.add_argument("--eval-freq", type=int, default=0, help="zoo evaluation period (default: budget / 20)")
    run_parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per periodic evaluation")
    run_parser.add_argument("--final-episodes", type=int, default=50, help="episodes of the final evaluation")
    run_parser.add_argument(
        "--max-runs", type=int, default=None, help="train at most N runs in this invocation (finished ones are not counted)"
    )
    run_parser.add_argument(
        "--no-start-after", type=float, default=None, metavar="MINUTES",
        help="start no run once MINUTES have passed since this invocation began; runs already training finish",
    )  # fmt: skip
    run_parser.add_argument("--out", default="results/benchmark")
    report_parser = commands.add_parser("report", help="aggregate finished runs into tables, IQM and curves")
    report_parser.add_argument("--out", default="results/benchmark")
    tables_parser = commands.add_parser(
        "tables", help="refill the result tables of Markdown pages (default: README.md and docs/) from the seeds.md they quote"
    )
    tables_parser.add_argument("files", nargs="*", help="Markdown files (default: README.md and docs/**/*.md here)")
    tables_parser.add_argument("--check", action="store_true", help="only fail if a table differs")
    args = parser.parse_args(argv)
    {"run": run.run, "report": report.report, "tables": report.tables}[args.command](args)


if __name__ == "__main__":
    main()
