"""``sb3-softcon <command>``: one console script for every entry point, as rl-zoo3 has ``rl_zoo3 <command>``.

    sb3-softcon quickstart                          # SoftConstraintTRPO on a shipped task, 20k steps
    sb3-softcon train --algo softcon --env Hopper-v5 # rl-zoo3's train with our algorithms and hyperparameters
    sb3-softcon benchmark run --envs Hopper-v5 --seeds 0 1 2 --out results/hopper
    sb3-softcon <command> --help

Each command is also ``python -m`` its module of :data:`COMMANDS` (e.g. ``python -m sb3_softconstraint.zoo.train``).
"""

import importlib
import sys

#: command -> (module, what it does); each module has ``main()`` reading ``sys.argv[1:]``
COMMANDS: dict[str, tuple[str, str]] = {
    "quickstart": ("sb3_softconstraint.tools.quickstart", "train SoftConstraintTRPO on a shipped task and evaluate it"),
    "train": ("sb3_softconstraint.zoo.train", "rl-zoo3's train (and -optimize) with our algorithms registered"),
    "enjoy": ("sb3_softconstraint.zoo.enjoy", "rl-zoo3's enjoy, printing the tasks' dense returns"),
    "record-video": ("sb3_softconstraint.zoo.record_video", "rl-zoo3's record_video (headless: MUJOCO_GL=egl)"),
    "plots": ("sb3_softconstraint.zoo.plots", "rl-zoo3's plot scripts, saving figures to files"),
    "benchmark": (
        "sb3_softconstraint.tools.benchmark",
        "the paper's Table 1 and ablations: run, worker, status, report, tables",
    ),
    "experts": ("sb3_softconstraint.tools.experts", "train PPO demonstrators and record demonstrations"),
    "calibrate": ("sb3_softconstraint.tools.calibrate", "random and PPO returns under the sparse thresholds"),
    "throughput": ("sb3_softconstraint.tools.throughput", "env steps per second against sb3-contrib's TRPO"),
    "diagnostics": ("sb3_softconstraint.tools.diagnostics", "plot and summarise the per-update logs of a run"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"  {name:<{width}}  {summary}" for name, (_, summary) in COMMANDS.items()]
    return "usage: sb3-softcon <command> [arguments]\n\ncommands:\n" + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        raise SystemExit(0 if argv else 2)
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"sb3-softcon: unknown command {command!r}\n\n{usage()}", end="", file=sys.stderr)
        raise SystemExit(2)
    module = importlib.import_module(COMMANDS[command][0])
    # The zoo launchers read sys.argv themselves (rl-zoo3's parsers do): hand every command its own argv.
    sys.argv = [f"sb3-softcon {command}", *rest]
    module.main()


if __name__ == "__main__":
    main()
