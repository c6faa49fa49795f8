#!/usr/bin/env bash
# Phase A, round 2 (README.md), written by next_round.py 2 from the committed rankings. Run from the
# repository root.
set -euo pipefail
OUT=results/softcon_variants_1m
Q="--out $OUT --storage sqlite:///$OUT/grid.db --workers 0 --budget 1000000"

sb3-softcon benchmark run --algos softcon --envs HalfCheetah-v5 --seeds 1 $Q --variant step_growth=3e-6 --params tolerance_growth:3e-06 tolerance_growth_unit:step
sb3-softcon benchmark run --algos softcon --envs HalfCheetah-v5 --seeds 1 $Q --variant checked --params checked_constraint:True
sb3-softcon benchmark run --algos penalty_ann --envs HalfCheetah-v5 --seeds 1 $Q --variant linear=250 --params penalty_anneal_updates:250 penalty_schedule:linear
sb3-softcon benchmark run --algos penalty_ann --envs HalfCheetah-v5 --seeds 1 $Q --variant decay=0.95 --params penalty_decay:0.95
sb3-softcon benchmark run --algos softcon --envs Hopper-v5 --seeds 1 $Q --variant step_growth=3e-6 --params tolerance_growth:3e-06 tolerance_growth_unit:step
sb3-softcon benchmark run --algos softcon --envs Hopper-v5 --seeds 1 $Q --variant checked --params checked_constraint:True
sb3-softcon benchmark run --algos penalty_ann --envs Hopper-v5 --seeds 1 $Q --variant linear=250 --params penalty_anneal_updates:250 penalty_schedule:linear
sb3-softcon benchmark run --algos penalty_ann --envs Hopper-v5 --seeds 1 $Q --variant decay=0.95 --params penalty_decay:0.95
sb3-softcon benchmark run --algos softcon --envs HalfCheetah-v5 --seeds 2 $Q --variant step_growth=3e-6 --params tolerance_growth:3e-06 tolerance_growth_unit:step
sb3-softcon benchmark run --algos softcon --envs HalfCheetah-v5 --seeds 2 $Q --variant checked --params checked_constraint:True
sb3-softcon benchmark run --algos penalty_ann --envs HalfCheetah-v5 --seeds 2 $Q --variant linear=250 --params penalty_anneal_updates:250 penalty_schedule:linear
sb3-softcon benchmark run --algos penalty_ann --envs HalfCheetah-v5 --seeds 2 $Q --variant decay=0.95 --params penalty_decay:0.95
sb3-softcon benchmark run --algos softcon --envs Hopper-v5 --seeds 2 $Q --variant step_growth=3e-6 --params tolerance_growth:3e-06 tolerance_growth_unit:step
sb3-softcon benchmark run --algos softcon --envs Hopper-v5 --seeds 2 $Q --variant checked --params checked_constraint:True
sb3-softcon benchmark run --algos penalty_ann --envs Hopper-v5 --seeds 2 $Q --variant linear=250 --params penalty_anneal_updates:250 penalty_schedule:linear
sb3-softcon benchmark run --algos penalty_ann --envs Hopper-v5 --seeds 2 $Q --variant decay=0.95 --params penalty_decay:0.95
