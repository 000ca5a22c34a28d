# TRPL (KL projection) on the built-in contextual bandit. The bounds are wider than the
# thesis' so a 30-iteration run gets near the optimum (return 0).
name: trpl_bandit_tiny
seed: 0
env: {id: trpl_ros/ContextualBandit-v0, num_envs: 8}
policy: {hidden: [32, 32], activation: tanh}
value: {hidden: [32, 32], activation: tanh}
algorithm:
  surrogate: trpl
  projection: kl
  mean_bound: 0.1
  cov_bound: 0.01
  trust_region_coef: 10.0
  gamma: 0.99
  epochs: 10
  value_epochs: 10
  num_minibatches: 4
  lr: 3.0e-3
  value_lr: 3.0e-4
trainer:
  iterations: 30
  samples_per_iteration: 256
  eval_every: 5
  eval_episodes: 16
  checkpoint_every: 5
  out_dir: runs/trpl_bandit_tiny
