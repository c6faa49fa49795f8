"""Why evaluated Ant-v5 episodes of a checkpoint end before 1000 steps: torso height at the end of each episode.

Ant-v5 ends an episode when the torso height leaves ``healthy_z_range`` = (0.2, 1.0), so a fast gait that bounces the
torso above 1.0 ends it as surely as a fall. Deterministic actions, reset seeds 10000.. (the checkpoint evaluation's).
Run from the repository root, for checkpoints of ``experts train`` run folders::

    python results/ant_expert_attempts/ant_terminations.py RUN_DIR STEP [RUN_DIR STEP ...]
"""

import sys

import gymnasium as gym

from sb3_softconstraint.common.policies import load_policy
from sb3_softconstraint.common.rollout import rollout

N_EPISODES = 5
FIRST_SEED = 10000


def describe(run_dir: str, step: int) -> None:
    model, normalizer = load_policy(f"{run_dir}/ckpt_{step}.zip", f"{run_dir}/ckpt_{step}_vecnormalize.pkl", "Ant-v5")
    env = gym.make("Ant-v5")
    low, high = env.unwrapped._healthy_z_range
    print(f"{run_dir} step {step} (healthy z range {low}..{high})")
    print("seed  length  return  end  z_at_end  z_max  z_min  forward_m_per_s")
    for seed in range(FIRST_SEED, FIRST_SEED + N_EPISODES):
        episode = rollout(model, normalizer, env, seed)
        # torso height: obs[0] of Ant-v5 before each step, qpos[2] after the last one (the env stays at the end)
        heights = [*episode.obs[1:, 0].tolist(), float(env.unwrapped.data.qpos[2])]
        end = "z>max" if heights[-1] > high else ("z<min" if heights[-1] < low else "truncated")
        speed = env.unwrapped.data.qpos[0] / (len(episode) * env.unwrapped.dt)
        print(
            f"{seed}  {len(episode)}  {episode.episode_return:.1f}  {end}  {heights[-1]:.3f}  {max(heights):.3f}  "
            f"{min(heights):.3f}  {speed:.2f}"
        )
    print()


if __name__ == "__main__":
    pairs = sys.argv[1:]
    if not pairs or len(pairs) % 2:
        raise SystemExit("usage: ant_terminations.py RUN_DIR STEP [RUN_DIR STEP ...]")
    for i in range(0, len(pairs), 2):
        describe(pairs[i], int(pairs[i + 1]))
