# Step-based TRPL (KL projection) on trpl_ros/PandaReachDense-v0 with the thesis' box-pushing values
# (table B.2, TRPL column): 16000 samples / iteration, gamma 1.0, GAE lambda 0.95,
# eps_mu 0.005, eps_Sigma 0.00005, 20 epochs, lr 5e-5, critic 10 epochs at lr 2e-4,
# 40 minibatches, trust-region weight 10, [256, 256] tanh, normalized observations, raw rewards,
# no clipping. max_grad_norm is not in the table: 0.5.
name: trpl_reach
seed: 0
env: {id: trpl_ros/PandaReachDense-v0, num_envs: 160}
policy: {hidden: [256, 256], activation: tanh, cov_type: diag, contextual_std: false, init_std: 1.0,
         normalize_obs: true, obs_clip: 10.0}
value: {hidden: [256, 256], activation: tanh}
algorithm:
  surrogate: trpl
  projection: kl
  mean_bound: 0.005
  cov_bound: 0.00005
  trust_region_coef: 10.0
  gamma: 1.0
  gae_lambda: 0.95
  epochs: 20
  value_epochs: 10
  num_minibatches: 40
  lr: 5.0e-5
  value_lr: 2.0e-4
  max_grad_norm: 0.5
  normalize_rewards: false
trainer:
  iterations: 1000
  samples_per_iteration: 16000
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/trpl_reach
