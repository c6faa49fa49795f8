"""Throughput of SoftConstraintTRPO and the demo-guided baselines against sb3-contrib TRPO with identical settings.

Runs them alternately (TRPO, ours, baselines, TRPO, ours, ...) so that drifts of the machine's speed hit all
alike, each for the same number of environment steps in a fresh model, and reports env steps per
second of each (``learn()``: rollouts and updates together) and their ratio to TRPO's. Speeds are per second of
this process's CPU time (torch on one thread, envs in-process), which other load on the machine
barely changes; wall-clock speeds are reported beside them.

    sb3-softcon throughput --env Hopper-v5 --steps 20480 --rounds 3 --out results/throughput.json
    sb3-softcon throughput --algos softcon mmd_il pretrain pofd penalty penalty_ann --fvp-sub-sampling 5
"""

import argparse
import json
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import sb3_contrib
import stable_baselines3
import torch as th
from sb3_contrib import TRPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint import Demonstrations
from sb3_softconstraint.common.versions import cpu_model
from sb3_softconstraint.zoo.registration import ALGORITHMS

NETWORKS = {"paper": dict(net_arch=[300, 400], activation_fn=th.nn.Tanh), "sb3": dict(net_arch=[64, 64])}


def policy_demos(env_id: str, n_pairs: int, seed: int) -> Demonstrations:
    """Demos of a random policy: the throughput does not depend on what the demos show, only on their size."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    records: dict[str, list] = {"obs": [], "acts": [], "episode_starts": []}
    start = True
    for _ in range(n_pairs):
        action = env.action_space.sample()
        records["obs"].append(obs)
        records["acts"].append(action)
        records["episode_starts"].append(start)
        obs, _, terminated, truncated, _ = env.step(action)
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return Demonstrations(**{key: np.array(value) for key, value in records.items()})


def timed_run(
    algo: str, env_id: str, steps: int, seed: int, demos: Demonstrations | None, settings: dict, fvp_sub_sampling: int = 1
) -> tuple[float, float]:
    """(env steps per CPU second, env steps per wall second) of one ``learn(steps)``; ``algo`` is ``trpo`` or a
    ``--algo`` name of this package."""
    env = VecNormalize(make_vec_env(env_id, n_envs=settings.pop("n_envs"), seed=seed))
    if algo == "trpo":
        model = TRPO("MlpPolicy", env, seed=seed, **settings)
    else:
        model = ALGORITHMS[algo]("MlpPolicy", env, demos=demos, seed=seed, fvp_sub_sampling=fvp_sub_sampling, **settings)
    cpu_start, wall_start = time.process_time(), time.perf_counter()
    model.learn(steps)
    cpu, wall = time.process_time() - cpu_start, time.perf_counter() - wall_start
    env.close()
    return model.num_timesteps / cpu, model.num_timesteps / wall


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=20480, help="env steps per run")
    parser.add_argument("--rounds", type=int, default=3, help="runs of each algorithm, interleaved")
    parser.add_argument("--demos", default=None, help="demo .npz (default: 1,000 pairs of a random policy)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--net", choices=sorted(NETWORKS), default="paper", help="paper: 300/400 tanh; sb3: SB3's 64/64")
    parser.add_argument(
        "--algos", nargs="+", default=["softcon"], choices=sorted(ALGORITHMS), help="this package's algorithms to time"
    )
    parser.add_argument("--fvp-sub-sampling", type=int, default=1, help="fvp_sub_sampling of this package's algorithms")
    parser.add_argument("--out", default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    demos = Demonstrations.load(args.demos) if args.demos else policy_demos(args.env, 1000, seed=0)
    # rl-zoo3's TRPO MuJoCo settings with the paper's 300/400 tanh network, identical for both.
    settings = dict(
        n_envs=2,
        n_steps=1024,
        batch_size=128,
        gamma=0.99,
        gae_lambda=0.95,
        cg_max_steps=25,
        cg_damping=0.1,
        n_critic_updates=20,
        learning_rate=1e-3,
        policy_kwargs=NETWORKS[args.net],
    )
    algos = ["trpo", *args.algos]
    results: dict[str, list[float]] = {algo: [] for algo in algos}
    wall_results: dict[str, list[float]] = {algo: [] for algo in algos}
    for round_ in range(args.rounds):
        for algo in algos:
            fps, wall_fps = timed_run(
                algo, args.env, args.steps, round_, demos, dict(settings), fvp_sub_sampling=args.fvp_sub_sampling
            )
            results[algo].append(fps)
            wall_results[algo].append(wall_fps)
            print(f"round {round_} {algo:12s} {fps:8.1f} env steps per CPU s ({wall_fps:.1f} per wall s)", flush=True)
    medians = {algo: float(np.median(values)) for algo, values in results.items()}
    ratios = {algo: medians[algo] / medians["trpo"] for algo in args.algos}
    for algo, ratio in ratios.items():
        print(f"median {algo} {medians[algo]:.1f} against TRPO {medians['trpo']:.1f} steps/CPU s: ratio {ratio:.3f}")
    if args.out:
        report = {
            "env": args.env,
            "steps_per_run": args.steps,
            "rounds": args.rounds,
            "settings": {**settings, "policy_kwargs": str(NETWORKS[args.net])},
            "fvp_sub_sampling": args.fvp_sub_sampling,
            "demo_pairs": len(demos),
            "torch_threads": args.threads,
            "steps_per_cpu_second": results,
            "steps_per_wall_second": wall_results,
            "median_steps_per_cpu_second": medians,
            "ratio_over_trpo": ratios,
            "versions": {
                "python": platform.python_version(),
                "torch": th.__version__,
                "stable_baselines3": stable_baselines3.__version__,
                "sb3_contrib": sb3_contrib.__version__,
            },
            "machine": cpu_model(),
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
