"""How ours' updates went, run by run, from the zoo logs: the step cases and the MMD^2 against the tolerance.

    python results/softcon_phase1_500k/step_cases.py results/softcon_defaults_500k results/softcon_phase1_500k \
        > results/softcon_phase1_500k/step_cases.md

Per run: how many updates took each case of the step (``train/step_case``: ``trpo`` when the constraint holds
with room, ``constrained`` the CPO step on its boundary, ``recovery`` the step that only lowers the MMD^2,
``no_reward`` a batch without any sparse reward), the last update without reward, and the MMD^2 (``train/mmd2``)
against the tolerance d_0 (``train/tolerance``) at the first and the last update, with the kernel bandwidth.
"""

import re
import sys
from pathlib import Path

CASES = ("trpo", "constrained", "recovery", "no_reward")
ROW = re.compile(r"^\|\s+(\w+)\s+\|\s+(\S+)\s+\|$")


def updates(log: Path) -> list[dict[str, str]]:
    """The ``train/`` block of every logged update, key -> value."""
    blocks, current = [], {}
    for line in log.read_text().splitlines():
        match = ROW.match(line.strip())
        if match:
            current[match.group(1)] = match.group(2)
        elif line.startswith("---") and current:
            if "step_case" in current:
                blocks.append(current)
            current = {}
    return blocks


def main(folders: list[str]) -> None:
    head = " | ".join(CASES) + " | last update without reward | MMD^2 / d_0 first | MMD^2 / d_0 last | bandwidth"
    print(f"| run | {head} |")
    print("|---|" + "---|" * (len(CASES) + 4))
    for folder in folders:
        for log in sorted(Path(folder).glob("runs/*/train.log")):
            blocks = updates(log)
            if not blocks:
                continue
            counts = [sum(block["step_case"] == case for block in blocks) for case in CASES]
            dry = [index + 1 for index, block in enumerate(blocks) if block["step_case"] == "no_reward"]
            first, last = blocks[0], blocks[-1]
            cells = [*map(str, counts), f"{dry[-1] if dry else '-'} of {len(blocks)}"]
            cells += [f"{block['mmd2']} / {block['tolerance']}" for block in (first, last)] + [first["kernel_bandwidth"]]
            print(f"| {log.parent.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
