# SB3 PPO on the paper's sparse tasks (Table 1's PPO row), with the paper's 300/400 tanh network.
# Settings: rl-zoo3's PPO MuJoCo defaults (normalize, 2048 steps, batch 64, 10 epochs, lr 3e-4).
common: &common
  policy: MlpPolicy
  normalize: true
  n_envs: 1
  n_steps: 2048
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[300, 400], activation_fn=nn.Tanh)"
  env_wrapper: sb3_softconstraint.envs.SparseReward
  callback:                    # rollout/sparse_ep_rew_mean beside the dense ep_rew_mean; SB3 progress.csv
    - sb3_softconstraint.envs.SparseReturnLogger
    - sb3_softconstraint.zoo.callbacks.ProgressCSV

MountainCarContinuous-v0:  # S1: +1 on reaching the goal
  <<: *common
  n_timesteps: !!float 3e5

InvertedDoublePendulum-v5:  # S3: +1 per step with the second pole's tip above the threshold
  <<: *common
  n_timesteps: !!float 5e5

Hopper-v5:  # S2: +1 per further metre of forward progress
  <<: *common
  n_timesteps: !!float 1e6

Walker2d-v5:  # S2: +1 per further metre of forward progress
  <<: *common
  n_timesteps: !!float 1e6

HalfCheetah-v5:  # S2: +1 per further 5 m of forward progress
  <<: *common
  n_timesteps: !!float 1e6

Ant-v5:  # S2: +1 per further 5 m of forward progress
  <<: *common
  n_timesteps: !!float 2e6
