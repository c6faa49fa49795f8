"""How much of b is noise: the cost gradient of each env's half of the batch, against the other half's.

    python results/b_noise/measure.py --envs HalfCheetah-v5 Ant-v5 Hopper-v5 Walker2d-v5 InvertedDoublePendulum-v5 \
        --timesteps 40960 --out results/b_noise
    # from the final model of a 1M-step run (the Phase A run's folder on the machine that trained it)
    python results/b_noise/measure.py --envs HalfCheetah-v5 --timesteps 20480 --out results/b_noise \
        --trained results/softcon_variants_1m/runs/softcon__HalfCheetah-v5__growth=3e-3__s0__1000000/softcon/HalfCheetah-v5_1

SoftConstraintTRPO with the shipped settings of ``hyperparams/softcon.yml`` (2 envs x 1,024 steps, VecNormalize, the
paper's 300/400 tanh network, cg 25, 20 critic epochs; the shipped tolerance), seed 0, trained from scratch or from
a finished run's final model (which keeps its own settings and its d_k). At every update, besides the update
itself, b is computed on each env's 1,024 steps alone (b_1, b_2: two independent
sets of trajectories, centred cost advantages, as the update computes b), w_e = H^-1 b_e by the update's conjugate
gradient, and s_ef = b_e . w_f.

If b_e = b + e_e with independent zero-mean noise e_e, then E[s_12] = b'H^-1 b (the signal) and E[s_11] = signal +
noise N. The step the update sizes from the full batch's b = (b_1 + b_2) / 2 predicts a change of MMD^2 that the
true b realises only in part: along the recovery direction the expected ratio of realised to predicted change is
signal / (signal + N / 2), the slope that b's noise alone gives the regression of realised on predicted changes
(``sb3-softcon benchmark prediction``), before any second-order term.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch as th
from sb3_contrib.common.utils import flat_grad
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.envs import make_sparse_vec_env


class SplitHalves(SoftConstraintTRPO):
    """Records, at every update, s_ef = b_e . H^-1 b_f for the batch's two envs."""

    records: list[dict[str, float]]

    def _linearise(self):
        buffer = self.rollout_buffer
        halves = []
        for env in range(buffer.n_envs):
            obs = th.as_tensor(buffer.observations[:, env], device=self.device)
            actions = th.as_tensor(buffer.actions[:, env], device=self.device)
            advantages = th.as_tensor(buffer.cost_advantages[:, env], device=self.device)
            halves.append((obs, actions, advantages - advantages.mean()))
        problem = super()._linearise()
        cost_b = []
        for obs, actions, advantages in halves:
            log_prob = self.policy.get_distribution(obs).log_prob(actions)
            cost_b.append(flat_grad((advantages * log_prob).mean(), problem.actor_params).detach())
        w = problem.solve(th.stack(cost_b))
        s = [[float(cost_b[e] @ w[f]) for f in range(2)] for e in range(2)]
        self.records.append({"s11": s[0][0], "s22": s[1][1], "s12": s[0][1], "s21": s[1][0], "s_full": problem.s})
        return problem


def measure(env_id: str, timesteps: int, seed: int, trained: Path | None = None) -> dict[str, float]:
    th.set_num_threads(1)
    env = make_sparse_vec_env(env_id, n_envs=2, seed=seed)
    if trained is None:
        env = VecNormalize(env, gamma=0.99)
        model = SplitHalves("MlpPolicy", env, demos=env_id, n_steps=1024, batch_size=128, cg_max_steps=25,
                            cg_damping=0.1, n_critic_updates=20, learning_rate=1e-3, target_kl=0.01,
                            policy_kwargs=dict(net_arch=[300, 400], activation_fn=th.nn.Tanh), seed=seed)  # fmt: skip
    else:  # a benchmark run's final model (rl-zoo3's folder: <env>.zip and <env>/vecnormalize.pkl) trains on
        env = VecNormalize.load(str(trained / env_id / "vecnormalize.pkl"), env)
        model = SplitHalves.load(trained / f"{env_id}.zip", env=env, demos=env_id, seed=seed)
    model.records = []
    model.learn(timesteps, reset_num_timesteps=trained is None)
    rows = model.records
    signal = np.mean([(row["s12"] + row["s21"]) / 2 for row in rows])
    noise = np.mean([(row["s11"] + row["s22"]) / 2 for row in rows]) - signal
    return {"env": env_id, "seed": seed, "start": trained.parent.parent.name if trained else "scratch", "updates": len(rows),
            "signal": float(signal), "noise_per_half": float(noise), "expected_slope": float(signal / (signal + noise / 2)),
            "updates_detail": rows}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=[])
    parser.add_argument("--timesteps", type=int, default=61_440)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/b_noise"))
    parser.add_argument("--table-only", action="store_true", help="rewrite table.md from summary.json")
    parser.add_argument("--trained", type=Path, default=None,
                        help="start from a benchmark run's final model: its zoo folder <run>/<algo>/<env>_1")  # fmt: skip
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    summary_path = args.out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    for env_id in [] if args.table_only else args.envs:
        result = measure(env_id, args.timesteps, args.seed, args.trained)
        summary[env_id if args.trained is None else f"{env_id}, trained"] = result
        summary_path.write_text(json.dumps(summary, indent=2) + "\n")
        write_table(summary, args.out)
        print(env_id, {key: value for key, value in result.items() if key != "updates_detail"}, flush=True)
    write_table(summary, args.out)


def write_table(summary: dict, out: Path) -> None:
    lines = ["| task | from | updates | signal b'H^-1 b | noise per half | expected slope from noise |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for _, result in sorted(summary.items()):
        start = result.get("start", "scratch")
        lines.append(f"| {result['env']} | {start} | {result['updates']} | {result['signal']:.3g} | "
                     f"{result['noise_per_half']:.3g} | {result['expected_slope']:.2f} |")  # fmt: skip
    (out / "table.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
