"""How well b.x predicts the realised change of MMD^2 (issue 23, item 8).

Trains SoftConstraintTRPO under the four settings (cost_gamma, cost_gae_lambda) in {(0.99, 0.95), (1, 1)} x
cost_truncation_bootstrap in {False, True} and records, per update, the predicted change of MMD^2 of the step taken
(the cost surrogate's change at the accepted point, ``train/predicted_mmd2_change``: b.x to first order) and two
realised changes:

- ``paired``: MMD^2 of a fresh batch of theta_{k+1} minus that of a fresh batch of theta_k, both collected after the
  update on common random numbers (the same env reset seeds and the same Gaussian action noise, the frozen
  VecNormalize statistics, the update's bandwidth and demo standardisation), so most of the sampling noise cancels;
- ``next``: the next training batch's ``train/mmd2`` minus this batch's (what the algorithm itself sees).

Usage: python results/cost_prediction/measure.py --out results/cost_prediction [--timesteps 30000 --seeds 0 1]
"""

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.common.mmd import mmd2
from sb3_softconstraint.envs import make_sparse_vec_env

SETTINGS = {
    "g0.99_l0.95": dict(cost_gamma=0.99, cost_gae_lambda=0.95, cost_truncation_bootstrap=False),
    "g0.99_l0.95_boot": dict(cost_gamma=0.99, cost_gae_lambda=0.95, cost_truncation_bootstrap=True),
    "g1_l1": dict(cost_gamma=1.0, cost_gae_lambda=1.0, cost_truncation_bootstrap=False),
    "g1_l1_boot": dict(cost_gamma=1.0, cost_gae_lambda=1.0, cost_truncation_bootstrap=True),
}
# hyperparams/softcon.yml's common block (rl-zoo3's TRPO MuJoCo settings, the paper's 300/400 tanh network).
HYPERPARAMS = dict(
    n_steps=1024,
    batch_size=128,
    gamma=0.99,
    gae_lambda=0.95,
    cg_max_steps=25,
    cg_damping=0.1,
    n_critic_updates=20,
    learning_rate=1e-3,
    target_kl=0.01,
    policy_kwargs=dict(net_arch=[300, 400], activation_fn=th.nn.Tanh),
    tolerance=0.1,
    tolerance_growth=0.001,
    tolerance_scale="initial",
)
N_ENVS = 2


class MeasuredSoftConstraintTRPO(SoftConstraintTRPO):
    """SoftConstraintTRPO that, after each update, measures theta_k's and theta_{k+1}'s MMD^2 on paired batches."""

    def setup_measurement(self, env_id: str, eval_seed: int) -> None:
        self.eval_envs = [gym.make(env_id) for _ in range(N_ENVS)]
        self.eval_seed = eval_seed
        self.records: list[dict] = []

    def _paired_mmd2(self, seed: int) -> float:
        """MMD^2 of a fresh n_steps x n_envs batch of the current policy, its randomness fixed by ``seed``."""
        rng = np.random.default_rng(seed)
        noise = th.as_tensor(rng.standard_normal((self.n_steps, N_ENVS, *self.action_space.shape)), dtype=th.float32)
        obs = np.stack([env.reset(seed=int(rng.integers(2**31)))[0] for env in self.eval_envs])
        vec_normalize = self.get_vec_normalize_env()
        observations, actions = [], []
        for step in range(self.n_steps):
            norm_obs = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
            with th.no_grad():
                distribution = self.policy.get_distribution(th.as_tensor(norm_obs, dtype=th.float32)).distribution
                action = (distribution.mean + distribution.stddev * noise[step]).numpy()
            observations.append(norm_obs)
            actions.append(action)
            clipped = np.clip(action, self.action_space.low, self.action_space.high)
            for i, env in enumerate(self.eval_envs):
                obs_i, _, terminated, truncated, _ = env.step(clipped[i])
                if terminated or truncated:
                    obs_i, _ = env.reset(seed=int(rng.integers(2**31)))
                obs[i] = obs_i
        agent_x = self._features(
            th.as_tensor(np.concatenate(observations), dtype=th.float32), th.as_tensor(np.concatenate(actions))
        )
        demo_x = self._demo_features(self._resolve_demos())
        mean, std = self._standardiser(demo_x)
        demo_x = self._subsample((demo_x - mean) / std, self.mmd_max_demo_samples)
        return float(mmd2((agent_x - mean) / std, demo_x, self.kernel_bandwidth_, unbiased=self.mmd_estimator == "unbiased"))

    def train(self) -> None:
        actor = [param for name, param in self.policy.named_parameters() if "value" not in name]
        theta_k = [param.detach().clone() for param in actor]
        super().train()
        values = self.logger.name_to_value
        accepted = bool(values.get("train/is_line_search_success", 0.0))
        record = {
            "update": self._n_updates,
            "case": str(values.get("train/step_case")),
            "accepted": accepted,
            "mmd2": float(values["train/mmd2"]),
            "violation": float(values.get("train/constraint_violation", np.nan)),
            "predicted": float(values["train/predicted_mmd2_change"]) if accepted else 0.0,
            "n_truncations": len(self.rollout_buffer.truncated_steps),
        }
        if accepted:
            seed = self.eval_seed + 1000 * self._n_updates
            theta_new = [param.detach().clone() for param in actor]
            after = self._paired_mmd2(seed)
            with th.no_grad():
                for param, old in zip(actor, theta_k, strict=True):
                    param.copy_(old)
            before = self._paired_mmd2(seed)
            with th.no_grad():
                for param, new in zip(actor, theta_new, strict=True):
                    param.copy_(new)
            record.update(paired_before=before, paired_after=after, realised_paired=after - before)
        self.records.append(record)


