#!/usr/bin/env bash
# Phase A, round 1 (README.md): the soft constraint's mechanisms, one at a time, on the development tasks (Hopper-v5,
# HalfCheetah-v5), 1M steps, seed 0, beside as many configurations of Penalty + Ann.'s own release, the two methods
# alternating. Each run pairs by seed with the committed Table 1 run of its method (results/table1_protocol, variant
# "default"). Run from the repository root.
set -euo pipefail
OUT=results/softcon_variants_1m
Q="--out $OUT --storage sqlite:///$OUT/grid.db --workers 0 --budget 1000000"
for seed in 0; do  # round 2 queues seeds 1 and 2 of the chosen configurations
    for env in HalfCheetah-v5 Hopper-v5; do
        S="--envs $env --seeds $seed $Q"
        # ours: how fast the tolerance lets go (the paper's rule is a constant epsilon per update, eq. 4)
        sb3-softcon benchmark run --algos softcon $S --variant growth=3e-3 --params tolerance_growth:0.003
        sb3-softcon benchmark run --algos penalty_ann $S --variant decay=0.98 --params penalty_decay:0.98
        sb3-softcon benchmark run --algos softcon $S --variant growth=1e-2 --params tolerance_growth:0.01
        sb3-softcon benchmark run --algos penalty_ann $S --variant decay=0.95 --params penalty_decay:0.95
        sb3-softcon benchmark run --algos softcon $S --variant step_growth=3e-6 \
            --params tolerance_growth:3e-6 tolerance_growth_unit:step
        sb3-softcon benchmark run --algos penalty_ann $S --variant decay=0.995 --params penalty_decay:0.995
        sb3-softcon benchmark run --algos softcon $S --variant release=demos --params release_return:demos
        sb3-softcon benchmark run --algos penalty_ann $S --variant release=demos --params release_return:demos
        # ours: the line search checks the constraint on the reweighted batch; the agent's pairs hold mean actions
        sb3-softcon benchmark run --algos softcon $S --variant checked --params checked_constraint:True
        sb3-softcon benchmark run --algos penalty_ann $S --variant linear=250 \
            --params penalty_schedule:linear penalty_anneal_updates:250
        sb3-softcon benchmark run --algos softcon $S --variant mean_actions --params agent_actions:mean
        sb3-softcon benchmark run --algos penalty_ann $S --variant linear=488 \
            --params penalty_schedule:linear penalty_anneal_updates:488
    done
done
