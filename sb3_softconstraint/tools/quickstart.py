"""Train SoftConstraintTRPO on one of the paper's sparse tasks with its shipped imperfect demo.

    sb3-softcon quickstart --env InvertedDoublePendulum-v5 --timesteps 20000

Writes the SB3 logs (``progress.csv``: mmd2, tolerance, step case, ... every update), the model and its
VecNormalize statistics under ``--log-dir``, then prints the final policy's dense return.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.envs import SparseReturnLogger, make_sparse_vec_env


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedDoublePendulum-v5", help="a task of sb3_softconstraint.envs")
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--demos", default=None, help="demo file or shipped handle (default: <env>: its imperfect demo)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--log-dir", default=None, help="default: runs/quickstart/<env>_<seed>")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest for these networks)")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    log_dir = Path(args.log_dir or f"runs/quickstart/{args.env}_{args.seed}")
    env = VecNormalize(make_sparse_vec_env(args.env, n_envs=args.n_envs, seed=args.seed), gamma=0.99)
    model = SoftConstraintTRPO(
        "MlpPolicy",
        env,
        demos=args.demos or args.env,
        n_steps=1024,
        cg_max_steps=25,
        n_critic_updates=20,
        policy_kwargs=dict(net_arch=[300, 400], activation_fn=th.nn.Tanh),  # the paper's network (Sec. 5.1)
        seed=args.seed,
        verbose=1,
    )
    model.set_logger(configure(str(log_dir), ["stdout", "csv"]))
    model.learn(args.timesteps, callback=SparseReturnLogger())  # rollout/sparse_ep_rew_mean beside the dense
    model.save(log_dir / "model")
    env.save(str(log_dir / "vecnormalize.pkl"))

    eval_env = VecNormalize.load(str(log_dir / "vecnormalize.pkl"), make_sparse_vec_env(args.env, seed=args.seed + 1000))
    eval_env.training, eval_env.norm_reward = False, False
    # The envs keep a Monitor below the sparse wrapper, so these are the original dense returns.
    returns, _ = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, return_episode_rewards=True)
    summary = {
        "env": args.env,
        "timesteps": model.num_timesteps,
        "dense_return_mean": float(np.mean(returns)),
        "dense_return_std": float(np.std(returns)),
        "final_tolerance": model.current_tolerance_,
    }
    (log_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
