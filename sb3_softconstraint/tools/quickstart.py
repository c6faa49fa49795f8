"""Train SoftConstraintTRPO on one of the paper's sparse tasks with its shipped imperfect demo.

    sb3-softcon quickstart --env InvertedDoublePendulum-v5 --timesteps 20000

Shows SB3's progress bar while it trains (``--tables``: SB3's per-update tables instead), writes the SB3 logs
(``progress.csv``: mmd2, tolerance, step case, ... every update), the model and its VecNormalize statistics under
``--log-dir``, then prints the final policy's dense return beside the random policy's, the demonstration's and the
paper's Table 1 return of the method, so that the number says how far the run got.
"""

import argparse
import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint import SoftConstraintTRPO, shipped
from sb3_softconstraint.envs import SparseReturnLogger, make_sparse_vec_env
from sb3_softconstraint.paper import TABLE1


def reference_returns(env_id: str, demos: str) -> dict[str, float | None]:
    """The dense returns a quickstart result is read against: the random policy's (``demos/calibration.json``), the
    demonstration's when ``demos`` is a shipped handle (its manifest) and the paper's Table 1 for ours; None where the
    task or the demonstration has none.

    :param env_id: the Gymnasium id of the task
    :param demos: the ``demos`` the run was given (a shipped handle, or a file)
    """
    random_policy = shipped.calibration().get(env_id, {}).get("random_policy", {}).get("dense_mean")
    handle = shipped.demo_handle(demos)
    demo = None
    if handle is not None:
        task, kind = handle.split("/")
        demo = shipped.manifest(task)[kind]["mean_return"]
    paper = TABLE1["softcon"].get(env_id)
    return {"random_policy": random_policy, "demonstration": demo, "paper_table1": paper[0] if paper else None}


def comparison(summary: dict[str, Any], demos: str) -> str:
    """The final return of ``summary`` beside the references it holds, one line each, for the terminal.

    :param summary: what the quickstart writes to ``summary.json``
    :param demos: the ``demos`` the run was given
    """
    refs = summary["references"]
    ours = f"{summary['dense_return_mean']:.1f} +- {summary['dense_return_std']:.1f}"
    rows = [
        (f"this run, {summary['timesteps']:,} steps", ours),
        ("the random policy (demos/calibration.json)", refs["random_policy"]),
        (f"the demonstration {demos!r} (its manifest)", refs["demonstration"]),
        ("the paper's Table 1 for ours, full budget", refs["paper_table1"]),
    ]
    width = max(len(name) for name, _ in rows)
    lines = [f"{summary['env']}, dense return of the final policy:"]
    for name, value in rows:
        text = value if isinstance(value, str) else "-" if value is None else f"{value:.1f}"
        lines.append(f"  {name:<{width}}  {text:>16}")
    return "\n".join(lines)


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
    parser.add_argument("--tables", action="store_true", help="print SB3's per-update tables instead of a progress bar")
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
        verbose=1 if args.tables else 0,
    )
    model.set_logger(configure(str(log_dir), ["stdout", "csv"] if args.tables else ["csv"]))
    # SB3's progress bar needs tqdm and rich (the zoo and tests extras bring them)
    progress_bar = not args.tables and all(importlib.util.find_spec(name) for name in ("tqdm", "rich"))
    # rollout/sparse_ep_rew_mean beside the dense
    model.learn(args.timesteps, callback=SparseReturnLogger(), progress_bar=progress_bar)
    model.save(log_dir / "model")
    env.save(str(log_dir / "vecnormalize.pkl"))

    eval_env = VecNormalize.load(str(log_dir / "vecnormalize.pkl"), make_sparse_vec_env(args.env, seed=args.seed + 1000))
    eval_env.training, eval_env.norm_reward = False, False
    # The envs keep a Monitor below the sparse wrapper, so these are the original dense returns.
    returns, _ = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, return_episode_rewards=True)
    demos = args.demos or args.env
    summary = {
        "env": args.env,
        "timesteps": model.num_timesteps,
        "dense_return_mean": float(np.mean(returns)),
        "dense_return_std": float(np.std(returns)),
        "final_tolerance": model.current_tolerance_,
        "references": reference_returns(args.env, demos),
    }
    (log_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(comparison(summary, demos))
    print(f"(summary: {log_dir / 'summary.json'}; per-update logs: {log_dir / 'progress.csv'})")


if __name__ == "__main__":
    main()
