# PPO on the built-in contextual bandit (optimum: return 0). Seconds on a laptop; used by the
# CLI smoke tests.
name: ppo_bandit_tiny
seed: 0
env: {id: trpl_ros/ContextualBandit-v0, num_envs: 8}
policy: {hidden: [32, 32], activation: tanh}
value: {hidden: [32, 32], activation: tanh}
algorithm:
  surrogate: ppo
  gamma: 0.99
  epochs: 10
  value_epochs: 10
  num_minibatches: 4
  lr: 3.0e-4
  value_lr: 3.0e-4
trainer:
  iterations: 30
  samples_per_iteration: 256
  eval_every: 5
  eval_episodes: 16
  checkpoint_every: 5
  out_dir: runs/ppo_bandit_tiny
