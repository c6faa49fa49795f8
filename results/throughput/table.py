"""The throughput table of the docs from the JSON files of ``sb3-softcon throughput`` in this folder.

    sb3-softcon throughput --steps 10240 --rounds 3 --algos softcon mmd_il pretrain pofd penalty penalty_ann \\
        --out results/throughput/hopper_paper_net.json
    sb3-softcon throughput --steps 10240 --rounds 3 --algos softcon --fvp-sub-sampling 5 \\
        --out results/throughput/hopper_paper_net_fvp5.json
    sb3-softcon throughput --steps 10240 --rounds 3 --net sb3 --algos softcon --out results/throughput/hopper_sb3_net.json
    python results/throughput/table.py > results/throughput/table.md
"""

import json
from pathlib import Path

from sb3_softconstraint.paper import METHOD_NAMES

HERE = Path(__file__).resolve().parent
RUNS = [("hopper_paper_net.json", "paper 300/400 tanh"), ("hopper_paper_net_fvp5.json", "paper 300/400 tanh"),
        ("hopper_sb3_net.json", "SB3 64/64")]  # fmt: skip


def main() -> None:
    print("| network | method | fvp_sub_sampling | TRPO steps/CPU s | method steps/CPU s | ratio to TRPO |")
    print("|---|---|---|---|---|---|")
    for name, network in RUNS:
        data = json.loads((HERE / name).read_text())
        medians = data["median_steps_per_cpu_second"]
        for algo, ratio in data["ratio_over_trpo"].items():
            print(
                f"| {network} | {METHOD_NAMES.get(algo, algo)} | {data['fvp_sub_sampling']} | {medians['trpo']:.0f} | "
                f"{medians[algo]:.0f} | {ratio:.2f} |"
            )
    machine = json.loads((HERE / RUNS[0][0]).read_text())["machine"]
    print(f"\nMedians of {json.loads((HERE / RUNS[0][0]).read_text())['rounds']} interleaved runs each; CPU: {machine}.")


if __name__ == "__main__":
    main()
