"""Ant-v5's dense reward per step under random Gaussian actions of a given std (clipped to the action bounds).

Shows why PPO with the default initial std (1.0) learns to end Ant episodes: the control cost is larger than the
healthy reward. Run from the repository root::

    python results/ant_expert_attempts/ant_reward_per_std.py > results/ant_expert_attempts/ant_reward_per_std.txt
"""

import gymnasium as gym
import numpy as np

STDS = [0.0, float(np.exp(-2)), float(np.exp(-1)), 1.0]
N_EPISODES = 20
MAX_STEPS = 1000

env = gym.make("Ant-v5")
rng = np.random.default_rng(0)
print(f"{N_EPISODES} episodes (reset seeds 0..{N_EPISODES - 1}) of at most {MAX_STEPS} steps per std")
print("std  log_std  reward/step  ctrl_cost/step  healthy/step  mean_length")
for std in STDS:
    per_step, ctrl, healthy, lengths = [], [], [], []
    for episode in range(N_EPISODES):
        env.reset(seed=episode)
        total = ctrl_total = healthy_total = 0.0
        n = 0
        while n < MAX_STEPS:
            n += 1
            action = np.clip(rng.normal(0.0, std, size=env.action_space.shape), env.action_space.low, env.action_space.high)
            _, reward, terminated, truncated, info = env.step(action)
            total += reward
            ctrl_total += info["reward_ctrl"]
            healthy_total += info["reward_survive"]
            if terminated or truncated:
                break
        per_step.append(total / n)
        ctrl.append(ctrl_total / n)
        healthy.append(healthy_total / n)
        lengths.append(n)
    log_std = np.log(std) if std > 0 else -np.inf
    columns = [np.mean(per_step), np.mean(ctrl), np.mean(healthy), np.mean(lengths)]
    print(f"{std:.3f}  {log_std:7.2f}  " + "  ".join(f"{c:11.3f}" for c in columns))