def summary(predicted: np.ndarray, realised: np.ndarray) -> dict:
    """Correlation, OLS slope of realised on predicted (1: calibrated), sign agreement, mean |error| / mean |realised|;
    95% intervals of the correlation and the slope from 2,000 bootstrap resamples of the updates."""
    rng = np.random.default_rng(0)
    resamples = [rng.integers(len(predicted), size=len(predicted)) for _ in range(2000)]
    corrs = [np.corrcoef(predicted[i], realised[i])[0, 1] for i in resamples]
    slopes = [np.polyfit(predicted[i], realised[i], 1)[0] for i in resamples]
    return {
        "n": len(predicted),
        "corr": float(np.corrcoef(predicted, realised)[0, 1]),
        "corr_ci": [float(v) for v in np.nanpercentile(corrs, [2.5, 97.5])],
        "slope": float(np.polyfit(predicted, realised, 1)[0]),
        "slope_ci": [float(v) for v in np.percentile(slopes, [2.5, 97.5])],
        "sign_agreement": float(np.mean(np.sign(predicted) == np.sign(realised))),
        "rel_error": float(np.mean(np.abs(realised - predicted)) / np.mean(np.abs(realised))),
    }


def run(env_id: str, setting: str, seed: int, timesteps: int) -> list[dict]:
    env = VecNormalize(make_sparse_vec_env(env_id, n_envs=N_ENVS, seed=seed), gamma=HYPERPARAMS["gamma"])
    model = MeasuredSoftConstraintTRPO(
        "MlpPolicy", env, demos=env_id, seed=seed, device="cpu", **HYPERPARAMS, **SETTINGS[setting]
    )
    model.setup_measurement(env_id, eval_seed=10_000 + seed)
    model.learn(timesteps)
    records = model.records
    # The next batch's MMD^2 (a fresh batch of theta_{k+1}, the one the algorithm measures next) minus this one's.
    for record, following in zip(records, records[1:], strict=False):
        record["realised_next"] = following["mmd2"] - record["mmd2"] if record["accepted"] else 0.0
    for record in records:
        record.update(setting=setting, seed=seed)
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="MountainCarContinuous-v0")
    parser.add_argument("--timesteps", type=int, default=30_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS))
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    parser.add_argument("--summarise-only", action="store_true", help="only rewrite the tables from <out>/updates.json")
    args = parser.parse_args()
    th.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    records = json.loads((args.out / "updates.json").read_text()) if args.summarise_only else []
    for setting in args.settings:
        for seed in [] if args.summarise_only else args.seeds:
            start = time.process_time()
            records += run(args.env, setting, seed, args.timesteps)
            print(f"{setting} seed {seed}: {time.process_time() - start:.0f} s CPU", flush=True)
            (args.out / "updates.json").write_text(json.dumps(records, indent=1))
    table = {}
    for setting in args.settings:
        rows = [r for r in records if r["setting"] == setting and r["accepted"]]
        paired = summary(np.array([r["predicted"] for r in rows]), np.array([r["realised_paired"] for r in rows]))
        rows_next = [r for r in rows if "realised_next" in r]
        following = summary(np.array([r["predicted"] for r in rows_next]), np.array([r["realised_next"] for r in rows_next]))
        table[setting] = {
            "paired": paired,
            "next": following,
            "updates": sum(r["setting"] == setting for r in records),
            # recorded only where the bootstrap is on
            "truncations_per_batch": float(np.mean([r["n_truncations"] for r in records if r["setting"] == setting])),
        }
    (args.out / "summary.json").write_text(
        json.dumps({"env": args.env, "timesteps": args.timesteps, "seeds": args.seeds, "table": table}, indent=1)
    )
    lines = [
        "| setting | updates (accepted) | truncations / batch | paired: corr [95%] | slope [95%] | sign | rel. error "
        "| next batch: corr | slope | sign | rel. error |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for setting, row in table.items():
        p, n = row["paired"], row["next"]
        lines.append(
            f"| {setting} | {row['updates']} ({p['n']}) | {row['truncations_per_batch']:.1f} | "
            f"{p['corr']:.2f} [{p['corr_ci'][0]:.2f}, {p['corr_ci'][1]:.2f}] | "
            f"{p['slope']:.2f} [{p['slope_ci'][0]:.2f}, {p['slope_ci'][1]:.2f}] | {p['sign_agreement']:.2f} | "
            f"{p['rel_error']:.2f} | {n['corr']:.2f} | {n['slope']:.2f} | "
            f"{n['sign_agreement']:.2f} | {n['rel_error']:.2f} |"
        )
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
