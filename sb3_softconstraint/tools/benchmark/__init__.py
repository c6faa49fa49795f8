"""Benchmark harness: the paper's Table 1 and ablations, run through rl-zoo3 and reported beside the paper.

    # run (resumable: finished runs are skipped, interrupted ones restart), then aggregate
    sb3-softcon benchmark run --envs InvertedDoublePendulum-v5 --seeds 0 1 2 --budget 500000 --workers 2 --out results/pilot
    sb3-softcon benchmark report --out results/pilot
    # the same over seeds 0-2 only, into a folder of its own (a balanced snapshot while more seeds train)
    sb3-softcon benchmark report --out results/pilot --seeds 0 1 2 --into results/pilot/seeds_0-2
    # an ablation preset instead of Table 1's methods
    sb3-softcon benchmark run --preset tolerance --envs HalfCheetah-v5 --seeds 0 --out results/ablation
    # inside a fixed time window: start nothing after 120 minutes, let the runs in progress finish
    sb3-softcon benchmark run --envs Hopper-v5 --budget 1000000 --no-start-after 120 --out results/h
    # keep the tables quoted in the docs equal to the results they quote
    sb3-softcon benchmark tables --check
    # what the final policies' dense returns are made of (needs the runs' models on this machine)
    sb3-softcon benchmark components --out results/pilot --envs Hopper-v5
    # many machines: one database holds the queue; enqueue once, start workers anywhere, report from the database
    sb3-softcon benchmark run --envs Hopper-v5 --seeds 0 1 2 --storage postgresql+psycopg2://user@db/bench --study t1
    sb3-softcon benchmark worker --storage postgresql+psycopg2://user@db/bench --study t1 --out runs_here
    sb3-softcon benchmark status --storage postgresql+psycopg2://user@db/bench --study t1
    sb3-softcon benchmark report --storage postgresql+psycopg2://user@db/bench --study t1 --out results/t1

Without ``--storage`` the grid's queue is ``<out>/grid.db`` (SQLite): one machine runs the same program as many.
:mod:`~sb3_softconstraint.tools.benchmark.run` specifies and enqueues the grid,
:mod:`~sb3_softconstraint.tools.benchmark.spec` says what a run is and where its files go,
:mod:`~sb3_softconstraint.tools.benchmark.execution` trains and evaluates one run,
:mod:`~sb3_softconstraint.tools.benchmark.grid` is the queue (an Optuna study),
:mod:`~sb3_softconstraint.tools.benchmark.worker` works it off, :mod:`~sb3_softconstraint.tools.benchmark.status`
says where it stands, :mod:`~sb3_softconstraint.tools.benchmark.report` aggregates it (the ablation presets' runs
in :mod:`~sb3_softconstraint.tools.benchmark.ablations`, beside the paper's Fig. 3 and 4) and
:mod:`~sb3_softconstraint.tools.benchmark.components` splits the final returns into the task's reward terms.
"""

import argparse

from sb3_softconstraint.paper import TABLE1_ALGOS
from sb3_softconstraint.tools.benchmark import components, grid, prediction, report, run, status, worker
from sb3_softconstraint.zoo.registration import ALGORITHMS


