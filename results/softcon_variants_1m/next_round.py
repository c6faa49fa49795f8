"""Write the queue of Phase A's next round (README.md, "Rounds") from the committed rankings, as a shell script.

    python results/softcon_variants_1m/next_round.py 2    # writes round2.sh: seeds 1, 2 of each method's two best
    python results/softcon_variants_1m/next_round.py 3    # writes round3.sh: each method's best combination
    bash results/softcon_variants_1m/round2.sh            # queues it (then run the worker as in README.md)
    python results/softcon_variants_1m/next_round.py choice  # writes choice.md/json: each method's Phase B default

Round 2 reads round 1's ranking (``round1/ranking.json``, seed 0, both tasks); round 3 reads the ranking over
every seed (``ranking.json``) for each method's best configuration on seeds 0-2 and round 1's for the mechanisms of
another kind that raised the seed-0 score above the default's. Refuses to write a round whose inputs are not all
there. The choice reads the ranking over every seed once round 3 has finished. A configuration's parameters are read
from its committed runs' ``final_eval.json``.
"""

import json
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ENVS = ("HalfCheetah-v5", "Hopper-v5")
SEEDS = {2: (1, 2), 3: (0, 1, 2)}
#: per method, what kind of mechanism each configuration is: a combination takes one of each kind at most
KINDS = {
    "softcon": {"growth=3e-3": "rate", "growth=1e-2": "rate", "step_growth=3e-6": "rate", "release=demos": "trigger",
                "checked": "check", "mean_actions": "actions"},
    "penalty_ann": {"decay=0.98": "rate", "decay=0.95": "rate", "decay=0.995": "rate", "linear=250": "rate",
                    "linear=488": "rate", "release=demos": "trigger"},
}  # fmt: skip
HEADER = """#!/usr/bin/env bash
# Phase A, round {round} (README.md), written by next_round.py {round} from the committed rankings. Run from the
# repository root.
set -euo pipefail
OUT=results/softcon_variants_1m
Q="--out $OUT --storage sqlite:///$OUT/grid.db --workers 0 --budget 1000000"
"""


def ranked(path: Path) -> list[dict]:
    data = json.loads(path.read_text())
    if data["tasks"] != list(ENVS):
        raise SystemExit(f"{path} ranks on {data['tasks']}, not {list(ENVS)}: rerun the compare commands of README.md")
    return data["rows"]


def parameters(algo: str, variant: str) -> dict:
    """The parameters of a configuration, from its committed seed-0 runs (the same on both tasks)."""
    found = {json.dumps(json.loads(path.read_text())["params"], sort_keys=True)
             for path in HERE.glob(f"runs/{algo}__*__{variant}__s0__1000000/final_eval.json")}  # fmt: skip
    if len(found) != 1:
        raise SystemExit(f"{algo} {variant}: {len(found)} parameter sets among its seed-0 runs, need exactly one")
    return json.loads(found.pop())


def round_two() -> list[tuple[str, str, dict]]:
    rows = ranked(HERE / "round1" / "ranking.json")
    chosen = []
    for algo, kinds in KINDS.items():
        own = [row for row in rows if row["algo"] == algo and row["seeds"] == [0]]
        if {row["variant"] for row in own} != set(kinds):
            raise SystemExit(f"round 1 of {algo} is not finished: ranked {sorted(row['variant'] for row in own)}")
        chosen += [(algo, row["variant"], parameters(algo, row["variant"])) for row in own[:2]]
    return chosen


def round_three() -> list[tuple[str, str, dict]]:
    first = ranked(HERE / "round1" / "ranking.json")
    every = ranked(HERE / "ranking.json")
    chosen = []
    for algo, kinds in KINDS.items():
        complete = [row for row in every if row["algo"] == algo and row["seeds"] == [0, 1, 2] and row["variant"] in kinds]
        if len(complete) != 2:
            raise SystemExit(f"round 2 of {algo} is not finished: {len(complete)} configurations have seeds 0-2")
        best = complete[0]["variant"]
        raised = [row["variant"] for row in first if row["algo"] == algo and row["difference"] > 0]
        extra = {}  # the best raising configuration of each other kind, in round 1's order
        for variant in raised:
            if kinds[variant] != kinds[best] and kinds[variant] not in extra:
                extra[kinds[variant]] = variant
        if not extra:
            print(f"{algo}: no mechanism of another kind raised the seed-0 score; no combination")
            continue
        variants = [best, *extra.values()]
        merged = {}
        for variant in variants:
            merged |= parameters(algo, variant)
        chosen.append((algo, "+".join(variants), merged))
    return chosen


def choice() -> list[dict]:
    """Each method's best configuration on seeds 0-2 and whether it beats the default there (README.md, "Rounds")."""
    queued = HERE / "round3.sh"
    if not queued.exists():
        raise SystemExit(f"{queued.name} is missing: write and run round 3 first")
    combined = dict(re.findall(r"--algos (\S+) .*--variant (\S+)", queued.read_text()))
    every = ranked(HERE / "ranking.json")
    chosen = []
    for algo in KINDS:
        complete = [row for row in every if row["algo"] == algo and row["seeds"] == [0, 1, 2]]
        if algo in combined and combined[algo] not in {row["variant"] for row in complete}:
            raise SystemExit(f"round 3 of {algo} is not finished: {combined[algo]} lacks seeds 0-2")
        best = complete[0]
        changes = best["difference"] > 0
        chosen.append({"algo": algo, "variant": best["variant"], "mean": best["mean"],
                       "default_mean": best["reference_mean"], "changes": changes,
                       "params": parameters(algo, best["variant"]) if changes else {}})  # fmt: skip
    return chosen


def write_choice(chosen: list[dict]) -> None:
    (HERE / "choice.json").write_text(json.dumps(chosen, indent=1) + "\n")
    lines = ["| method | best on seeds 0-2 | score | default's score | Phase B default |", "|---|---|---|---|---|"]
    for row in chosen:
        new = " ".join(f"{key}={value}" for key, value in row["params"].items()) or "unchanged: no Phase B rerun"
        lines.append(f"| {row['algo']} | {row['variant']} | {row['mean']:.2f} | {row['default_mean']:.2f} | {new} |")
    (HERE / "choice.md").write_text("\n".join(lines) + "\n")
    print((HERE / "choice.md").read_text(), end="")


def script(number: int, chosen: list[tuple[str, str, dict]]) -> str:
    lines = [HEADER.format(round=number)]
    for seed in SEEDS[number]:
        for env in ENVS:
            for algo, variant, params in chosen:
                values = " ".join(f"{key}:{value}" for key, value in params.items())
                lines.append(f"sb3-softcon benchmark run --algos {algo} --envs {env} --seeds {seed} $Q "
                             f"--variant {variant} --params {values}")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    if sys.argv[1:] == ["choice"]:
        write_choice(choice())
        return
    number = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 0
    if number not in SEEDS:
        raise SystemExit("usage: next_round.py 2|3|choice")
    chosen = round_two() if number == 2 else round_three()
    path = HERE / f"round{number}.sh"
    path.write_text(script(number, chosen))
    path.chmod(0o755)
    print(path.read_text(), end="")


if __name__ == "__main__":
    main()
