# Step-based PPO on trpl_ros/PandaReachDense-v0 with the thesis' box-pushing values (table B.2, PPO column):
# 16000 samples / iteration, gamma 1.0, GAE lambda 0.95, 10 epochs, lr 1e-4 (critic 1e-4),
# 40 minibatches, [256, 256] tanh, normalized observations and rewards (clip 10), critic clip
# 0.2, ratio clip 0.2. max_grad_norm is not in the table: 0.5 (the usual PPO value).
name: ppo_reach
seed: 0
env: {id: trpl_ros/PandaReachDense-v0, num_envs: 160}
policy: {hidden: [256, 256], activation: tanh, cov_type: diag, contextual_std: false, init_std: 1.0,
         normalize_obs: true, obs_clip: 10.0}
value: {hidden: [256, 256], activation: tanh}
algorithm:
  surrogate: ppo
  gamma: 1.0
  gae_lambda: 0.95
  epochs: 10
  value_epochs: 10
  num_minibatches: 40
  lr: 1.0e-4
  value_lr: 1.0e-4
  max_grad_norm: 0.5
  normalize_rewards: true
  reward_clip: 10.0
  clip_ratio: 0.2
  clip_value: 0.2
trainer:
  iterations: 1000
  samples_per_iteration: 16000
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/ppo_reach
