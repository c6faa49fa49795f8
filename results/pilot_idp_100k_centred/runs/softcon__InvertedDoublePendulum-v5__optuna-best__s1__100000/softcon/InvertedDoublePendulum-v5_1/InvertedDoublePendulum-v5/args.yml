!!python/object/apply:collections.OrderedDict
- - - algo
    - softcon
  - - conf_file
    - hyperparams/softcon.yml
  - - device
    - auto
  - - env
    - InvertedDoublePendulum-v5
  - - env_kwargs
    - null
  - - eval_env_kwargs
    - null
  - - eval_episodes
    - 5
  - - eval_freq
    - 5000
  - - gym_packages
    - []
  - - hyperparams
    - bandwidth: 2.0
      batch_size: 64
      cg_max_steps: 16
      cost_critic_net_arch:
      - 64
      - 64
      cost_gae_lambda: 0.9832619845547939
      gae_lambda: 0.9956882899413145
      gamma: 0.9968874382909099
      learning_rate: 9.437183529913972e-05
      n_critic_updates: 21
      n_steps: 1024
      policy_kwargs: dict(net_arch={'pi':[64,64],'vf':[64,64]},activation_fn=nn.Tanh)
      target_kl: 0.060749960734256966
      tolerance: 0.9062263471261948
      tolerance_growth: 0.0024973286104060573
  - - log_folder
    - results/pilot_idp_100k_centred/runs/softcon__InvertedDoublePendulum-v5__optuna-best__s1__100000
  - - log_interval
    - -1
  - - max_total_trials
    - null
  - - n_eval_envs
    - 1
  - - n_evaluations
    - null
  - - n_jobs
    - 1
  - - n_startup_trials
    - 10
  - - n_timesteps
    - 100000
  - - n_trials
    - 500
  - - no_optim_plots
    - false
  - - num_threads
    - 1
  - - optimization_log_path
    - null
  - - optimize_hyperparameters
    - false
  - - progress
    - false
  - - pruner
    - median
  - - sampler
    - tpe
  - - save_freq
    - -1
  - - save_replay_buffer
    - false
  - - seed
    - 1
  - - storage
    - null
  - - study_name
    - null
  - - tensorboard_log
    - ''
  - - track
    - false
  - - trained_agent
    - ''
  - - trial_id
    - null
  - - truncate_last_trajectory
    - true
  - - uuid
    - false
  - - vec_env
    - dummy
  - - verbose
    - 1
  - - wandb_entity
    - null
  - - wandb_group
    - null
  - - wandb_project_name
    - sb3
  - - wandb_tags
    - []
