# PretrainedTRPO (Table 1's Pre-train): behaviour cloning, then TRPO on the sparse reward on the paper's sparse tasks (Sec. 5.1).
# Used by `sb3-softcon train --algo pretrain --env <id>`.
# Shared: rl-zoo3's TRPO MuJoCo settings (its v4 entries; v5 ids would fall back to `default`) with the
# paper's network (Sec. 5.1: two hidden layers of 300 and 400 units, tanh) for the policy and the critic.
common: &common
  policy: MlpPolicy
  normalize: true              # VecNormalize; demo observations go through its live statistics
  n_envs: 2
  n_steps: 1024
  batch_size: 128
  gamma: 0.99
  gae_lambda: 0.95
  cg_max_steps: 25
  cg_damping: 0.1
  n_critic_updates: 20
  learning_rate: !!float 1e-3
  target_kl: 0.01              # delta, the KL trust region (paper Sec. 5.1 lineage: TRPO's 0.01)
  policy_kwargs: "dict(net_arch=[300, 400], activation_fn=nn.Tanh)"
  env_wrapper: sb3_softconstraint.envs.SparseReward     # sparse reward to learn from, dense return in every log
  callback:                    # rollout/sparse_ep_rew_mean beside the dense ep_rew_mean; SB3 progress.csv
    - sb3_softconstraint.envs.SparseReturnLogger
    - sb3_softconstraint.zoo.callbacks.ProgressCSV

# This algorithm's own settings, the same on every task.
method: &method
  pretrain_epochs: 20          # NLL epochs over the demo before RL
  pretrain_learning_rate: !!float 1e-3

MountainCarContinuous-v0:  # S1: +1 on reaching the goal
  <<: [*common, *method]
  n_timesteps: !!float 3e5
  demos: MountainCarContinuous-v0   # one trajectory of an intermediate PPO checkpoint

InvertedDoublePendulum-v5:  # S3: +1 per step with the second pole's tip above the threshold
  <<: [*common, *method]
  n_timesteps: !!float 5e5
  demos: InvertedDoublePendulum-v5   # one trajectory of an intermediate PPO checkpoint

Hopper-v5:  # S2: +1 per further metre of forward progress
  <<: [*common, *method]
  n_timesteps: !!float 1e6
  demos: Hopper-v5   # one trajectory of an intermediate PPO checkpoint

Walker2d-v5:  # S2: +1 per further metre of forward progress
  <<: [*common, *method]
  n_timesteps: !!float 1e6
  demos: Walker2d-v5   # one trajectory of an intermediate PPO checkpoint

HalfCheetah-v5:  # S2: +1 per further 5 m of forward progress
  <<: [*common, *method]
  n_timesteps: !!float 1e6
  demos: HalfCheetah-v5   # one trajectory of an intermediate PPO checkpoint

Ant-v5:  # S2: +1 per further 5 m of forward progress
  <<: [*common, *method]
  n_timesteps: !!float 2e6
  demos: Ant-v5   # one trajectory of an intermediate PPO checkpoint
