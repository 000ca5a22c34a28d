# MP3-BB on reach (dense reward): the demo's skill. Thesis table B.1 (5D reacher, MP3-BB column)
# adapted to the Panda: ProMP 5 basis + 1 zero basis, relative to the start configuration,
# 64 episodes per iteration, eps_mu 0.05, eps_Sigma 0.0005, 100 epochs, no critic.
name: mp3bb_reach
seed: 0
task:
  name: reach_dense
  replan_every: null        # k = T: one decision per episode (MP3-BB)
  num_workers: 0
mp:
  type: promp
  num_basis: 5
  num_basis_zero_start: 1
  weights_scale: 0.2        # rad per unit output: initial exploration ~ +-0.2 rad per weight
policy:
  hidden: [32, 32]
  activation: tanh
  init_std: 1.0
  normalize_obs: false
value:
  use_critic: false
algorithm:
  name: mp3
  surrogate: trpl
  projection: kl
  mean_bound: 0.05
  cov_bound: 0.0005
  trust_region_coef: 10.0
  epochs: 100
  num_minibatches: 1
  lr: 3.0e-4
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
