"""Queue Phase B (README.md): Table 1 again for every method whose defaults Phase A changed, from its choice.

    python results/table1_phase_b/enqueue.py          # checks the shipped defaults, then queues the runs
    python results/table1_phase_b/enqueue.py --dry    # only prints the commands

Reads ``results/softcon_variants_1m/choice.json`` (``next_round.py choice``). Refuses to queue a method whose shipped
defaults (its class's signature, overridden by its ``hyperparams/<algo>.yml`` entry for the task) are not what Phase A
chose: the runs take no ``--params``, so they must train with the defaults a user gets. Run from the repository
root, with the package installed from the commit that ships the new defaults.
"""

import inspect
import json
import subprocess
import sys
from pathlib import Path

import yaml

from sb3_softconstraint import paper, shipped
from sb3_softconstraint.zoo.registration import ALGORITHMS

ROOT = Path(__file__).resolve().parents[2]
OUT = "results/table1_phase_b"
CHOICE = ROOT / "results" / "softcon_variants_1m" / "choice.json"
#: the protocol of results/table1_protocol: 1M steps, MountainCar 100k; 5 seeds; the quick task first
BUDGETS = {"MountainCarContinuous-v0": 100_000}
TASKS = ["MountainCarContinuous-v0", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "InvertedDoublePendulum-v5",
         "Ant-v5"]  # fmt: skip
SEEDS = [0, 1, 2, 3, 4]


def shipped_value(algo: str, env: str, key: str):
    entry = yaml.safe_load(shipped.hyperparams_file(algo).read_text()).get(env, {})
    if key in entry:
        return entry[key]
    parameter = inspect.signature(ALGORITHMS[algo].__init__).parameters.get(key)
    if parameter is None:
        raise SystemExit(f"{algo} has no parameter {key!r}")
    return parameter.default


def commands() -> list[list[str]]:
    if not CHOICE.exists():
        raise SystemExit(f"{CHOICE.relative_to(ROOT)} is missing: finish Phase A and run next_round.py choice first")
    changed = [row for row in json.loads(CHOICE.read_text()) if row["changes"]]
    if not changed:
        raise SystemExit("Phase A changed no method's defaults: Phase B has nothing to rerun")
    wrong = [f"{row['algo']} on {env}: {key} is {shipped_value(row['algo'], env, key)!r}, Phase A chose {value!r}"
             for row in changed for env in TASKS for key, value in row["params"].items()
             if shipped_value(row["algo"], env, key) != value]  # fmt: skip
    if wrong:
        raise SystemExit("the shipped defaults are not Phase A's choice:\n  " + "\n  ".join(wrong))
    assert set(TASKS) == set(paper.DEMO_RETURNS)
    return [["sb3-softcon", "benchmark", "run", "--algos", row["algo"], "--envs", env,
             "--seeds", *map(str, SEEDS), "--budget", str(BUDGETS.get(env, 1_000_000)),
             "--out", OUT, "--storage", f"sqlite:///{OUT}/grid.db", "--workers", "0"]
            for env in TASKS for row in changed]  # fmt: skip


def main() -> None:
    for command in commands():
        print(" ".join(command), flush=True)
        if "--dry" not in sys.argv:
            subprocess.run(command, check=True, cwd=ROOT)


if __name__ == "__main__":
    main()
