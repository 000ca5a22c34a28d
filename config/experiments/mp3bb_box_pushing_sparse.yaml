# MP3-BB on box pushing, temporal sparse reward: thesis table B.2, column MP3-BB.
# ProMP 5 basis + 1 zero basis per joint, one decision per episode from the context (goal
# x, y and quaternion w, z); 40 episodes per iteration. Table B.2 lists a critic ([32, 32],
# 10 epochs, lr 3e-4) for MP3-BB: with k = T it is V(context), a learned baseline.
# Not in table B.2: weights scale 0.3 rad per unit output, trajectory relative to the start
# configuration, the learning core's gradient clip 0.5.
name: mp3bb_box_pushing_temporal_sparse
seed: 0
task:
  name: box_pushing_temporal_sparse
  replan_every: null
  observation: context
  num_workers: 2
mp:
  type: promp
  num_basis: 5
  num_basis_zero_start: 1
  weights_scale: 0.3
  relative: true
policy:
  hidden: [128, 128]
  activation: relu
  init_std: 1.0
  normalize_obs: false
value:
  use_critic: true
  hidden: [32, 32]
  activation: tanh
algorithm:
  name: mp3
  surrogate: trpl
  projection: kl
  mean_bound: 0.05
  cov_bound: 0.0005
  trust_region_coef: 10.0
  gamma: 1.0
  gae_lambda: 1.0
  epochs: 20
  value_epochs: 10
  num_minibatches: 1
  lr: 3.0e-4
  value_lr: 3.0e-4
trainer:
  iterations: 5000
  samples_per_iteration: 40
  eval_every: 50
  eval_episodes: 20
  checkpoint_every: 50
  out_dir: runs/mp3bb_box_pushing_temporal_sparse
