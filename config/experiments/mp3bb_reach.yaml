# MP3-BB on reach: the demo's skill (one ProDMP per episode, chosen from the goal alone).
# Start from thesis table B.1 (5D reacher, MP3-BB column: 64 samples, 100 epochs, 1 minibatch,
# no critic, [32, 32] tanh, trust-region weight 10, gamma n.a.) and adapt to the Panda:
# - temporally sparse reward (reach_sparse: -200 d - 10 |qd|^2 at the end; energy every step),
#   the setting MP3-BB is made for; the dense reward rewards speed more than final precision;
# - ProDMP with the goal basis only (7 parameters: the final joint configuration relative to
#   the start, goal_scale 0.15 rad per unit), which reach needs and which learns far faster
#   than 5 ProMP basis per joint (35 parameters) at this budget;
# - wider trust region (eps_mu 0.2, eps_Sigma 0.005 instead of 0.05 / 0.0005) and lr 1e-3, and
#   normalized context inputs (the goal box spans only 15-30 cm): measured in the issue-8 report.
name: mp3bb_reach
seed: 0
task:
  name: reach_sparse
  replan_every: null        # k = T: one decision per episode (MP3-BB)
  num_workers: 0
mp:
  type: prodmp
  num_basis: 0
  goal_scale: 0.15
  relative: true
policy:
  hidden: [32, 32]
  activation: tanh
  init_std: 1.0
  normalize_obs: true
value:
  use_critic: false
algorithm:
  name: mp3
  surrogate: trpl
  projection: kl
  mean_bound: 0.2
  cov_bound: 0.005
  trust_region_coef: 10.0
  epochs: 100
  num_minibatches: 1
  lr: 1.0e-3
  gamma: 1.0
  max_grad_norm: null
trainer:
  iterations: 150
  samples_per_iteration: 64
  eval_every: 10
  eval_episodes: 20
  checkpoint_every: 10
  out_dir: runs/mp3bb_reach
  progress_bar: false
  tensorboard: false