def _grid_options(parser: argparse.ArgumentParser, storage_required: bool = False, heartbeat: bool = False) -> None:
    where = "the grid's database (SQLAlchemy URL, e.g. postgresql+psycopg2://user@host/db)"
    if storage_required:
        parser.add_argument("--storage", required=True, help=where)
    else:
        parser.add_argument("--storage", default=None, help=f"{where}; default: {grid.LOCAL_DATABASE} (SQLite) in --out")
    parser.add_argument("--study", default=grid.DEFAULT_STUDY, help="the grid's study in the database")
    if heartbeat:
        parser.add_argument("--heartbeat-interval", type=int, default=grid.HEARTBEAT_INTERVAL_S, metavar="SECONDS",
                            help="a training run's worker beats its heartbeat this often")  # fmt: skip
        parser.add_argument("--grace-period", type=int, default=grid.GRACE_PERIOD_S, metavar="SECONDS",
                            help="a run whose heartbeat is older is taken as its worker's death and queued again")  # fmt: skip
        parser.add_argument("--max-retry", type=int, default=grid.MAX_RETRY,
                            help="queue a dead worker's run again at most this often")  # fmt: skip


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
    run_parser.add_argument(
        "--workers", type=int, default=None,
        help="training processes at a time here (one core each); default 2, or 0 with --storage (only enqueue)",
    )  # fmt: skip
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
    run_parser.add_argument("--out", default="results/benchmark", help="run folders (and grid.db without --storage)")
    run_parser.add_argument("--retry-failed", action="store_true", help="queue again the runs whose every attempt failed")
    _grid_options(run_parser, heartbeat=True)
    worker_parser = commands.add_parser("worker", help="claim queued runs of a grid's database and train them")
    _grid_options(worker_parser, storage_required=True, heartbeat=True)
    worker_parser.add_argument("--out", default="results/benchmark", help="where this worker's run folders go")
    worker_parser.add_argument("--workers", type=int, default=1, help="runs at a time in this worker (one core each)")
    worker_parser.add_argument("--max-runs", type=int, default=None, help="train at most N runs")
    worker_parser.add_argument("--until", type=float, default=None, metavar="MINUTES",
                               help="start no run once MINUTES have passed; the run in progress finishes")  # fmt: skip
    worker_parser.add_argument("--no-wait", action="store_true",
                               help="stop once nothing waits, not waiting for running runs that could come back")  # fmt: skip
    status_parser = commands.add_parser("status", help="done / running / waiting / failed runs and an estimated finish")
    _grid_options(status_parser)
    status_parser.add_argument("--out", default="results/benchmark", help="the single-machine grid (without --storage)")
    report_parser = commands.add_parser("report", help="aggregate finished runs into tables, IQM and curves")
    report_parser.add_argument("--out", default="results/benchmark", help="the grid's folder; with --storage, the report's")
    _grid_options(report_parser)
    report_parser.add_argument("--seeds", nargs="+", type=int, default=None,
                               help="only the runs of these seeds (default: every finished run)")  # fmt: skip
    report_parser.add_argument("--keep-from", default=None, metavar="GRID",
                               help="also report the runs of this grid's methods that --out has no run of (a rerun of "
                                    "some methods beside the kept runs of the others)")  # fmt: skip
    report_parser.add_argument("--into", default=None, metavar="FOLDER",
                               help="write the report here (default: --out); runs come from --out or --storage")  # fmt: skip
    compare_parser = commands.add_parser(
        "compare",
        help="each variant of a grid against a reference grid, paired by seed (writes paired.md, ranking.md, mechanisms.md)",
    )
    compare_parser.add_argument("--out", default="results/benchmark", help="the grid whose variants are compared")
    compare_parser.add_argument("--reference", default=None, help="the reference grid's folder (default: --out)")
    compare_parser.add_argument("--reference-variant", default="default", help="the reference runs' variant")
    compare_parser.add_argument("--output", default="paired.md", help="the paired table's file name")
    compare_parser.add_argument("--seeds", nargs="+", type=int, default=None,
                                help="only the runs of these seeds (default: every finished run)")  # fmt: skip
    compare_parser.add_argument("--envs", nargs="+", default=None,
                                help="the tasks ranking.md scores on (default: every task of --out)")  # fmt: skip
    compare_parser.add_argument("--into", default=None, metavar="FOLDER",
                                help="write the tables here (default: --out)")  # fmt: skip
    tables_parser = commands.add_parser(
        "tables", help="refill the result tables of Markdown pages (default: README.md and docs/) from the seeds.md they quote"
    )
    tables_parser.add_argument("files", nargs="*", help="Markdown files (default: README.md and docs/**/*.md here)")
    tables_parser.add_argument("--check", action="store_true", help="only fail if a table differs")
    components_parser = commands.add_parser(
        "components", help="the reward terms of the final policies' dense returns (writes components.md)"
    )
    components_parser.add_argument("--out", default="results/benchmark", help="the grid's folder")
    components_parser.add_argument("--envs", nargs="+", default=None, help="only these tasks (default: every task)")
    components_parser.add_argument("--episodes", type=int, default=10, help="deterministic episodes per run")
    prediction_parser = commands.add_parser(
        "prediction", help="how well b.x predicts the next batch's MMD^2, per method and task (writes prediction.md)"
    )
    prediction_parser.add_argument("--out", default="results/benchmark", help="the grid's folder")
    prediction_parser.add_argument("--algos", nargs="+", default=None, help="only these methods (default: every MMD method)")
    prediction_parser.add_argument("--into", default=None, metavar="FOLDER", help="write the tables here (default: --out)")
    args = parser.parse_args(argv)
    commands_run = {"run": run.run, "worker": worker.worker, "status": status.status, "report": report.report,
                    "compare": report.compare, "tables": report.tables, "components": components.components,
                    "prediction": prediction.prediction}  # fmt: skip
    commands_run[args.command](args)


if __name__ == "__main__":
    main()
